"""Errors a user expects print as one line `error: ...` with a non-zero exit; bugs keep their traceback."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from jaxdrive import errors
from jaxdrive.models import roi

ROOT = Path(__file__).parents[1]


def _run(*args):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    p = subprocess.run(
        [sys.executable, "-m", *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    return p.returncode, p.stderr.strip().splitlines()


@pytest.mark.parametrize(
    "args, code, start",
    [
        (("jaxdrive.main", "--mode=eval", "--workdir={tmp}"), 1, "error: no checkpoints in"),
        (
            ("jaxdrive.main", "--mode=eval", "--workdir={tmp}", "--suite=nope"),
            1,
            "error: unknown suite 'nope'",
        ),
        (
            ("jaxdrive.main", "--mode=train", "--config=experiments/nope.py", "--workdir={tmp}"),
            1,
            "error: unknown experiment config 'experiments/nope.py'",
        ),
        (
            ("jaxdrive.main", "--config=experiments/paper.py:drop=wings", "--workdir={tmp}"),
            1,
            "error: experiments/paper.py: drop='wings'; valid values are",
        ),
        (
            ("jaxdrive.main", "--config=experiments/smoke.py", "--config.batch_size=big", "--workdir={tmp}"),
            2,
            "error: flag --config.batch_size=big:",
        ),
        (
            ("jaxdrive.evaluation.explain", "--workdir={tmp}", "--image=README.md"),
            1,
            "error: README.md: not a readable image",
        ),
        (("jaxdrive.sweep", "--sweep=nope", "--root={tmp}"), 1, "error: unknown sweep 'nope'"),
    ],
)
def test_user_errors_are_one_line(tmp_path, args, code, start):
    rc, stderr = _run(*(a.format(tmp=tmp_path) for a in args))
    assert rc == code and len(stderr) == 1 and stderr[0].startswith(start), (rc, stderr)


def test_verbose_shows_the_traceback(tmp_path):
    rc, stderr = _run("jaxdrive.main", "--mode=eval", f"--workdir={tmp_path}", "--verbose")
    assert rc == 1 and stderr[0].startswith("Traceback") and "CheckpointError" in stderr[-1]


def _error_of(fn, *args):
    try:
        fn(*args)
    except Exception as e:
        return e
    raise AssertionError("no error")


def test_only_deliberate_errors_count_as_the_users():
    assert errors.is_user_error(errors.ConfigError("bad"))
    assert errors.is_user_error(_error_of(roi.check_box_types, ()))  # a `raise` in the project
    # A failing expression in project code (unpacking a 1-tuple) is a bug.
    assert not errors.is_user_error(_error_of(roi.roi_grid, (1,)))
    assert not errors.is_user_error(_error_of(int, "x"))  # raised outside the project


def test_the_projects_error_classes_are_jaxdrive_errors_and_keep_their_base():
    from data_pipelines.corl2017 import corl2017_dataset_builder
    from jaxdrive import checkpoint, commands
    from jaxdrive.data import corl2017
    from jaxdrive.sim import scenarios

    for cls, base in [
        (checkpoint.CheckpointError, RuntimeError),
        (scenarios.UnknownTaskError, ValueError),
        (commands.UnknownCommandError, ValueError),
        (corl2017.CorruptFileError, ValueError),
        (corl2017_dataset_builder.BadFilesError, ValueError),
    ]:
        assert issubclass(cls, errors.JaxdriveError) and issubclass(cls, base), cls


@pytest.mark.parametrize(
    "flag, start",
    [
        ("--config.model.variant=bogus", "error: config.model.variant='bogus': expected one of"),
        ("--config.data.sim.town=town9", "error: config.data.sim.town: unknown town 'town9'"),
    ],
)
def test_a_bad_config_value_fails_before_any_data_is_made(tmp_path, flag, start):
    workdir = tmp_path / "run"
    smoke_sim = ("--config=experiments/smoke.py", "--config.data.source=sim")
    rc, stderr = _run("jaxdrive.main", *smoke_sim, flag, f"--workdir={workdir}")
    assert rc == 1 and len(stderr) == 1 and stderr[0].startswith(start), (rc, stderr)
    assert not workdir.exists()  # nothing collected, built or written
