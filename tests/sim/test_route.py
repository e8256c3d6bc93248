"""Routes and commands on known roads of town1."""

import numpy as np
import pytest

from jaxdrive.sim import route as route_lib
from jaxdrive.sim import scenarios
from jaxdrive.sim import town as town_lib


def lanes(town, *names):
    idx = [town.names.index(n) for n in names]
    return tuple(zip(idx, idx[1:], strict=False))


def runs(values):
    """Collapsed runs of equal values: [2, 2, 3, 3, 2] -> [2, 3, 2]."""
    return [int(v) for i, v in enumerate(values) if i == 0 or v != values[i - 1]]


def test_commands_along_a_known_route():
    town = town_lib.get_town("town1")
    # East along y=90, left at the 4-way b1, straight through the 4-way b2,
    # right at the T b3, straight through the T c3, right round the corner d3.
    path = lanes(town, "a1", "b1", "b2", "b3", "c3", "d3", "d1")
    r = route_lib.build(town, path, 30.0, 50.0)
    shortest = route_lib.build(
        town, route_lib.plan(town, path[0], path[-1], 30.0, 50.0), 30.0, 50.0
    )
    assert shortest.length <= r.length + 1e-6
    f, left, right, straight = 2, 3, 4, 5
    assert runs(r.command) == [f, left, f, straight, f, right, f, straight, f]
    assert r.turns == 3  # two at intersections and the corner, which gets "follow lane"
    # The left command starts COMMAND_LEAD m before the passage, 20 m before b1's centre (x = 100).
    first_left = int(np.argmax(r.command == left))
    assert abs(r.xy[first_left, 0] - (100 - town_lib.PASSAGE - route_lib.COMMAND_LEAD)) <= 1.0
    assert abs(r.xy[first_left, 1] - 88.0) < 1e-3  # right lane of an eastward road
    # and lasts through the turn: it ends heading north.
    last_left = len(r.command) - 1 - int(np.argmax(r.command[::-1] == left))
    assert abs(r.heading[last_left] - np.pi / 2) < 0.1
    # Waypoints 1 m apart on the lane centre.
    gaps = np.linalg.norm(np.diff(r.xy, axis=0), axis=1)
    assert np.allclose(gaps[:-1], 1.0, atol=0.02)


def test_planner_never_makes_u_turns_and_reaches_goals_behind():
    town = town_lib.get_town("town2")
    lane = lanes(town, "a", "b")[0]
    path = route_lib.plan(
        town, lane, lane, 40.0, 10.0
    )  # goal behind the start: drive round a block
    assert path[0] == lane and path[-1] == lane and len(path) > 2
    for (u, v), (v2, w) in zip(path, path[1:], strict=False):
        assert v == v2 and w != u


@pytest.mark.parametrize("town", town_lib.TOWN_NAMES)
def test_benchmark_tasks_mean_what_they_say(town):
    for task, ok in (
        ("straight", lambda t: t == 0),
        ("one_turn", lambda t: t == 1),
        ("navigation", lambda t: t >= 2),
    ):
        routes = scenarios.benchmark_routes(town, task)
        assert len(routes) == 25
        assert all(ok(r.turns) for r in routes), task
        assert len({(r.lanes, round(r.length)) for r in routes}) == 25
    dynamic, static = (
        scenarios.benchmark_routes(town, "navigation_dynamic"),
        scenarios.benchmark_routes(town, "navigation"),
    )
    assert [r.lanes for r in dynamic] == [r.lanes for r in static]
    assert [r.length for r in dynamic] == [r.length for r in static]


def test_unknown_town_lists_the_valid_ones():
    with pytest.raises(town_lib.UnknownTownError, match="town1"):
        town_lib.get_town("town3")
