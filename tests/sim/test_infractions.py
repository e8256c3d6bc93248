"""Collisions, off-road and opposite-lane detection, and the ground map they read."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive.sim import env, infractions, scenarios, world
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import town as town_lib

TOWN = town_lib.get_town("town1")
LANE = (TOWN.names.index("b0"), TOWN.names.index("b1"))  # x = 100, northbound lane at x = 102


def texel(x, y):
    ground, origin, _ = world.build("town1")
    i, j = int((y - origin[1]) / world.RESOLUTION), int((x - origin[0]) / world.RESOLUTION)
    return ground[i, j] & 15, ground[i, j] >> 4


def test_ground_map_cross_section():
    y = 45.0  # mid-block on the road x = 100
    assert texel(102.0, y) == (world.ROAD, 2)  # northbound lane: direction N (code 1) + 1
    assert texel(98.0, y) == (world.ROAD, 4)  # southbound lane: S (code 3) + 1
    assert texel(105.5, y)[0] == world.SIDEWALK
    assert texel(109.0, y)[0] in (world.GRASS, world.LOT)
    # Stop line across the incoming lane before the 4-way b1 (100, 90); zebra further in.
    assert texel(102.0, 90 - 7.6)[0] == world.MARKING
    assert texel(98.0, 90 - 7.6)[0] == world.ROAD
    # No lane direction inside the intersection.
    assert texel(101.0, 91.0) == (world.ROAD, 0)


def test_lane_shares_on_lane_opposite_lane_and_sidewalk():
    w = world.stacked_world()
    north = jnp.float32(np.pi / 2)

    def shares(x, y, heading=north):
        off, opp = infractions.lane_shares(w, 0, jnp.array([x, y], jnp.float32), heading)
        return float(off), float(opp)

    assert shares(102.0, 45.0) == (0.0, 0.0)
    assert shares(98.0, 45.0) == (0.0, 1.0)  # wrong side of the road
    assert shares(98.0, 45.0, jnp.float32(-np.pi / 2)) == (0.0, 0.0)  # right side, southbound
    assert shares(106.0, 45.0) == (1.0, 0.0)  # on the sidewalk
    off, _ = shares(104.0, 45.0)
    assert 0.3 < off < 0.7  # straddling the curb


def test_collisions_with_each_kind():
    pos, yaw = jnp.array([102.0, 45.0]), jnp.float32(np.pi / 2)
    none_v = (jnp.zeros((1, 2)) + 1e6, jnp.zeros(1), jnp.ones(1, bool))
    none_p = (jnp.zeros((1, 2)) + 1e6, jnp.ones(1, bool))
    no_static = world.padding_boxes(1, jnp)

    def hit(vehicles=none_v, pedestrians=none_p, static=no_static):
        return tuple(bool(b) for b in infractions.collisions(pos, yaw, *vehicles, *pedestrians, static))

    assert hit() == (False, False, False)
    # A car 4 m ahead in the same lane overlaps (cars are 4.6 m long); 5 m ahead it does not.
    assert hit(vehicles=(jnp.array([[102.0, 49.0]]), jnp.array([np.pi / 2]), jnp.ones(1, bool)))[0]
    assert not hit(vehicles=(jnp.array([[102.0, 50.0]]), jnp.array([np.pi / 2]), jnp.ones(1, bool)))[0]
    # A car crossing at right angles just in front of the bumper.
    assert hit(vehicles=(jnp.array([[102.0, 48.0]]), jnp.array([0.0]), jnp.ones(1, bool)))[0]
    assert not hit(vehicles=(jnp.array([[102.0, 48.5]]), jnp.array([0.0]), jnp.ones(1, bool)))[0]
    assert hit(pedestrians=(jnp.array([[103.2, 45.0]]), jnp.ones(1, bool)))[1]
    assert not hit(pedestrians=(jnp.array([[103.5, 45.0]]), jnp.ones(1, bool)))[1]
    pole = no_static.replace(
        centre=jnp.array([[103.0, 46.0]]),
        half=jnp.array([[0.12, 0.12]]),
        z1=jnp.array([6.0]),
        kind=jnp.array([world.POLE]),
    )
    assert hit(static=pole)[2]
    crown = pole.replace(z0=jnp.array([2.2]))  # tree crowns start above the car
    assert not hit(static=crown)[2]


def test_driving_into_a_building_counts_one_collision():
    """The car drives across the sidewalk into a building: off-road, then one 'other' collision."""
    r = route_lib.build(TOWN, (LANE,), 20.0, 60.0)
    sc = scenarios.make_scenario("town1", r, 1, max_vehicles=0, max_pedestrians=0)
    state = env.reset(jax.random.key(0), jax.tree.map(jnp.asarray, sc))
    _, _, boxes = world.build("town1")
    x, y = boxes.centre[:, 0], boxes.centre[:, 1]
    east = (boxes.kind == world.BUILDING) & (np.abs(y - 45) < boxes.half[:, 1]) & (x > 100) & (x < 140)
    assert east.any()
    state = state.replace(position=jnp.array([102.0, 45.0]), heading=jnp.float32(0.0))

    def body(s, _):
        return env.step(s, 0.0), None

    final, _ = jax.jit(lambda s: jax.lax.scan(body, s, None, length=120))(state)
    assert int(final.collisions_other) == 1  # contact persists: one event
    assert int(final.offroad_events) == 1 and int(final.offroad_steps) > 20
    assert int(final.collisions_vehicle) == 0 and int(final.collisions_pedestrian) == 0
