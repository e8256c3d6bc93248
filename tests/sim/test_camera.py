"""Camera geometry: the renderer's pixels against a hand-written pinhole model of the camera."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive.sim import render, world
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import town as town_lib

# The CoRL2017 camera, written out again by hand: 800 x 600, 100 deg FOV,
# pitched 15 deg down, 1.4 m up; crop rows 115:510, resized to 200 x 88.
F = 400.0 / np.tan(np.radians(50.0))
THETA = np.radians(15.0)


def pinhole(forward, left, up=-1.4):
    """(row, col) in the 88 x 200 output of a point (m) relative to the camera."""
    zc = forward * np.cos(THETA) - up * np.sin(THETA)
    yc = -forward * np.sin(THETA) - up * np.cos(THETA)
    u = 400.0 + F * (-left) / zc
    v = 300.0 + F * yc / zc
    return (v - 115.0) * 88.0 / 395.0 - 0.5, u / 4.0 - 0.5


def forward_of_row(row):
    """Distance ahead (m) at which the centre of output row `row` meets the ground."""
    v = 115.0 + (row + 0.5) * 395.0 / 88.0
    k = (v - 300.0) / F
    return 1.4 * (np.cos(THETA) - k * np.sin(THETA)) / (np.sin(THETA) + k * np.cos(THETA))


def test_horizon_row_is_where_the_pitch_puts_it():
    expected = (300.0 - F * np.tan(THETA) - 115.0) * 88.0 / 395.0 - 0.5
    assert abs(render.horizon_row() - expected) < 1e-9
    assert 20.5 < expected < 21.5
    up = render.camera_rays()[:, 100, 2]
    assert (up[: int(np.floor(expected)) + 1] > 0).all()
    assert (up[int(np.ceil(expected)) :] < 0).all()


def test_rendered_horizon_separates_sky_and_ground():
    w = world.stacked_world()
    # Nothing but ground and sky: the boxes are far away.
    boxes = world.padding_boxes(4, jnp)
    clear_noon = jnp.asarray(render.weather_lib.TABLE[0])
    far_away = jnp.array([-500.0, -500.0])
    draw = jax.jit(render.render, static_argnums=1)
    frame = np.asarray(draw(w, 0, clear_noon, far_away, jnp.float32(0.0), boxes, 0)).astype(int)
    h = render.horizon_row()
    sky, ground = frame[: int(h) - 1], frame[int(h) + 2 :]
    assert (sky[..., 2] > sky[..., 0] + 20).all()  # blue sky
    assert (ground[..., 1] > ground[..., 2]).mean() > 0.9  # green grass


def test_straight_road_edges_and_centre_line_where_the_pinhole_model_puts_them():
    town = town_lib.get_town("town1")
    lane = (town.names.index("b0"), town.names.index("b1"))  # x = 100, heading north, 90 m long
    car = route_lib.lane_point(town, lane, 12.0)
    yaw = np.pi / 2
    cam = np.asarray(car) + 2.0 * np.array([0.0, 1.0])
    cls = np.asarray(
        render.ground_classes(world.stacked_world(), 0, jnp.asarray(cam, jnp.float32), jnp.float32(yaw))
    )
    rows = [r for r in range(40, 88) if forward_of_row(r) < 60.0]
    assert len(rows) > 30
    checked_marks = 0
    checked_edges = 0
    for r in rows:
        x = forward_of_row(r)
        # Right road edge: 2 m right of the lane centre.
        _, c_edge = pinhole(x, -2.0)
        road = (cls[r] == world.ROAD) | (cls[r] == world.MARKING)
        first_off = 100 + int(np.argmin(road[100:]))
        if c_edge < 198.0:  # the edge is in the picture
            assert abs(first_off - (c_edge + 0.5)) <= 1.0, (r, first_off, c_edge)
            checked_edges += 1
        # Centre line (dashed): 2 m left of the lane centre.
        # The line is two 0.2 m texels wide, so it covers lateral 1.8 .. 2.2 m.
        marks = np.nonzero(cls[r, :100] == world.MARKING)[0]
        if len(marks) and marks.min() > 0:
            _, c_outer = pinhole(x, 2.2)
            _, c_inner = pinhole(x, 1.8)
            assert c_outer - 1.0 <= marks.min() and marks.max() <= c_inner + 1.0, (
                r,
                marks,
                c_outer,
                c_inner,
            )
            checked_marks += 1
    assert checked_marks >= 10 and checked_edges >= 30


def test_world_records_have_their_documented_shapes():
    w = world.stacked_world()
    t, h, wd = w.ground.shape
    assert w.ground.dtype == jnp.uint8 and w.origin.shape == (t, 2) and w.shape.shape == (t, 2)
    b = w.boxes
    nb = b.count
    assert b.centre.shape == b.half.shape == (t, nb, 2) and b.colour.shape == (t, nb, 3)
    assert b.z0.shape == b.z1.shape == b.yaw.shape == b.kind.shape == b.variant.shape == (t, nb)
    assert b.kind.dtype == b.variant.dtype == jnp.int32
    assert (np.asarray(b.yaw) == 0).all()  # static boxes are axis-aligned
    pose = jnp.zeros((3, 3))
    active = jnp.ones(3, bool)
    scene = render.scene_boxes(b[0], jnp.zeros(2), 0.0, pose, active, pose, active)
    assert scene.count == render.K_STATIC + 3 + 3
    assert scene.centre.shape == (scene.count, 2) and scene.colour.shape == (scene.count, 3)
    kinds = np.asarray(scene.kind[render.K_STATIC :])
    assert (kinds == [world.VEHICLE] * 3 + [world.PEDESTRIAN] * 3).all()
