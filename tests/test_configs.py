"""The one config loader: files and names with their `:arg`, typed overrides, one-line errors."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from jaxdrive import configs
from jaxdrive.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_a_file_and_a_name_load_the_same_config_with_its_argument():
    by_file = configs.load("experiments/paper.py:drop=big_h")
    by_name = configs.load("paper:drop=big_h")
    assert by_file.to_dict() == by_name.to_dict()
    assert "big_h" not in by_name.model.box_types and "big_h" in configs.load("paper").model.box_types
    assert by_name.is_locked
    with pytest.raises(ConfigError, match="drop='wings'; valid values are"):
        configs.load("paper:drop=wings")


def test_an_unknown_experiment_names_the_known_ones():
    with pytest.raises(ConfigError, match=r"unknown experiment config 'experiments/nope.py': no such file; "
                                          r"experiments/ has \[.*'paper.py'"):  # fmt: skip
        configs.load("nope")


def test_command_line_strings_take_the_fields_types():
    config = configs.load("smoke", {"batch_size": "32", "model.variant": "no_attention",
                                    "model.image_hw": "(96, 96)", "shard_optimizer_state": "true",
                                    "model.box_types": ["small"]})  # fmt: skip
    assert config.batch_size == 32 and config.model.variant == "no_attention"
    assert config.model.image_hw == (96, 96) and config.shard_optimizer_state is True
    assert config.model.box_types == ("small",)
    with pytest.raises(configs.OverrideError, match="config field 'batch_size'") as error:
        configs.load("smoke", {"batch_size": "many"})
    assert error.value.key == "batch_size"


def test_an_unknown_field_names_the_nearest_valid_ones():
    nearest = "; nearest valid fields: "
    with pytest.raises(configs.OverrideError, match=f"no field 'bacth_size'{nearest}batch_size"):
        configs.load("smoke", {"bacth_size": 3})
    with pytest.raises(configs.OverrideError, match=f"no field 'model.head_size'{nearest}model.head_sizes"):
        configs.load("smoke", {"model.head_size": 3})
    three = r"[\w.]+, [\w.]+, [\w.]+$"
    with pytest.raises(configs.OverrideError, match=f"no field 'no_such_key'{nearest}{three}"):
        configs.load("smoke", {"no_such_key": 3})
    with pytest.raises(configs.OverrideError, match="no field 'seed.x'"):
        configs.load("smoke", {"seed.x": 3})  # seed holds a number, not fields


def test_overrides_leave_the_command_line_in_order():
    argv = ["main", "--mode=train", "--config=experiments/smoke.py", "--config.seed=1", "--config.seed=2",
            "-config.model.variant=no_attention", "--config.flag"]  # fmt: skip
    rest, overrides = configs.split_overrides(argv)
    assert rest == ["main", "--mode=train", "--config=experiments/smoke.py"]
    assert overrides == {"seed": "2", "model.variant": "no_attention", "flag": None}


def test_make_train_with_an_unknown_key_prints_one_line_with_the_nearest_keys(tmp_path):
    """`make train ARGS=--config.no_such_key=3`: one line, usage status, nothing written."""
    workdir = tmp_path / "run"
    args = ["--mode=train", "--config=experiments/smoke.py", f"--workdir={workdir}", "--config.bach_size=3"]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    result = subprocess.run([sys.executable, "-m", "jaxdrive.main", *args], cwd=ROOT, env=env,
                            capture_output=True, text=True, timeout=300)  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip() == (
        "error: flag --config.bach_size=3: config has no field 'bach_size'; "
        "nearest valid fields: batch_size, model.head_sizes, eval_batches"
    )
    assert not workdir.exists()
