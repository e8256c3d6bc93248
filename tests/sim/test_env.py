"""The functional API: shapes, determinism, batching across towns and weathers, clear errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive.sim import env, expert, scenarios, weather


def _episode(scenario, key, steps=15):
    def body(s, _):
        steer, target = expert.policy(s)
        s = env.step(s, steer, target)
        return s, env.observe(s)

    return jax.lax.scan(body, env.reset(key, scenario), None, length=steps)


_episodes = jax.jit(jax.vmap(_episode))  # one compilation shared by the tests below


def _some_scenarios():
    """Two navigation_dynamic scenarios per town, under different weathers, one batch."""
    b1 = scenarios.benchmark("navigation_dynamic", "town1", 6, num=25)
    b2 = scenarios.benchmark("navigation_dynamic", "town2", 14, num=25)
    return scenarios.concatenate(
        [jax.tree.map(lambda x: x[:2], b1), jax.tree.map(lambda x: x[:2], b2)]
    )


def test_same_key_same_episode_same_frames():
    batch = _some_scenarios()
    keys = jax.random.split(jax.random.key(7), 4)
    s1, frames1 = _episodes(batch, keys)
    s2, frames2 = _episodes(batch, keys)
    assert frames1.shape == (4, 15, 88, 200, 3) and frames1.dtype == jnp.uint8
    assert np.array_equal(np.asarray(frames1), np.asarray(frames2))
    assert np.array_equal(np.asarray(s1.position), np.asarray(s2.position))
    # Another key moves the traffic a little, so the frames change.
    _, frames3 = _episodes(batch, jax.random.split(jax.random.key(8), 4))
    assert not np.array_equal(np.asarray(frames1), np.asarray(frames3))


def test_batch_of_towns_and_weathers_runs_under_vmap():
    batch = _some_scenarios()
    final, frames = _episodes(batch, jax.random.split(jax.random.key(7), 4))
    assert final.position.shape == (4, 2) and final.command.shape == (4,)
    assert final.distance_to_goal.shape == (4,) and final.route_progress.shape == (4,)
    assert (np.asarray(final.speed) > 1.0).all()  # the cars got going
    # Different towns and weathers give different pictures: hard rain (6) is
    # greyer (less saturated) than the soft rain sunset (14).
    f = np.asarray(frames[:, -1], np.float32)
    saturation = (f.max(-1) - f.min(-1)).mean((1, 2))
    assert saturation[0] < saturation[2] and saturation[1] < saturation[3]


def test_state_fields_have_the_documented_shapes():
    one = jax.tree.map(lambda x: x[0], _some_scenarios())
    s = env.reset(jax.random.key(0), one)
    assert s.position.shape == (2,) and s.heading.shape == () and s.speed.shape == ()
    assert s.vehicle_s.shape == (scenarios.MAX_VEHICLES,)
    assert s.pedestrian_s.shape == (scenarios.MAX_PEDESTRIANS,)
    assert int(s.command) in (2, 3, 4, 5)
    assert float(s.route_progress) == 0.0 and not bool(s.done)
    assert int(one.timeout_steps) == scenarios.timeout_steps(float(one.route_length))


def test_unknown_weather_and_task_list_the_valid_ones():
    with pytest.raises(
        weather.UnknownWeatherError, match="1 \\(clear_noon\\).*14 \\(soft_rain_sunset\\)"
    ):
        scenarios.benchmark("straight", "town1", 2)
    with pytest.raises(scenarios.UnknownTaskError, match="one_turn"):
        scenarios.benchmark("turn", "town1", 1)


def test_every_weather_renders_its_own_picture():
    one = jax.tree.map(lambda x: x[0], scenarios.benchmark("straight", "town1", 1))
    state = env.reset(jax.random.key(0), one)
    rows = jnp.arange(len(weather.NUMBERS))

    def frame(row):
        return env.observe(state.replace(scenario=state.scenario.replace(weather=row)))

    frames = np.asarray(jax.jit(jax.vmap(frame))(rows)).astype(np.float32)
    for i in range(len(rows)):
        for j in range(i):
            assert np.abs(frames[i] - frames[j]).mean() > 3.0, (
                weather.NUMBERS[i],
                weather.NUMBERS[j],
            )
    sunset = frames[weather.index(8)]
    noon = frames[weather.index(1)]
    assert sunset[..., 0].mean() - sunset[..., 2].mean() > noon[..., 0].mean() - noon[..., 2].mean()
