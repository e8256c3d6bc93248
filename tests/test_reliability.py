"""Faults injected on purpose: kills, damaged checkpoints, NaNs, full disks, bad folders."""

import errno
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxdrive import checkpoint as ckpt
from jaxdrive import input_pipeline, train
from jaxdrive.data import corl2017, synthetic
from jaxdrive.evaluation import restore
from jaxdrive.train_state import create_train_state

ROOT = Path(__file__).resolve().parents[1]


def _train_cmd(workdir, data_dir, steps, every, extra=()):
    return [
        sys.executable,
        "-m",
        "jaxdrive.main",
        "--mode=train",
        "--config=experiments/smoke.py",
        f"--workdir={workdir}",
        "--config.data.source=corl2017",
        f"--config.data.corl2017_dir={data_dir}",
        f"--config.data.data_dir={workdir}_tfds",
        f"--config.num_train_steps={steps}",
        f"--config.checkpoint_every_steps={every}",
        "--config.eval_every_steps=1000",
        *extra,
    ]


def _final_params(workdir):
    _, _, params, step = restore.load_model(workdir)
    return step, [np.asarray(x) for x in jax.tree.leaves(params)]


def _wait_for(predicate, proc, timeout=300):
    start = time.time()
    while not predicate():
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        assert time.time() - start < timeout, "timed out"
        time.sleep(0.05)


@pytest.mark.slow
def test_sigkill_and_resume_is_bitwise_identical(corl2017_folder, tmp_path):
    steps, every = 16, 4
    straight = tmp_path / "straight"
    subprocess.run(
        _train_cmd(straight, corl2017_folder, steps, every), check=True, cwd=ROOT, capture_output=True
    )
    killed = tmp_path / "killed"
    kill_after = random.Random(0).choice([4, 8])  # a checkpoint that must exist before the kill
    with subprocess.Popen(
        _train_cmd(killed, corl2017_folder, steps, every),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    ) as proc:
        _wait_for(lambda: (killed / "checkpoints" / str(kill_after)).is_dir(), proc)
        time.sleep(random.Random(1).uniform(0.0, 1.0))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    mngr = ckpt.manager(killed, read_only=True)
    assert mngr.latest_step() < steps, "the run finished before the kill; nothing was tested"
    subprocess.run(
        _train_cmd(killed, corl2017_folder, steps, every), check=True, cwd=ROOT, capture_output=True
    )
    (s1, p1), (s2, p2) = _final_params(straight), _final_params(killed)
    assert s1 == s2 == steps
    for a, b in zip(p1, p2, strict=False):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_sigterm_checkpoints_before_exit(corl2017_folder, tmp_path):
    workdir = tmp_path / "run"
    metrics = workdir / "metrics.jsonl"
    cmd = _train_cmd(workdir, corl2017_folder, 100_000, 100_000, ["--config.log_every_steps=1"])
    with subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    ) as proc:
        _wait_for(lambda: metrics.exists() and metrics.read_text().count("\n") >= 3, proc)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=300) == 0, proc.stderr.read()[-3000:]
    step = ckpt.manager(workdir, read_only=True).latest_step()
    assert step is not None and 3 <= step < 100_000


SAVE_LOOP = """
import sys, jax.numpy as jnp, ml_collections
from jaxdrive import checkpoint as ckpt
mngr = ckpt.manager(sys.argv[1], max_to_keep=10)
state = {"w": jnp.arange(8_000_000, dtype=jnp.float32)}
config = ml_collections.ConfigDict({"model": {"variant": "attention"}})
for step in range(1, 1000):
    print("saving", step, flush=True)
    ckpt.save(mngr, step, {"w": state["w"] + step}, config, {"position": step})
"""


def test_kill_during_save_leaves_previous_checkpoint(tmp_path):
    with subprocess.Popen(
        [sys.executable, "-c", SAVE_LOOP, str(tmp_path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    ) as proc:
        for line in proc.stdout:
            if line.startswith("saving 3"):
                break
        time.sleep(0.05)  # inside the third save
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    mngr = ckpt.manager(tmp_path, read_only=True)
    steps = mngr.all_steps()
    assert steps and max(steps) <= 3 and 1 in steps
    import jax.numpy as jnp

    state, data, step = ckpt.restore(mngr, {"w": jnp.zeros(8_000_000, jnp.float32)})
    assert float(state["w"][0]) == step and data == {"position": step}


def _small_run(tmp_path, corl2017_folder, steps=4, every=2):
    from experiments import smoke

    config = smoke.get_config()
    config.data.source = "corl2017"
    config.data.corl2017_dir = str(corl2017_folder)
    config.data.data_dir = str(tmp_path / "tfds")
    config.num_train_steps = steps
    config.checkpoint_every_steps = every
    train.train_and_evaluate(config, tmp_path / "run")
    return config, tmp_path / "run"


def test_damaged_checkpoint_is_named_and_fallback_only_when_asked(tmp_path, corl2017_folder):
    _, workdir = _small_run(tmp_path, corl2017_folder)
    latest = ckpt.checkpoint_dir(workdir) / "4"
    for f in (latest / "state").rglob("*"):
        if f.is_file():
            f.write_bytes(b"garbage")
    with pytest.raises(ckpt.CheckpointError, match=str(latest)):
        restore.load_model(workdir)
    *_, step = restore.load_model(workdir, fallback=True)
    assert step == 2


def test_checkpoint_of_another_variant_is_a_clear_error(tmp_path, corl2017_folder):
    config, workdir = _small_run(tmp_path, corl2017_folder)
    config.model.variant = "no_attention"
    other = create_train_state(config, jax.random.PRNGKey(0))
    with pytest.raises(ckpt.CheckpointError, match="another model variant"):
        ckpt.restore(ckpt.manager(workdir, read_only=True), other)


def _poisoned(create, bad_batch):
    """Wraps create_datasets so that training batch number `bad_batch` has a NaN target."""

    def create_datasets(config, **kwargs):
        datasets = create(config, **kwargs)
        real, count = datasets.train, [0]

        class Poisoned:
            def __next__(self):
                batch = next(real)
                count[0] += 1
                if count[0] == bad_batch:
                    batch = {**batch, "steer": np.full_like(batch["steer"], np.nan)}
                return batch

            def get_state(self):
                return real.get_state()

            def set_state(self, s):
                real.set_state(s)

        datasets.train = Poisoned()
        return datasets

    return create_datasets


def test_nan_loss_stops_naming_step_and_files(tmp_path, corl2017_folder, monkeypatch):
    monkeypatch.setattr(input_pipeline, "create_datasets", _poisoned(input_pipeline.create_datasets, 3))
    with pytest.raises(train.NonFiniteError, match=r"step 2: non-finite loss .* from \['data_0000\d\.h5'"):
        _small_run(tmp_path, corl2017_folder, steps=6, every=100)
    assert (tmp_path / "run" / "nonfinite_batch_step2.npz").exists()
    assert ckpt.manager(tmp_path / "run", read_only=True).latest_step() == 2


def test_nan_batches_can_be_skipped_and_counted(tmp_path, corl2017_folder, monkeypatch):
    monkeypatch.setattr(input_pipeline, "create_datasets", _poisoned(input_pipeline.create_datasets, 3))
    from experiments import smoke

    config = smoke.get_config()
    config.data.source = "corl2017"
    config.data.corl2017_dir = str(corl2017_folder)
    config.data.data_dir = str(tmp_path / "tfds")
    config.num_train_steps = 6
    config.log_every_steps = 6
    config.skip_nonfinite_batches = True
    state = train.train_and_evaluate(config, tmp_path / "run")
    assert int(state.step) == 6
    assert '"skipped_batches": 1' in (tmp_path / "run" / "metrics.jsonl").read_text()


def test_empty_dataset_folder_is_a_clear_error(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="holds no 'data_\\*.h5' files"):
        corl2017.list_files(tmp_path / "empty")


def test_full_disk_fails_clearly_and_keeps_earlier_files(tmp_path, monkeypatch):
    paths = synthetic.write_dataset(tmp_path, num_files=2, frames_per_file=4)
    before = [p.read_bytes() for p in paths]
    import h5py

    real_file = h5py.File

    def full_disk(name, mode="r", *args, **kwargs):
        if mode == "w":
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_file(name, mode, *args, **kwargs)

    monkeypatch.setattr(h5py, "File", full_disk)
    rgb, targets = synthetic.make_frames_and_targets(np.random.default_rng(0), 4)
    with pytest.raises(OSError, match=r"data_00002\.h5: could not write the file \(No space left"):
        corl2017.write_file(tmp_path / "data_00002.h5", rgb, targets)
    monkeypatch.undo()
    assert [p.read_bytes() for p in paths] == before
    assert sorted(os.listdir(tmp_path)) == ["data_00000.h5", "data_00001.h5"]


BUILD_SCRIPT = """
import sys
import data_pipelines.corl2017 as corl2017_tfds
corl2017_tfds.prepare(sys.argv[1], sys.argv[2], validation_fraction=0.25)
print("built", flush=True)
"""


@pytest.mark.slow
def test_killed_tfds_build_resumes_to_identical_shards(tmp_path):
    import hashlib

    src = tmp_path / "src"
    synthetic.write_dataset(src, num_files=8, frames_per_file=100, seed=5)

    def build(data_dir, kill_when=None):
        with subprocess.Popen(
            [sys.executable, "-c", BUILD_SCRIPT, str(src), str(data_dir)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        ) as proc:
            if kill_when is not None:
                _wait_for(kill_when, proc)
                proc.send_signal(signal.SIGKILL)
            proc.wait()
            return proc.returncode

    def shards(data_dir):
        files = sorted(p for p in Path(data_dir).rglob("*.array_record*") if "incomplete" not in str(p))
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in files}

    killed = tmp_path / "killed"
    build(killed, kill_when=lambda: any("incomplete" in str(p) for p in killed.rglob("*")))
    assert not shards(killed), "the build finished before the kill; nothing was tested"
    assert build(killed) == 0
    assert build(tmp_path / "clean") == 0
    assert shards(killed) and shards(killed) == shards(tmp_path / "clean")


def test_results_are_written_whole_or_not_at_all(tmp_path, monkeypatch):
    # A resumed evaluation reads results.json back: a write that fails part way keeps the old one.
    from jaxdrive.evaluation import metrics

    episode = {"task": "straight", "town": "town1", "weather": 1, "index": 0, "success": True,
               "completion": 1.0, "route_length_m": 100.0, "distance_m": 100.0, "steps": 300,
               "collision_pedestrian": 0, "collision_vehicle": 0, "collision_other": 0, "offroad": 0,
               "opposite_lane": 0}  # fmt: skip
    metrics.write_results([episode], tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert set(before) == {"results.json", "results.csv", "results.md"}

    def failing_replace(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError):
        metrics.write_results([episode, {**episode, "index": 1, "success": False}], tmp_path)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # no temporary file left either
