"""Replanning: after a wrong turn the car gets the shortest route from its lane, as in CARLA 0.8."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive.sim import env, expert, scenarios
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import town as town_lib


def runs(values):
    return [int(v) for i, v in enumerate(values) if i == 0 or v != values[i - 1]]


def _turn_at_a_crossroads():
    """A town1 one_turn episode whose turn is at a 4-way junction (so going straight is possible)."""
    town = town_lib.get_town("town1")
    for i, r in enumerate(scenarios.benchmark_routes("town1", "one_turn")):
        turns = [p for p in r.passages if p[1] != "straight"]
        if turns[0][2] and town.degree(turns[0][0]) == 4:
            return i, r
    raise AssertionError("no one_turn route turns at a crossroads")


def _straight_at_the_turn(state):
    """The expert, except that it drives straight on through its route's turn."""
    steer, target = expert.policy(state)
    turning = (state.route_lane < 0) & (
        (state.command == route_lib.LEFT) | (state.command == route_lib.RIGHT)
    )
    return jnp.where(turning, 0.0, steer), target


@jax.jit
def _drive(scenario):
    state = env.reset(jax.random.key(0), scenario)
    record = lambda s: (s.command, s.route_lane, s.route_index)  # noqa: E731
    return env.rollout(_straight_at_the_turn, state, 2500, record)


def test_a_wrong_turn_costs_time_not_the_episode():
    index, route = _turn_at_a_crossroads()
    empty = scenarios.benchmark("one_turn", "town1", 1, max_vehicles=0, max_pedestrians=0)
    scenario = jax.tree.map(lambda x: x[index], empty)
    # The original timeout leaves no time for the detour: give it the time.
    final, (command, lane, route_index) = _drive(scenario.replace(timeout_steps=jnp.int32(2500)))
    steps = int(final.step)
    command, lane, route_index = (np.asarray(a)[:steps] for a in (command, lane, route_index))
    assert bool(final.reached_goal) and steps > int(scenario.timeout_steps)
    assert int(final.collisions_other) == 0 and int(final.offroad_events) == 0
    # Replanned once, onto the lane straight on from the turn, whose route goes round the block.
    assert runs(lane) == [-1, int(final.route_lane)]
    town = town_lib.get_town("town1")
    turn_lane = route.lanes[0]
    straight_on = (
        turn_lane[1],
        int(town.neighbour[turn_lane[1], town_lib.direction_code(town.direction(*turn_lane))]),
    )
    assert town.directed_edges()[int(final.route_lane)] == straight_on
    # The commands after replanning are the new route's, which has turns the old one had not.
    new_route = route_lib.routes_from_lanes(
        "town1", route.lanes[-1], round(route_lib.lane_s(town, route.lanes[-1], route.xy[-1]), 3)
    )
    new_route = new_route[int(final.route_lane)]
    after = lane >= 0
    first = int(route_index[after][0])
    assert runs(command[after]) == runs(new_route.command[first:])
    assert runs(command[after]).count(route_lib.LEFT) + runs(command[after]).count(route_lib.RIGHT) >= 2
    assert float(final.route_progress) == 1.0


def test_the_expert_on_its_route_never_replans():
    batch = scenarios.benchmark("navigation", "town2", 1, num=4, max_vehicles=0, max_pedestrians=0)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 4), batch)
    steps = int(batch.timeout_steps.max())
    final, lanes = jax.jit(jax.vmap(lambda s: env.rollout(expert.policy, s, steps, lambda s: s.route_lane)))(
        states
    )
    assert bool(final.reached_goal.all()) and bool((lanes == -1).all())


@pytest.mark.parametrize("town_name", town_lib.TOWN_NAMES)
def test_every_lane_has_a_route_to_every_goal_that_fits(town_name):
    town = town_lib.get_town(town_name)
    for goal_lane in town.directed_edges():
        goal_s = town.length(*goal_lane) - town_lib.PASSAGE
        routes = route_lib.routes_from_lanes(town_name, goal_lane, goal_s)
        assert len(routes) == len(town.directed_edges()) <= route_lib.MAX_LANES
        for lane, r in zip(town.directed_edges(), routes, strict=True):
            assert r.lanes[0] == lane and r.lanes[-1] == goal_lane
            assert len(r.xy) <= env.MAX_WAYPOINTS
            assert np.linalg.norm(r.xy[-1] - route_lib.lane_point(town, goal_lane, goal_s)) < 1e-3
