"""The agents' preprocessing on our own 800 x 600 render equals the simulator's direct 88 x 200 frame."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from jaxdrive.carla import policy as policy_lib
from jaxdrive.sim import env, render, scenarios


@pytest.fixture(scope="module")
def views():
    """(direct 88 x 200 frame, the full 800 x 600 render of the same view): town1, clear noon, traffic."""
    scenario = scenarios.benchmark_scenario("navigation_dynamic", "town1", 1, 3)
    state = env.reset(jax.random.PRNGKey(0), scenario)
    for _ in range(5):
        state = jax.jit(env.step)(state, 0.0)
    direct = np.asarray(jax.jit(env.observe)(state))
    world = env._world()
    cam_xy = render.camera_pose(state.position, state.heading)
    vehicles, pedestrians = env.traffic_poses(state)
    sc = state.scenario
    boxes = render.scene_boxes(
        world.boxes[sc.town],
        cam_xy,
        state.heading,
        vehicles,
        sc.vehicle_active,
        pedestrians,
        sc.pedestrian_active,
    )
    row = jnp.asarray(render.weather_lib.TABLE)[sc.weather]
    full_camera = functools.partial(
        render.render_camera, rows=np.arange(render.IMAGE_H), cols=np.arange(render.IMAGE_W)
    )
    full = np.asarray(jax.jit(full_camera)(world, sc.town, row, cam_xy, state.heading, boxes))
    return direct, full


def test_preprocessed_800x600_render_equals_the_direct_frame(views):
    direct, full = views
    assert full.shape == (600, 800, 3)
    bgra = np.concatenate([full[..., ::-1], np.full((600, 800, 1), 255, np.uint8)], -1)
    frame = policy_lib.camera_to_frame(bgra, "bgra").astype(int)
    diff = np.abs(frame - direct.astype(int))
    # Measured: mean 4.8 (of 255), max 124. The direct frame casts one ray per pixel, the
    # agent's bilinear resize averages about 9 x 8 camera pixels, so textures and edges differ.
    assert diff.mean() < 6.0, (diff.mean(), diff.max())
    assert np.percentile(diff, 90) <= 20  # measured 15
    # The geometry is aligned to within a pixel: any 1-pixel shift of the direct frame is further.
    inner = np.s_[2:-2, 2:-2]
    aligned = diff[inner].mean()
    for shift in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        shifted = np.roll(direct.astype(int), shift, axis=(0, 1))
        assert np.abs(frame - shifted)[inner].mean() > aligned + 1.0, shift
    # Point sampling (nearest) picks nearly the direct frame's own rays: mean measured 0.96.
    crop = full[policy_lib.CROP_TOP : policy_lib.CROP_BOTTOM]
    nearest = np.asarray(Image.fromarray(crop).resize((200, 88), Image.NEAREST)).astype(int)
    assert np.abs(nearest - direct.astype(int)).mean() < 1.5
