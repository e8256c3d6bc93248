"""A config value training cannot use fails before any work, with the error of the module that owns it."""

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
    smoke_config.data.source = "sim"
    smoke_config.lr_schedule = "warmup_cosine"
    config_checks.check_config(smoke_config)
