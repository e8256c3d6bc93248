"""Training end to end on tiny real data: steps, overfitting, checkpoints, the CLI."""

import functools
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive import checkpoint as ckpt
from jaxdrive import train
from jaxdrive.data import corl2017
from jaxdrive.train_state import create_train_state

ROOT = Path(__file__).resolve().parents[1]


def _batch(folder, n):
    rgb, targets = corl2017.read_file(sorted(Path(folder).glob("*.h5"))[0])
    return {
        "frames": jnp.asarray(rgb[:n]),
        "steer": jnp.asarray(targets[:n, corl2017.COLUMN["steer"]]),
        "command": jnp.asarray(targets[:n, corl2017.COLUMN["command"]].astype(np.int32)),
    }


def _step_fn(config):
    state = create_train_state(config, jax.random.PRNGKey(0))
    step = jax.jit(functools.partial(train.train_step, config), donate_argnums=0)
    return state, step


def test_one_step_lowers_the_loss(smoke_config, corl2017_folder):
    batch = _batch(corl2017_folder, 8)
    state, step = _step_fn(smoke_config)
    key = jax.random.PRNGKey(1)
    state, first = step(state, batch, key)
    _, second = step(state, batch, key)
    assert bool(first["finite"]) and float(second["loss"]) < float(first["loss"])


def test_200_steps_overfit_8_frames(smoke_config, corl2017_folder):
    batch = _batch(corl2017_folder, 8)
    state, step = _step_fn(smoke_config)
    key = jax.random.PRNGKey(1)
    state, first = step(state, batch, key)
    for _ in range(199):
        state, metrics = step(state, batch, key)
    assert float(metrics["loss"]) < 0.01 * float(first["loss"]) and float(metrics["loss"]) < 1e-3


def test_nonfinite_loss_keeps_the_state(smoke_config, corl2017_folder):
    batch = _batch(corl2017_folder, 8)
    batch["steer"] = batch["steer"].at[0].set(jnp.nan)
    state, step = _step_fn(smoke_config)
    before = jax.tree.map(np.asarray, state.params)
    state, metrics = step(state, batch, jax.random.PRNGKey(1))
    assert not bool(metrics["finite"]) and int(state.step) == 0
    jax.tree.map(np.testing.assert_array_equal, before, jax.tree.map(np.asarray, state.params))


RESTORE_SCRIPT = """
import sys, jax, numpy as np
from jaxdrive import checkpoint as ckpt
from jaxdrive.train_state import create_train_state
mngr = ckpt.manager(sys.argv[1], read_only=True)
config, step = ckpt.restore_config(mngr)
state = create_train_state(config, jax.random.PRNGKey(123))
state, data_state, _ = ckpt.restore(mngr, state)
ref = np.load(sys.argv[2])
out = state.predictor(state.params, ref["frames"], ref["commands"])
np.testing.assert_array_equal(np.asarray(out["steer"]), ref["steer"])
leaves = jax.tree.leaves(state.params)
for i, leaf in enumerate(leaves):
    np.testing.assert_array_equal(np.asarray(leaf), ref[f"p{i}"])
print("restored", step, data_state["position"] if "position" in data_state else data_state)
"""


def test_checkpoint_round_trip_in_a_fresh_process(smoke_config, corl2017_folder, tmp_path):
    smoke_config.data.source = "corl2017"
    smoke_config.data.corl2017_dir = str(corl2017_folder)
    smoke_config.num_train_steps = 4
    state = train.train_and_evaluate(smoke_config, tmp_path / "run")
    frames = np.random.default_rng(5).integers(0, 256, (3, 88, 200, 3), dtype=np.uint8)
    commands = np.array([2, 3, 5], np.int32)
    ref = {
        "frames": frames,
        "commands": commands,
        "steer": np.asarray(state.predictor(state.params, frames, commands)["steer"]),
    }
    for i, leaf in enumerate(jax.tree.leaves(state.params)):
        ref[f"p{i}"] = np.asarray(leaf)
    np.savez(tmp_path / "ref.npz", **ref)
    result = subprocess.run(
        [sys.executable, "-c", RESTORE_SCRIPT, str(tmp_path / "run"), str(tmp_path / "ref.npz")],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "restored 4" in result.stdout


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(ckpt.CheckpointError, match="no checkpoints in"):
        ckpt.manager(tmp_path / "nothing_here", read_only=True)


def test_no_data_configured_says_how_to_point_at_a_folder(tmp_path):
    from experiments import paper

    with pytest.raises(ValueError, match="config.data.corl2017_dir"):
        train.train_and_evaluate(paper.get_config(), tmp_path)


def _cli(*args, cwd=ROOT):
    return subprocess.run(
        [sys.executable, "-m", "jaxdrive.main", *args], capture_output=True, text=True, cwd=cwd
    )


def test_unknown_config_key_is_a_clear_error(tmp_path):
    result = _cli(
        "--mode=train", "--config=experiments/smoke.py", f"--workdir={tmp_path}", "--config.bacth_size=3"
    )
    assert result.returncode != 0
    assert "bacth_size" in result.stderr and "batch_size" in result.stderr


def test_wrong_config_type_is_a_clear_error(tmp_path):
    result = _cli(
        "--mode=train", "--config=experiments/smoke.py", f"--workdir={tmp_path}", "--config.batch_size=many"
    )
    assert result.returncode != 0 and "batch_size" in result.stderr
