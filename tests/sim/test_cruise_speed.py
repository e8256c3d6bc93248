"""The cruise speed: a scenario field the expert (and a steer-only model's speed controller) holds."""

import jax
import numpy as np
import pytest

from jaxdrive import sim_data
from jaxdrive.errors import ConfigError
from jaxdrive.evaluation import closed_loop
from jaxdrive.sim import dynamics, env, expert, scenarios


def _straight(kmh=None):
    one = scenarios.benchmark_scenario("straight", "town1", 1, 0)
    return scenarios.with_cruise_speed(one, kmh)


def test_the_default_cruise_speed_is_10_kmh_and_with_cruise_speed_sets_it_without_touching_the_rest():
    default = _straight()
    assert default.cruise_speed.dtype == np.float32
    assert default.cruise_speed == np.float32(dynamics.CRUISE_SPEED)
    fast = _straight(20.0)
    assert np.isclose(fast.cruise_speed, 20 / 3.6) and fast.timeout_steps == default.timeout_steps
    batch = scenarios.with_cruise_speed(scenarios.stack([default, default]), 30)
    assert batch.cruise_speed.shape == (2,) and np.allclose(batch.cruise_speed, 30 / 3.6)
    assert np.isclose(_straight().cruise_speed, dynamics.CRUISE_SPEED)  # the cached benchmark is unchanged
    for bad in (0.0, -5.0, float("nan"), "fast"):
        with pytest.raises(ValueError, match="expected a finite number above 0"):
            scenarios.with_cruise_speed(default, bad)


def test_the_expert_cruises_at_the_scenarios_speed():
    @jax.jit
    def top_speed(batch):
        states = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 2), batch)
        final, _ = jax.vmap(lambda s: env.rollout(expert.policy, s, 250))(states)
        return final.speed

    batch = scenarios.stack([_straight(), _straight(20.0)])
    speed = np.asarray(top_speed(jax.tree.map(np.asarray, batch))) * 3.6
    assert abs(speed[0] - 10.0) < 1.0 and abs(speed[1] - 20.0) < 2.0, speed


def test_a_steer_only_model_holds_the_scenarios_cruise_speed(smoke_config):
    from jaxdrive import models
    from jaxdrive.models import driving_model

    predictor = models.Predictor(driving_model.spec_from_config(smoke_config.model))
    out = {"steer": np.zeros(3, np.float32)}
    target = closed_loop.model_drive(predictor, out, np.float32(20 / 3.6))
    assert target.shape == (3,) and np.allclose(target, 20 / 3.6)


def test_a_folder_collected_at_one_cruise_speed_refuses_another(tmp_path):
    kw = dict(episodes=1, files_per_episode=1, frames_per_file=2, batch_size=1, progress=False)
    sim_data.collect(tmp_path, **kw)
    with pytest.raises(ConfigError, match="cruise_speed: 10.0 there, 20.0 asked"):
        sim_data.collect(tmp_path, cruise_speed=20.0, **kw)
    assert sim_data.collect(tmp_path, cruise_speed=10.0, **kw) == []  # the same speed: nothing to add
    with pytest.raises(ValueError, match="cruise_speed=0: expected a finite number"):
        sim_data.collect(tmp_path / "other", cruise_speed=0, **kw)


def test_a_bad_cruise_speed_in_the_config_is_a_one_line_error(smoke_config):
    from jaxdrive import config_checks

    smoke_config.data.source = "sim"
    smoke_config.data.sim.cruise_speed = 0.0
    with pytest.raises(ConfigError, match=r"config.data.sim.cruise_speed=0.0: expected a number > 0"):
        config_checks.check_config(smoke_config)
