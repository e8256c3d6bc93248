"""Data parallelism: 8 simulated CPU devices train exactly like 1 with the same global batch."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
WORKER = ROOT / "tests" / "parallel_worker.py"


def _run(out_dir, data_dir, steps, batch, env_extra, check=True):
    env = {**os.environ, "PYTHONPATH": str(ROOT), **env_extra}
    result = subprocess.run(
        [sys.executable, str(WORKER), str(out_dir), str(data_dir), str(steps), str(batch)],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
    )
    if check:
        assert result.returncode == 0, result.stderr[-4000:]
    return result


def _params(out_dir, rank=0):
    return dict(np.load(Path(out_dir) / f"params_{rank}.npz"))


@pytest.mark.slow
def test_8_devices_match_1_device(corl2017_folder, tmp_path):
    one, eight = tmp_path / "one", tmp_path / "eight"
    _run(one, corl2017_folder, 20, 8, {"XLA_FLAGS": "--xla_force_host_platform_device_count=1"})
    out = _run(eight, corl2017_folder, 20, 8, {"XLA_FLAGS": "--xla_force_host_platform_device_count=8"})
    assert "devices 8" in out.stdout
    losses_1 = json.loads((one / "losses.json").read_text())
    losses_8 = json.loads((eight / "losses.json").read_text())
    assert len(losses_1) == len(losses_8) == 20
    np.testing.assert_allclose(losses_8, losses_1, rtol=2e-4, atol=1e-6)
    p1, p8 = _params(one), _params(eight)
    # Summation order differs across devices (float rounding); Adam divides each
    # update by sqrt(v), so where gradients are tiny a parameter can move by up to
    # about one learning rate (1e-4) differently: that is the absolute tolerance.
    for k in p1:
        np.testing.assert_allclose(p8[k], p1[k], rtol=1e-3, atol=1e-4)


def test_batch_that_does_not_divide_is_a_clear_error(corl2017_folder, tmp_path):
    result = _run(
        tmp_path,
        corl2017_folder,
        2,
        12,
        {"XLA_FLAGS": "--xla_force_host_platform_device_count=8"},
        check=False,
    )
    assert result.returncode != 0
    assert "config.batch_size=12 does not divide over 8 devices" in result.stderr


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_agree_and_one_checkpoint_restores(corl2017_folder, tmp_path):
    port = _free_port()
    env = {
        "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}",
        "JAX_NUM_PROCESSES": "2",
        "JAX_PLATFORMS": "cpu",
        "XLA_FLAGS": "--xla_force_host_platform_device_count=1",
    }
    procs = []
    for rank in range(2):
        procs.append(
            subprocess.Popen(
                [sys.executable, str(WORKER), str(tmp_path), str(corl2017_folder), "4", "8"],
                env={**os.environ, "PYTHONPATH": str(ROOT), **env, "JAX_PROCESS_ID": str(rank)},
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                cwd=ROOT,
            )
        )
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-4000:]
    p0, p1 = _params(tmp_path, 0), _params(tmp_path, 1)
    for k in p0:
        np.testing.assert_array_equal(p0[k], p1[k])
    from jaxdrive.evaluation import restore

    _, _, params, step = restore.load_model(tmp_path / "run")
    assert step == 4
    import jax

    for i, leaf in enumerate(jax.tree.leaves(params)):
        np.testing.assert_array_equal(np.asarray(leaf), p0[f"p{i}"])


SHARDED_EVAL = """
import json, sys, jax
from jaxdrive.evaluation import closed_loop, suites
groups = suites.get_suite("smoke")
scenarios, ids = closed_loop.build_scenarios(groups)
states, _, _ = closed_loop.drive(closed_loop.expert_policy(), None, scenarios,
                                 closed_loop.episode_keys(ids), shard=True)
print(json.dumps({"devices": jax.device_count(), "episodes": closed_loop.episode_results(states, ids)}))
"""


def test_sharded_evaluation_matches_unsharded():
    from jaxdrive.evaluation import closed_loop, suites

    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=3"}
    result = subprocess.run(
        [sys.executable, "-c", SHARDED_EVAL], capture_output=True, text=True, env=env, cwd=ROOT
    )
    assert result.returncode == 0, result.stderr[-3000:]
    sharded = json.loads(result.stdout.strip().splitlines()[-1])
    assert sharded["devices"] == 3  # 4 episodes: padded to 6 and cut back
    scenarios, ids = closed_loop.build_scenarios(suites.get_suite("smoke"))
    states, _, _ = closed_loop.drive(
        closed_loop.expert_policy(), None, scenarios, closed_loop.episode_keys(ids), shard=False
    )
    plain = closed_loop.episode_results(states, ids)
    assert len(sharded["episodes"]) == len(plain) == 4
    for a, b in zip(sharded["episodes"], plain, strict=False):
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(b[k], float):
                assert a[k] == pytest.approx(b[k], rel=1e-5, abs=1e-5), k
            else:
                assert a[k] == b[k], k
