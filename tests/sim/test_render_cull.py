"""The culled ray casting (render's strips) meets what tracing every box meets, bit for bit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive.sim import env, expert, render, scenarios, weather, world
from tests.sim import test_classes

FRAMES = 24  # poses per town


def _states(town, seed):
    """FRAMES states of `town`: the navigation_dynamic starts, then every car moved at random.

    Half sit anywhere on the map with any heading (inside buildings too); the other half are
    driven poses with vehicle 0 parked 0-10 m ahead of the camera (at 0, the camera is inside it).
    """
    b = scenarios.benchmark("navigation_dynamic", town, 1)
    b = jax.tree.map(lambda x: jnp.concatenate([x] * -(-FRAMES // x.shape[0]))[:FRAMES], b)
    keys = jax.random.split(jax.random.key(seed), FRAMES)
    states = jax.jit(jax.vmap(env.reset))(keys, b)
    states, _ = jax.jit(jax.vmap(lambda s: env.rollout(expert.policy, s, 20)))(states)
    rng = np.random.default_rng(seed)
    w = env._world()
    t = states.scenario.town[0]
    size = np.asarray(w.shape[t], np.float32)[::-1] * world.RESOLUTION  # (x, y) extent (m)
    anywhere = np.asarray(w.origin[t]) + rng.uniform(0, 1, (FRAMES, 2)) * size
    half = FRAMES // 2
    position = jnp.asarray(np.where(np.arange(FRAMES)[:, None] < half, anywhere, states.position))
    heading = jnp.where(
        jnp.arange(FRAMES) < half,
        jnp.asarray(rng.uniform(-np.pi, np.pi, FRAMES), jnp.float32),
        states.heading,
    )
    weather_index = jnp.asarray(rng.integers(0, len(weather.TABLE), FRAMES), jnp.int32)
    states = states.replace(
        position=position, heading=heading, scenario=states.scenario.replace(weather=weather_index)
    )
    ahead = jnp.asarray(rng.uniform(0, 10, FRAMES), jnp.float32).at[half].set(render.CAMERA_FORWARD)
    parked = jax.jit(jax.vmap(test_classes.with_vehicle_ahead))(states, ahead)
    return jax.tree.map(lambda p, s: jnp.where(_rows(jnp.arange(FRAMES) >= half, p), p, s), parked, states)


def _rows(mask, x):
    return mask.reshape(mask.shape + (1,) * (x.ndim - 1))


def _frame_and_hits(state, cull, supersample):
    sc = state.scenario
    cam_xy, boxes = env._camera_and_boxes(state)
    frame = env.observe(state, supersample, cull=cull)
    rays, t_ground, grid = render._camera_grid(state.heading, supersample, cull)
    hits = render._hits(env._world(), sc.town, cam_xy, rays, t_ground, boxes, render.K_STATIC, grid)
    h, w = render.OUT_H * supersample, render.OUT_W * supersample
    order = (lambda x: render._unstrip(x, supersample)) if cull else (lambda x: x.reshape(h, w))
    cls = render.classes(env._world(), sc.town, cam_xy, state.heading, boxes, cull=cull)
    return frame, cls, tuple(order(x) for x in (hits.t_box, hits.box, hits.axis))


@pytest.fixture(scope="module", params=[("town1", 0), ("town2", 1)], ids=["town1", "town2"])
def states(request):
    return _states(*request.param)


@pytest.mark.parametrize("supersample", [1, 2])
def test_culled_frames_hits_and_class_maps_are_those_of_tracing_every_box(states, supersample):
    run = jax.jit(jax.vmap(_frame_and_hits, in_axes=(0, None, None)), static_argnums=(1, 2))
    culled, every = run(states, True, supersample), run(states, False, supersample)
    for a, b in zip(jax.tree.leaves(culled), jax.tree.leaves(every), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    t_box = np.asarray(every[2][0])
    assert (t_box < render._FAR).mean() > 0.1  # the poses do show boxes


def test_strips_keep_few_of_the_boxes(states):
    """Culling is real: on driven poses a strip traces a small share of the frame's boxes."""

    def counts(state):
        cam_xy, boxes = env._camera_and_boxes(state)
        return render._strip_boxes(boxes, cam_xy, state.heading, render.K_STATIC, 1)[1], boxes.count

    count, total = jax.jit(jax.vmap(counts))(states)
    driven = np.asarray(count)[FRAMES // 2 :]
    assert driven.shape[1] == render.OUT_W // render.STRIP_COLS
    assert 0 < driven.mean() < 0.35 * int(total[0])


def test_strip_order_round_trips():
    x = np.arange(3 * render.OUT_H * 2 * render.OUT_W * 2).reshape(3, -1)
    back = render._unstrip(render._strips(x, 2), 2)
    np.testing.assert_array_equal(back, x.reshape(3, render.OUT_H * 2, render.OUT_W * 2))
    assert not np.array_equal(render._strips(x, 2), x)
