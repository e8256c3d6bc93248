"""The NoCrash suite: its definition, its collision rule, crossing pedestrians and the expert's braking."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive.evaluation import closed_loop, suites
from jaxdrive.sim import dynamics, env, expert, infractions, nocrash, scenarios, traffic, weather, world
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import town as town_lib


def _lane_s(town, lane, xy):
    return route_lib.lane_s(town, lane, xy)


def test_the_suite_is_nocrash_s_shape():
    groups = suites.get_suite("nocrash")
    assert sum(g.episodes for g in groups) == 900
    assert {g.task for g in groups} == set(nocrash.LEVELS)
    assert {g.weather for g in groups} == {1, 3, 6, 8, 10, 14}
    assert {g.town for g in groups} == {"town1", "town2"}
    dense = suites.get_suite("nocrash", tasks=["dense"], towns=["town2"], weathers=[10])
    assert [(g.task, g.town, g.weather, g.indices) for g in dense] == [
        ("dense", "town2", 10, tuple(range(25)))
    ]


@pytest.mark.parametrize("town", ["town1", "town2"])
def test_routes_are_fixed_navigation_routes_apart_from_training_routes(town):
    routes = nocrash.routes(town)
    again = nocrash.routes.__wrapped__(town)
    assert all(np.array_equal(a.xy, b.xy) and a.lanes == b.lanes for a, b in zip(routes, again, strict=True))
    lo, hi = scenarios.length_range(town, "navigation")
    t = town_lib.get_town(town)
    corl2017 = [r for task in scenarios.TASKS[:3] for r in scenarios.benchmark_routes(town, task)]
    for r in routes:
        assert r.turns >= 2 and lo <= r.length <= hi
        # Ends half a metre off the whole metres where training routes and CoRL2017 pairs end.
        for lane, xy in ((r.lanes[0], r.xy[0]), (r.lanes[-1], r.xy[-1])):
            assert abs(_lane_s(t, lane, xy) % 1.0 - 0.5) < 1e-3
        assert not nocrash._near_corl2017(r, corl2017)
    # The training data's random routes (the paper's 200 collection episodes, seed 0) are others.
    if town == "town1":
        for episode in range(200):
            walk = scenarios.random_route(
                town, episode, 400 * dynamics.CRUISE_SPEED * dynamics.DT * 1.3 + 30.0
            )
            assert not nocrash._near_corl2017(walk, routes)


def test_scenarios_are_a_fixed_function_of_the_definition_and_levels_differ():
    a = nocrash.scenario("regular", "town2", 1, 4)
    b = jax.tree.map(lambda x: x[4], nocrash._level_numpy.__wrapped__("regular", "town2"))
    assert all(
        np.array_equal(x, y)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b.replace(weather=a.weather)), strict=True)
    )
    empty = nocrash.scenario("empty", "town2", 1, 4)
    assert np.array_equal(empty.route_xy, a.route_xy)  # the same route under every level
    assert empty.vehicle_active.shape == (0,) and empty.pedestrian_active.shape == (0,)
    assert a.vehicle_active.sum() == 15 and a.pedestrian_active.sum() == 50
    assert a.pedestrian_crossing.sum() == round(nocrash.CROSSING_SHARE * 50)
    assert not (a.pedestrian_crossing & ~a.pedestrian_active).any()
    assert bool(a.collision_ends) and bool(a.pedestrians_pass)
    assert int(a.timeout_steps) == nocrash.timeout_steps(float(a.route_length))
    assert int(a.timeout_steps) == int(np.ceil((a.route_length / (5 / 3.6) + 20) * 10))
    corl2017 = scenarios.benchmark_scenario("navigation_dynamic", "town2", 1, 4)
    assert not corl2017.collision_ends and not corl2017.pedestrian_crossing.any()
    assert nocrash.scenario("regular", "town2", 10, 4).weather == weather.index(10)


def test_weather_10_is_carla_s_wet_sunset():
    assert weather.NAMES[10] == "wet_sunset"
    row = weather.TABLE[weather.index(10)]
    assert weather.param(row, "wetness") > 0.5 and weather.param(row, "rain") == 0.0
    assert weather.index(1) == 0 and weather.index(14) == 5  # the CoRL2017 rows stay where they were
    assert not any(np.array_equal(row, weather.TABLE[i]) for i in range(len(weather.TABLE) - 1))


def test_bad_input_names_the_value_and_the_valid_ones():
    with pytest.raises(
        ValueError, match=r"unknown traffic level\(s\) \['heavy'\] in suite nocrash; valid: \['empty'"
    ):
        suites.get_suite("nocrash", tasks=["heavy"])
    with pytest.raises(
        ValueError, match=r"unknown weather\(s\) \[4\] in suite nocrash; valid: \[1, 3, 6, 8, 10, 14\]"
    ):
        suites.get_suite("nocrash", weathers=[4])
    with pytest.raises(
        nocrash.UnknownTrafficLevelError, match="unknown traffic level 'heavy'; valid traffic levels"
    ):
        nocrash.scenario("heavy", "town1", 1, 0)
    route = nocrash.routes("town1")[0]
    paths = np.zeros((21, traffic.VEHICLE_PATH, 2), np.float32)
    with pytest.raises(scenarios.PaddingError, match="21 vehicles, more than the padding max_vehicles=20"):
        scenarios.make_scenario("town1", route, 1, paths, None, 20, 50)


# --- closed-loop behaviour ----------------------------------------------------------------


def _straight_start(town="town1", metres=60.0):
    """Index of the first NoCrash route of the town that runs straight for its first `metres`."""
    return next(i for i, r in enumerate(nocrash.routes(town)) if r.passages[0][3] > metres)


def _alone(level="regular", town="town1"):
    """A NoCrash scenario (jnp) that starts straight, with all its traffic switched off."""
    sc = jax.tree.map(jnp.asarray, nocrash.scenario(level, town, 1, _straight_start(town)))
    return sc.replace(
        vehicle_active=jnp.zeros_like(sc.vehicle_active),
        pedestrian_active=jnp.zeros_like(sc.pedestrian_active),
    )


def _ahead(sc, distance, lateral=0.0):
    """(point [2], heading [2], left [2]) `distance` m along the route's start, `lateral` m to the left."""
    heading = jnp.stack([jnp.cos(sc.route_heading[0]), jnp.sin(sc.route_heading[0])])
    left = jnp.stack([-heading[1], heading[0]])
    return sc.route_xy[0] + distance * heading + lateral * left, heading, left


def _with_parked_vehicle(sc):
    point, heading, _ = _ahead(sc, 10.0)
    path = point + jnp.arange(sc.vehicle_path.shape[1], dtype=jnp.float32)[:, None] * heading * 1e-3
    return sc.replace(
        vehicle_path=sc.vehicle_path.at[0].set(path), vehicle_active=sc.vehicle_active.at[0].set(True)
    )


def _with_standing_pedestrian(sc):
    point, _, _ = _ahead(sc, 10.0)
    path = jnp.broadcast_to(point, sc.pedestrian_path.shape[1:])
    return sc.replace(
        pedestrian_path=sc.pedestrian_path.at[0].set(path),
        pedestrian_active=sc.pedestrian_active.at[0].set(True),
    )


def _facing_a_building(sc):
    """sc with its first waypoint 6 m short of a building's west face, heading east."""
    boxes = world.build("town1")[2]
    b = int(np.nonzero(boxes.kind == world.BUILDING)[0][0])
    start = jnp.asarray([boxes.centre[b, 0] - boxes.half[b, 0] - 6.0, boxes.centre[b, 1]], jnp.float32)
    xy = start + jnp.arange(sc.route_xy.shape[0], dtype=jnp.float32)[:, None] * jnp.asarray([1.0, 0.0])
    return sc.replace(route_xy=xy, route_heading=jnp.zeros_like(sc.route_heading))


@jax.jit
def _drive_straight(sc, key):
    """Constant steer 0 at cruise speed for 80 steps: (final state, touching [T, 3], done [T])."""

    def policy(state):
        return jnp.float32(0.0), dynamics.CRUISE_SPEED

    state = env.reset(key, sc)
    return env.rollout(policy, state, 80, lambda s: (s.touching, s.done))


@pytest.mark.parametrize(
    "setup, kind",
    [(_with_parked_vehicle, 0), (_with_standing_pedestrian, 1), (_facing_a_building, 2)],
    ids=["vehicle", "pedestrian", "static"],
)
def test_a_collision_ends_the_episode_as_a_failure_at_that_step(setup, kind):
    sc = setup(_alone())
    final, (touching, done) = _drive_straight(sc, jax.random.key(0))
    first = int(np.argmax(np.asarray(touching[:, kind])))
    assert (
        first > 0
        and touching[first, kind]
        and not np.asarray(done[:first]).any()
        and np.asarray(done[first:]).all()
    )
    assert int(final.step) == first + 1 and not bool(final.reached_goal) and bool(final.timed_out)
    (result,) = closed_loop.episode_results(
        jax.tree.map(lambda x: x[None], final), [("regular", "town1", 1, 0)]
    )
    counts = [result[n] for n in ("collision_vehicle", "collision_pedestrian", "collision_other")]
    assert not result["success"] and counts == [int(i == kind) for i in range(3)]
    assert result["steps"] == first + 1
    # Without NoCrash's rule the same drive goes on through the collision.
    _, (_, done_corl) = _drive_straight(sc.replace(collision_ends=jnp.bool_(False)), jax.random.key(0))
    assert not np.asarray(done_corl).any()


def _crossing_pedestrian(sc, distance, side=14.0, crossing=True):
    """sc with pedestrian 0 walking across the route `distance` m ahead, from `side` m to its right."""
    point, _, left = _ahead(sc, distance, -side)
    steps = jnp.arange(sc.pedestrian_path.shape[1], dtype=jnp.float32)[:, None]
    return sc.replace(
        pedestrian_path=sc.pedestrian_path.at[0].set(point + steps * left),
        pedestrian_active=sc.pedestrian_active.at[0].set(True),
        pedestrian_crossing=sc.pedestrian_crossing.at[0].set(crossing),
    )


def test_crossing_pedestrians_cross_roads_between_crossings_and_do_not_wait():
    sc = nocrash.scenario("regular", "town1", 1, 0)
    town = town_lib.get_town("town1")
    ground, origin, _ = world.build("town1")
    xy = sc.pedestrian_path[sc.pedestrian_crossing].reshape(-1, 2)
    far = np.min(np.linalg.norm(xy[:, None] - town.nodes[None], axis=-1), axis=1) > town_lib.PASSAGE + 4
    ij = np.floor((xy - origin) / world.RESOLUTION).astype(int)
    on_road = (ground[ij[:, 1], ij[:, 0]] & 15) == world.ROAD
    assert (on_road & far).sum() > 50  # metres walked across roads away from every junction
    walkers = sc.pedestrian_path[sc.pedestrian_active & ~sc.pedestrian_crossing].reshape(-1, 2)
    far_w = (
        np.min(np.linalg.norm(walkers[:, None] - town.nodes[None], axis=-1), axis=1) > town_lib.PASSAGE + 4
    )
    ij = np.floor((walkers - origin) / world.RESOLUTION).astype(int)
    assert not ((ground[ij[:, 1], ij[:, 0]] & 15) == world.ROAD)[far_w].any()  # the others: at nodes only
    # In front of a moving car a crossing pedestrian walks on; another waits.
    path = jnp.asarray([[0.0, 6.0]]) + jnp.arange(20.0)[None, :, None] * jnp.asarray([0.0, -1.0])
    car = jnp.asarray([[-3.0, 0.0, 0.0]])  # its next step (1.2 m on) is 3 m ahead of the car, in its lane
    for crossing, walks in ((True, True), (False, False)):
        s = traffic.pedestrians_step(
            path, jnp.asarray([4.0]), jnp.asarray([1.3]), jnp.asarray([True]), car, jnp.asarray([2.78]),
            jnp.asarray([True]), crossing=jnp.asarray([crossing]),
        )  # fmt: skip
        assert (float(s[0]) > 4.0) == walks


def test_the_expert_stops_short_of_a_crossing_pedestrian_and_goes_on_once_it_has_crossed():
    side = 20.0  # m: the pedestrian reaches the lane when the car, at cruise speed, would be there
    sc = _crossing_pedestrian(_alone(), 25.0, side)
    state = env.reset(jax.random.key(2), sc)

    def record(s):
        return s.position, s.speed, env.traffic_poses(s)[1][0, :2], s.touching[1]

    _, (position, speed, pedestrian, touching) = jax.jit(
        lambda s: env.rollout(expert.policy, s, 400, record)
    )(state)
    position, speed, pedestrian = map(np.asarray, (position, speed, pedestrian))
    start, heading, left = (np.asarray(v) for v in _ahead(sc, 0.0))
    along = (position - start) @ heading  # the car's centre along the route (m)
    across = (pedestrian - start) @ left  # the pedestrian from the lane's centre line (m)
    stopped = np.nonzero(speed < 0.05)[0]
    stopped = stopped[stopped > 10]
    assert len(stopped) and not np.asarray(touching).any()
    # It stops before the pedestrian's line, with room, and waits while the pedestrian is in its lane.
    assert along[stopped[0]] < 25.0 - (dynamics.LENGTH / 2 + 1.5) and across[stopped[0]] < 2.0
    in_lane, at_centre = np.abs(across) < 2.0, np.abs(across) < 1.0
    assert (speed[in_lane] < 0.05).any() and (speed[at_centre] < 0.5).all()
    # And goes on, past the line, once the pedestrian is across its lane.
    assert along[-1] > 25.0 + dynamics.LENGTH
    passed = np.nonzero(along > 25.0)[0][0]
    assert across[passed] > 2.0


def _walk(path, s, car, clearance, steps=60):
    """A pedestrian's centres [steps, 2] walking `path` [1, R, 2] at 1.3 m/s past the stopped `car` [1, 3]."""
    def step(s, _):
        s = traffic.pedestrians_step(
            path, s, jnp.asarray([1.3]), jnp.asarray([True]), car, jnp.asarray([0.0]), jnp.asarray([True]),
            crossing=jnp.asarray([True]), clearance=clearance,
        )  # fmt: skip
        return s, traffic.path_pose(path, s)[0][0]

    return np.asarray(jax.lax.scan(step, s, None, length=steps)[1])


def test_a_pedestrian_passing_a_stopped_car_keeps_clear_of_its_bumper_in_nocrash_only():
    # A crossing pedestrian walks across the road 0.2 m in front of a stopped car's front face,
    # closer than its collision radius: in NoCrash's scenarios it waits, clear of the bumper.
    car = jnp.asarray([[0.0, 0.0, 0.0]])
    front = dynamics.LENGTH / 2 + 0.2
    path = jnp.asarray([[front, 4.0]]) + jnp.arange(20.0)[None, :, None] * jnp.asarray([0.0, -1.0])
    half = jnp.asarray(infractions.CAR_HALF)

    def touches(centres):
        hits = infractions.circle_hits_box(
            jnp.asarray(centres), infractions.PEDESTRIAN_RADIUS, jnp.zeros(2), half, 0.0
        )
        return bool(np.asarray(hits).any())

    nocrash_walk = _walk(path, jnp.asarray([0.0]), car, traffic.BODY_CLEARANCE)
    corl2017_walk = _walk(path, jnp.asarray([0.0]), car, 0.0)
    assert not touches(nocrash_walk) and nocrash_walk[-1, 1] > 0.5  # it waits beside the corner
    assert touches(corl2017_walk)  # CoRL2017's pedestrians (as its tables were driven) brush past
    nocrash_sc = nocrash.scenario("regular", "town2", 3, 0)
    corl2017_sc = scenarios.benchmark_scenario("navigation_dynamic", "town1", 1, 0)
    assert float(env.pedestrian_clearance(nocrash_sc)) == pytest.approx(traffic.BODY_CLEARANCE)
    assert float(env.pedestrian_clearance(corl2017_sc)) == 0.0


def test_a_pedestrian_waiting_at_the_car_s_front_corner_does_not_hold_the_car_one_in_front_does():
    # The car at the origin facing +x, its lookahead points on the x axis. A crossing pedestrian
    # whose next step is into the car's body waits for it (pedestrians_step), so the car goes on
    # unless the pedestrian stands in its way ahead.
    car = jnp.asarray([0.0, 0.0, 0.0])
    look = jnp.stack([jnp.asarray(traffic.LOOKAHEAD), jnp.zeros_like(jnp.asarray(traffic.LOOKAHEAD))], -1)

    def gap(start, direction):
        path = jnp.asarray([start]) + jnp.arange(20.0)[None, :, None] * jnp.asarray([direction])
        still, one = jnp.asarray([0.0]), jnp.asarray([True])
        return float(traffic.crossing_gap(look, path, still, still, one, car, traffic.BODY_CLEARANCE))

    # At the front left corner (0.5 m ahead of the front, 1.8 m to the side, within the crossing
    # radius of the first lookahead point), walking into the car's side: left out.
    assert gap([2.8, 1.8], [-0.6, -0.8]) == float("inf")
    # The same pedestrian walking away from the body does not wait for it, and is read.
    assert gap([2.8, 1.8], [0.0, 1.0]) == traffic.LOOKAHEAD[0]
    # In front of the car, walking into its front: it waits, in the car's way, and holds it.
    assert gap([3.6, 0.5], [-1.0, 0.0]) == traffic.LOOKAHEAD[0]


def _pinwheel(radius, twist):
    """Three vehicles `radius` m from a junction's centre, 120 degrees apart, each heading at the
    centre turned by `twist` degrees: each one's lookahead crosses the next one's path nearer
    the next, so each yields to the next, in a ring."""
    xy, look = [], []
    for i in range(3):
        angle = np.deg2rad(120 * i)
        position = radius * np.array([np.cos(angle), np.sin(angle)])
        heading = angle + np.pi + np.deg2rad(twist)
        xy.append(position)
        look.append(position + traffic.LOOKAHEAD[:, None] * np.array([np.cos(heading), np.sin(heading)]))
    return jnp.asarray(np.array(look), jnp.float32), jnp.asarray(np.array(xy), jnp.float32)


def test_a_ring_of_vehicles_waiting_for_each_other_opens_in_nocrash_only():
    nobody = (jnp.zeros((0, 2)), jnp.zeros(0, bool))
    look, xy = _pinwheel(8.0, 10.0)
    ring = np.asarray(traffic.gaps(look, xy, jnp.ones(3, bool), *nobody)[0])
    opened = np.asarray(traffic.gaps(look, xy, jnp.ones(3, bool), *nobody, break_rings=True)[0])
    assert np.isfinite(ring).all()  # each waits for the next, for good
    assert opened[0] == np.inf and np.array_equal(opened[1:], ring[1:])  # the lowest index goes
    # Closer in, a vehicle of the ring has its body on the first one's path: the ring stays.
    look, xy = _pinwheel(6.0, 20.0)
    ring = np.asarray(traffic.gaps(look, xy, jnp.ones(3, bool), *nobody)[0])
    kept = np.asarray(traffic.gaps(look, xy, jnp.ones(3, bool), *nobody, break_rings=True)[0])
    assert np.isfinite(ring).all() and np.array_equal(kept, ring)


def test_collisions_reads_the_speeds_before_a_hit_and_the_experts_warning():
    from jaxdrive.evaluation import collisions

    sc = _crossing_pedestrian(_alone(), 15.0, 12.0).replace(timeout_steps=jnp.int32(250))
    scenarios, keys = jax.tree.map(lambda x: x[None], sc), jax.random.PRNGKey(2)[None]

    def never_brakes(params, states):  # straight on at the cruise speed, whatever is ahead
        return jnp.zeros_like(states.speed), states.scenario.cruise_speed, None, None

    ids = [("regular", "town1", 1, 0)]
    (hit,) = collisions.before_collisions(collisions.drive_recorded(never_brakes, None, scenarios, keys), ids)
    cruise = float(sc.cruise_speed) * 3.6
    assert hit["kind"] == "pedestrian" and hit["step"] > 3 * collisions.STEPS_PER_S
    np.testing.assert_allclose(hit["speed_kmh"], cruise, rtol=0.02)  # it never slowed
    np.testing.assert_allclose(hit["driver_target_kmh"], cruise, rtol=1e-5)
    expert_at_hit, *_, expert_3s_before = hit["expert_target_kmh"]
    assert expert_at_hit < 0.5 * cruise and expert_3s_before > 0.5 * cruise  # it would have braked
    assert collisions.WARNED_S <= hit["expert_warning_s"] < 3.0
    summary = collisions.summarise([hit], 1)
    assert summary["kinds"]["pedestrian"] | {"mean_speed_kmh": None} == {
        "collisions": 1, "mean_speed_kmh": None, "expert_warned": 1, "car_slowed": 0,
    }  # fmt: skip
    assert "| regular town1 w1 #0 | pedestrian |" in collisions.markdown(summary, [hit], "t")
    # The expert itself stops short of the pedestrian: nothing to report.
    records = collisions.drive_recorded(closed_loop.expert_policy(), None, scenarios, keys)
    assert collisions.before_collisions(records, ids) == []
