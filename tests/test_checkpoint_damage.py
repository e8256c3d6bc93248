"""A damaged orbax checkpoint (an array file truncated or corrupted, a JSON item cut short)
is one line naming the step and the file, saying it is damaged and offering the fallback."""

import gc
import subprocess
import sys
import time
from pathlib import Path

import jax
import pytest

from experiments import smoke
from jaxdrive import checkpoint as ckpt
from jaxdrive import errors
from jaxdrive.evaluation import restore
from jaxdrive.train_state import create_train_state

ROOT = Path(__file__).resolve().parents[1]

# A failed orbax restore leaves its other array reads' coroutines unfinished; collected,
# each is an unraisable GeneratorExit. `_collect_orbax_leftovers` collects them here.
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


@pytest.fixture(autouse=True)
def _collect_orbax_leftovers():
    """Collects a failed restore's coroutines inside the test that failed it, not in a later one."""
    yield
    time.sleep(0.5)  # the reads still in flight finish
    gc.collect()


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A work directory with real checkpoints of the smoke model at steps 2 and 4."""
    workdir = tmp_path_factory.mktemp("saved")
    config = smoke.get_config()
    state = create_train_state(config, jax.random.PRNGKey(0), config.num_train_steps)
    mngr = ckpt.manager(workdir)
    for step in (2, 4):
        ckpt.save(mngr, step, state.replace(step=step), config, {"position": step})
    return workdir


def _copy(saved, tmp_path):
    workdir = tmp_path / "run"
    subprocess.run(["cp", "-r", str(saved), str(workdir)], check=True)
    return workdir


def _largest_array_file(workdir, step):
    files = (ckpt.checkpoint_dir(workdir) / str(step) / "state").rglob("ocdbt.process_*/d/*")
    return max(files, key=lambda f: f.stat().st_size)


def _truncate(path):
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size // 3)


def _corrupt(path):
    data = bytearray(path.read_bytes())
    for i in range(0, len(data), 4096):
        data[i : i + 64] = b"\xff" * 64
    path.write_bytes(bytes(data))


def _damage(workdir, how):
    """Damages checkpoint 4 of `workdir`; returns the file damaged."""
    if how in ("truncated", "corrupted"):
        path = _largest_array_file(workdir, 4)
        (_truncate if how == "truncated" else _corrupt)(path)
    else:  # a JSON item cut short
        path = ckpt.checkpoint_dir(workdir) / "4" / how / "metadata"
        path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    return path


@pytest.mark.parametrize("how", ["truncated", "corrupted", "config", "data"])
def test_a_damaged_checkpoint_names_step_and_file_and_offers_the_fallback(saved, tmp_path, how):
    workdir = _copy(saved, tmp_path)
    damaged = _damage(workdir, how)
    with pytest.raises(ckpt.DamagedCheckpointError) as info:
        restore.load_model(workdir)
    message = str(info.value)
    assert info.value.step == 4 and Path(info.value.path) == damaged
    assert message.startswith(f"checkpoint at step 4 is damaged: {damaged}: ")
    assert "--fallback" in message and "\n" not in message and len(message) < 400
    assert errors.is_user_error(info.value)
    *_, step = restore.load_model(workdir, fallback=True)
    assert step == 2


def test_an_explicit_step_names_it_and_has_no_fallback(saved, tmp_path):
    workdir = _copy(saved, tmp_path)
    damaged = _damage(workdir, "truncated")
    with pytest.raises(ckpt.DamagedCheckpointError, match=f"step 4 is damaged: {damaged}") as info:
        restore.load_model(workdir, step=4)
    assert "--fallback" not in str(info.value)
    assert restore.load_model(workdir, step=2)[-1] == 2


@pytest.mark.parametrize("how", ["truncated", "corrupted"])
def test_make_eval_on_a_damaged_checkpoint_prints_one_line(saved, tmp_path, how):
    """`make eval`: exit 1 and one line on stderr besides orbax's own log lines, no TensorStore spec."""
    workdir = _copy(saved, tmp_path)
    damaged = _damage(workdir, how)
    result = subprocess.run(
        [sys.executable, "-m", "jaxdrive.main", "--mode=eval", f"--workdir={workdir}", "--suite=corl2017"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == errors.EXIT_ERROR, result.stderr[-3000:]
    # absl's log lines (orbax's read-only notes) start 'W1220 16:18:33.866920 ...' or 'WARNING:absl:'.
    lines = [
        line
        for line in result.stderr.splitlines()
        if not (line[:1] in "IWE" and line[1:5].isdigit()) and not line.startswith("WARNING:absl:")
    ]
    assert len(lines) == 1, result.stderr[-3000:]
    assert lines[0].startswith(f"error: checkpoint at step 4 is damaged: {damaged}: array ")
    assert "ARGS=--fallback" in lines[0] and "TensorStore" not in lines[0]
