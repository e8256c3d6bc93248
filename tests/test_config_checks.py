"""A config value training cannot use fails before any work, with the error of the module that owns it."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from jaxdrive import config_checks, errors


def _set(config, dotted, value):
    *path, last = dotted.split(".")
    for key in path:
        config = config[key]
    config[last] = value


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("model.variant", "bogus", "config.model.variant='bogus'"),
        ("lr_schedule", "bogus", "config.lr_schedule='bogus'"),
        ("data.source", "bogus", "config.data.source='bogus'"),
        ("data.sim.routes", "bogus", "config.data.sim.routes='bogus'"),
        ("data.sim.traffic", "bogus", "config.data.sim.traffic='bogus'"),
        ("model.controls", "bogus", "config.model.controls='bogus'"),
        ("data.sim.town", "town9", "config.data.sim.town: unknown town 'town9'"),
        ("data.sim.weathers", (1, 2), "config.data.sim.weathers: unknown weather 2"),
        ("data.dataset_name", "Sim/Town1", "dataset name 'Sim/Town1'"),
        ("dagger.rounds", -1, "config.dagger.rounds=-1"),
    ],
)
def test_a_bad_value_is_a_clear_error(smoke_config, field, value, match):
    smoke_config.data.source = "sim"
    _set(smoke_config, field, value)
    with pytest.raises(ValueError, match=match.replace("(", r"\(")) as info:
        config_checks.check_config(smoke_config)
    assert errors.is_user_error(info.value)


def test_the_experiments_pass(smoke_config):
    config_checks.check_config(smoke_config)
    smoke_config.data.validation_fraction = 0.0  # no validation split
    config_checks.check_config(smoke_config)
    smoke_config.data.source = "sim"
    smoke_config.lr_schedule = "warmup_cosine"
    config_checks.check_config(smoke_config)


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("batch_size", -3, "config.batch_size=-3: expected an integer >= 1"),
        ("batch_size", 0, "config.batch_size=0: expected an integer >= 1"),
        ("learning_rate", 0.0, "config.learning_rate=0.0: expected a number > 0"),
        ("learning_rate", -1e-4, "config.learning_rate=-0.0001: expected a number > 0"),
        ("learning_rate", float("nan"), "config.learning_rate=nan: expected a number > 0"),
        ("final_lr_fraction", 1.5, "config.final_lr_fraction=1.5: expected a number in [0, 1]"),
        ("final_lr_fraction", -0.1, "config.final_lr_fraction=-0.1: expected a number in [0, 1]"),
        ("warmup_steps", -1, "config.warmup_steps=-1: expected an integer >= 0"),
        ("num_train_steps", 0, "config.num_train_steps=0: expected an integer >= 1, or -1"),
        ("num_train_steps", -3, "config.num_train_steps=-3: expected an integer >= 1, or -1"),
        ("log_every_steps", 0, "config.log_every_steps=0: expected an integer >= 1"),
        ("eval_every_steps", 0, "config.eval_every_steps=0: expected an integer >= 1"),
        ("checkpoint_every_steps", -5, "config.checkpoint_every_steps=-5: expected an integer >= 1"),
        ("max_checkpoints_to_keep", 0, "config.max_checkpoints_to_keep=0: expected an integer >= 1"),
        ("eval_batches", 0, "config.eval_batches=0: expected an integer >= 1, or -1"),
        ("seed", -1, "config.seed=-1: expected an integer >= 0"),
        (
            "model.image_hw",
            (60, 200),
            "config.model.image_hw=(60, 200): expected (height, width), each an integer >= 61",
        ),
        (
            "model.image_hw",
            (88, 20),
            "config.model.image_hw=(88, 20): expected (height, width), each an integer >= 61",
        ),
        ("model.image_hw", (88,), "config.model.image_hw=(88,): expected (height, width)"),
        ("model.pool_size", (0, 4), "config.model.pool_size=(0, 4): expected integers >= 1"),
        ("model.pool_size", (4,), "config.model.pool_size=(4,): expected (height, width)"),
        ("model.head_sizes", (512, 0), "config.model.head_sizes=(512, 0): expected integers >= 1"),
        ("data.num_workers", -1, "config.data.num_workers=-1: expected an integer >= 0"),
        (
            "data.validation_fraction",
            -0.1,
            "config.data.validation_fraction=-0.1: expected a number in [0, 1)",
        ),
        ("data.validation_fraction", 1.0, "config.data.validation_fraction=1.0: expected a number in [0, 1)"),
        ("data.synthetic_files", 0, "config.data.synthetic_files=0: expected an integer >= 1"),
        (
            "data.synthetic_frames_per_file",
            0,
            "config.data.synthetic_frames_per_file=0: expected an integer >= 1",
        ),
    ],
)
def test_a_bad_number_names_its_field_value_and_range(smoke_config, field, value, match):
    _set(smoke_config, field, value)
    with pytest.raises(errors.ConfigError, match=re.escape(match)) as info:
        config_checks.check_config(smoke_config)
    assert "\n" not in str(info.value)
    assert errors.is_user_error(info.value)


def test_an_epoch_count_is_checked_when_it_decides(smoke_config):
    smoke_config.num_train_steps = -1
    smoke_config.num_epochs = 0
    with pytest.raises(errors.ConfigError, match=re.escape("config.num_epochs=0: expected a number > 0")):
        config_checks.check_config(smoke_config)
    smoke_config.num_train_steps = 10  # then num_epochs is not read
    config_checks.check_config(smoke_config)


def test_a_warmup_as_long_as_the_run_fails(smoke_config):
    smoke_config.lr_schedule = "warmup_cosine"
    smoke_config.warmup_steps = smoke_config.num_train_steps
    with pytest.raises(ValueError, match=r"config.warmup_steps=12: expected 0 <= warmup_steps < 12 steps"):
        config_checks.check_config(smoke_config)


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("data.sim.episodes", 0, "config.data.sim.episodes=0: expected an integer >= 1"),
        ("data.sim.files_per_episode", 0, "config.data.sim.files_per_episode=0: expected an integer >= 1"),
        ("data.sim.frames_per_file", 0, "config.data.sim.frames_per_file=0: expected an integer >= 1"),
        ("data.sim.batch_episodes", 0, "config.data.sim.batch_episodes=0: expected an integer >= 1"),
        ("data.sim.seed", -2, "config.data.sim.seed=-2: expected an integer >= 0"),
        ("data.sim.noise_share", 1.2, "config.data.sim.noise_share=1.2: expected a number in [0, 1]"),
    ],
)
def test_a_bad_collection_number_fails(smoke_config, field, value, match):
    smoke_config.data.source = "sim"
    _set(smoke_config, field, value)
    with pytest.raises(errors.ConfigError, match=re.escape(match)):
        config_checks.check_config(smoke_config)


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("dagger.episodes_per_round", 0, "config.dagger.episodes_per_round=0: expected an integer >= 1"),
        ("dagger.frames_per_episode", 0, "config.dagger.frames_per_episode=0: expected an integer >= 1"),
        ("dagger.expert_share", 1.5, "config.dagger.expert_share=1.5: expected a number in [0, 1]"),
        ("dagger.expert_share", -0.5, "config.dagger.expert_share=-0.5: expected a number in [0, 1]"),
        (
            "dagger.expert_share_decay",
            2.0,
            "config.dagger.expert_share_decay=2.0: expected a number in [0, 1]",
        ),
        ("dagger.takeover_distance", 0.0, "config.dagger.takeover_distance=0.0: expected a number > 0"),
        ("dagger.steps_per_round", 0, "config.dagger.steps_per_round=0: expected an integer >= 1"),
        ("data.sim.batch_episodes", 0, "config.data.sim.batch_episodes=0: expected an integer >= 1"),
    ],
)
def test_a_bad_dagger_number_fails_when_rounds_run(smoke_config, field, value, match):
    _set(smoke_config, field, value)
    config_checks.check_config(smoke_config)  # rounds=0: DAgger's numbers are not read
    smoke_config.dagger.rounds = 1
    with pytest.raises(errors.ConfigError, match=re.escape(match)):
        config_checks.check_config(smoke_config)


def test_the_smallest_image_builds_the_model(smoke_config):
    side = config_checks.min_image_side()
    smoke_config.model.image_hw = (side, side)
    config_checks.check_config(smoke_config)
    smoke_config.model.image_hw = (side - 1, side)
    with pytest.raises(errors.ConfigError, match=f"each an integer >= {side}"):
        config_checks.check_config(smoke_config)


def test_make_train_with_a_bad_batch_size_stops_before_the_data(tmp_path):
    """`make train ARGS=--config.batch_size=-3`: one error line, exit 1, no data, no work directory."""
    root = Path(__file__).resolve().parent.parent
    workdir = tmp_path / "run"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "jaxdrive.main",
            "--mode=train",
            "--config=experiments/default.py",
            f"--workdir={workdir}",
            f"--config.data.corl2017_dir={tmp_path / 'sim'}",
            f"--config.data.data_dir={tmp_path / 'tfds'}",
            "--config.batch_size=-3",
        ],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == errors.EXIT_ERROR, result.stderr
    assert result.stderr.strip() == "error: config.batch_size=-3: expected an integer >= 1"
    assert not (tmp_path / "sim").exists() and not (tmp_path / "tfds").exists() and not workdir.exists()
