"""Training routes that cover a town's manoeuvres: every junction turn and every corner.

A manoeuvre is a lane into a node and a lane out of it: at an intersection
each of left / right / straight that the node allows from each approach, at a
corner its one bend. `coverage_scenarios` gives one short episode per
manoeuvre and weather: the car starts APPROACH m before the node's passage
(so the command, which starts COMMAND_LEAD m before it, switches on a few
seconds in), drives the manoeuvre and goes on along a random lane for
EXIT m. Random walks rarely pass the town's corners; these routes pass each
one as often as each junction turn.

The benchmark's start/goal pairs are never used: a coverage route that would
start and end where a benchmark route does (same lanes, within 5 m) is moved.
"""

import numpy as np

from jaxdrive.sim import env, traffic
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import scenarios as scenarios_lib
from jaxdrive.sim import town as town_lib

APPROACH = 22.0  # m before the passage of the manoeuvre's node
EXIT = 25.0  # m driven after it


def manoeuvres(town):
    """[(lane_in, lane_out, turn)] of the town, sorted: turn in left/right/straight."""
    out = []
    for lane_in in town.directed_edges():
        for lane_out in town.successors(*lane_in):
            if lane_out == (lane_in[1], lane_in[0]):
                continue  # a dead end's U-turn is no manoeuvre (towns have none)
            out.append((lane_in, lane_out, route_lib.turn(town, lane_in, lane_out)))
    return out


def _benchmark_ends(town_name):
    ends = []
    for task in scenarios_lib.TASKS[:3]:
        for r in scenarios_lib.benchmark_routes(town_name, task):
            ends.append((r.lanes[0], r.lanes[-1], r.xy[0], r.xy[-1]))
    return ends


def coverage_route(town, lane_in, lane_out, rng):
    """The route of one manoeuvre: APPROACH m before it, EXIT m (and a little random) after."""
    start_s = max(town.length(*lane_in) - town_lib.PASSAGE - APPROACH - rng.uniform(0, 6), 1.0)
    exit_s = min(town_lib.PASSAGE + EXIT + rng.uniform(0, 6), town.length(*lane_out) - town_lib.PASSAGE)
    return route_lib.build(town, (lane_in, lane_out), float(np.round(start_s)), float(np.round(exit_s)))


def _is_benchmark_pair(route, ends):
    for first, last, start, goal in ends:
        if (
            route.lanes[0] == first
            and route.lanes[-1] == last
            and np.linalg.norm(route.xy[0] - start) < 5.0
            and np.linalg.norm(route.xy[-1] - goal) < 5.0
        ):
            return True
    return False


def coverage_scenarios(town_name, weathers, seed=0, num_vehicles=None, num_pedestrians=None, only=None):
    """One Scenario (numpy leaves) per (manoeuvre, weather), in a deterministic order.

    Traffic as in the benchmark's dynamic task of the town (scenarios.TRAFFIC)
    unless counts are given; padded to scenarios.MAX_VEHICLES/MAX_PEDESTRIANS.
    only: positions in that order to build (default all).
    Returns (scenarios list, [(turn, weather)] for each).
    """
    town = town_lib.get_town(town_name)
    nv, npd = scenarios_lib.TRAFFIC[town_name]
    nv = nv if num_vehicles is None else num_vehicles
    npd = npd if num_pedestrians is None else num_pedestrians
    ends = _benchmark_ends(town_name)
    out, labels = [], []
    pairs = [(i, m, w) for i, m in enumerate(manoeuvres(town)) for w in weathers]
    for n in range(len(pairs)) if only is None else only:
        i, (lane_in, lane_out, turn), w = pairs[n]
        rng = np.random.default_rng([town.spec.seed, 31, seed, i, int(w)])
        route = coverage_route(town, lane_in, lane_out, rng)
        while _is_benchmark_pair(route, ends):
            route = coverage_route(town, lane_in, lane_out, rng)
        vehicles = traffic.vehicle_paths(town, rng, nv, avoid=route.xy[:25])
        pedestrians = traffic.pedestrian_paths(town, rng, npd)
        out.append(
            scenarios_lib.make_scenario(
                town_name, route, int(w), vehicles, pedestrians,
                scenarios_lib.MAX_VEHICLES, scenarios_lib.MAX_PEDESTRIANS,
            )
        )  # fmt: skip
        labels.append((turn, int(w)))
    assert all(len(s.route_xy) == env.MAX_WAYPOINTS for s in out)
    return out, labels
