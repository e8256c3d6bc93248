"""The class map (render.classes, env.observe_classes) against the frame it labels; frames as before."""

import hashlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive.sim import env, render, scenarios, weather, world

# sha256 of env.observe's uint8 frame of each _pinned_states() state, computed
# with the renderer as it was before the class map shared its ray casting (and
# checked then against 8 more frames, supersampled frames and render_camera).
# The trained models and every recorded result read these frames. A change of
# jax/XLA that rounds differently may need new pins; a change of the code must not.
PINNED_SHA256 = (
    "34fbd0afeb86f98e516e2dd05d495f224bff00251a7aa83973d7e343716be82d",
    "f9533fd7b72572c79d60ec71c00682faf8949ff6b6ea44fd3d7dc563e7cec3c1",
    "94eca296b614832e7a18ceecf4e84d7d25996629b73e88a05659e90a6fac2af6",
)


def start_state(task, town, weather_number, index):
    sc = jax.tree.map(jnp.asarray, scenarios.benchmark_scenario(task, town, weather_number, index))
    return env.reset(jax.random.key(index), sc)


def with_vehicle_ahead(state, distance=8.0):
    """The state with vehicle 0 parked `distance` m ahead of the car's centre, facing the same way."""
    sc = state.scenario
    heading = jnp.stack([jnp.cos(state.heading), jnp.sin(state.heading)])
    along = distance + jnp.arange(sc.vehicle_path.shape[1], dtype=jnp.float32)
    path = state.position + along[:, None] * heading
    sc = sc.replace(
        vehicle_path=sc.vehicle_path.at[0].set(path), vehicle_active=sc.vehicle_active.at[0].set(True)
    )
    return state.replace(scenario=sc, vehicle_s=state.vehicle_s.at[0].set(0.0))


def _pinned_states():
    return [
        start_state("navigation_dynamic", "town1", 1, 0),
        with_vehicle_ahead(start_state("straight", "town1", 1, 0)),
        start_state("navigation_dynamic", "town2", 6, 3).replace(step=jnp.int32(17)),
    ]


_observe = jax.jit(env.observe)
_observe_classes = jax.jit(env.observe_classes)


@pytest.fixture(scope="module")
def pinned():
    """(state, frame, class map) of each pinned state."""
    return [(s, np.asarray(_observe(s)), np.asarray(_observe_classes(s))) for s in _pinned_states()]


def test_frames_are_those_rendered_before_the_class_map(pinned):
    for (_, frame, _), expected in zip(pinned, PINNED_SHA256, strict=True):
        assert frame.dtype == np.uint8 and frame.shape == (88, 200, 3)
        assert hashlib.sha256(frame.tobytes()).hexdigest() == expected


def test_class_map_shape_and_classes(pinned):
    for _, _, cls in pinned:
        assert cls.shape == (88, 200) and cls.dtype == np.int32
        assert cls.min() >= 0 and cls.max() < len(render.CLASSES)
    counts = np.bincount(np.concatenate([c.ravel() for _, _, c in pinned]), minlength=8)
    for name in (
        "road",
        "lane_marking",
        "sidewalk",
        "vehicle",
        "pedestrian",
        "building",
        "vegetation",
        "sky",
    ):
        assert counts[render.CLASSES.index(name)] > 0, name


def test_road_pixels_are_road_coloured_and_sky_is_above_the_horizon(pinned):
    _, frame, cls = pinned[0]  # clear noon (weather 1), no rain, no clouds
    row = weather.TABLE[weather.index(1)]
    light = np.asarray(weather.param(row, "light"))
    ambient, sun = weather.param(row, "ambient"), np.asarray(weather.param(row, "sun_dir"))
    base = render._GROUND[world.ROAD, :3] * light * (ambient + (1 - ambient) * max(sun[2], 0.0))
    amplitude = render._GROUND[world.ROAD, 3] * 0.8  # the texture: (fine + 0.6 coarse) in +-0.8
    near = np.zeros(cls.shape, bool)
    near[60:] = True  # within ~10 m: the haze moves the colour by < 3 %
    road = (cls == render.CLASS_ROAD) & near
    assert road.sum() > 2000
    ratio = frame[road].astype(np.float64) / 255.0 / base
    assert (ratio > 1 - amplitude - 0.05).all() and (ratio < 1 + amplitude + 0.05).all()
    assert abs(np.median(ratio) - 1.0) < 0.05
    marking = frame[cls == render.CLASS_LANE_MARKING].mean(-1)
    assert marking.size > 100 and np.median(marking) > 2 * np.median(frame[road].mean(-1))
    sky_rows = np.nonzero((cls == render.CLASS_SKY).any(1))[0]
    assert sky_rows.size > 0 and sky_rows.max() < render.horizon_row()
    sky = frame[cls == render.CLASS_SKY].astype(int)
    assert (sky[:, 2] > sky[:, 0] + 20).all()  # blue


def test_vehicle_ahead_is_labelled_vehicle_exactly_where_it_is_drawn(pinned):
    state, frame, cls = pinned[1]
    without = state.replace(
        scenario=state.scenario.replace(vehicle_active=jnp.zeros_like(state.scenario.vehicle_active))
    )
    empty_frame, empty_cls = np.asarray(_observe(without)), np.asarray(_observe_classes(without))
    vehicle = cls == render.CLASS_VEHICLE
    assert vehicle.sum() > 500 and not (empty_cls == render.CLASS_VEHICLE).any()
    # The car 8 m ahead is in the middle of the picture, below the horizon's level and above it.
    rows, cols = np.nonzero(vehicle)
    assert abs(cols.mean() - 99.5) < 3 and rows.min() < render.horizon_row() < rows.max()
    drawn = (frame != empty_frame).any(-1)
    assert np.array_equal(drawn, vehicle)
    assert np.array_equal(cls[~vehicle], empty_cls[~vehicle])


def test_class_map_of_a_batch_is_vmappable(pinned):
    states = jax.tree.map(lambda *xs: jnp.stack(xs), *[s for s, _, _ in pinned])
    batch = np.asarray(jax.jit(jax.vmap(env.observe_classes))(states))
    assert np.array_equal(batch, np.stack([c for _, _, c in pinned]))
