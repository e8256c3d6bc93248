"""Episodes: the CoRL2017 benchmark's start/goal pairs per town and task, and random ones.

The benchmark's pairs are fixed: drawn once from a fixed seed per (town, task)
and kept only when the planner's shortest route means what the task says:
  straight            no turn (it may go straight through intersections)
  one_turn            exactly one turn (left or right, at an intersection or a corner)
  navigation          two turns or more
  navigation_dynamic  the navigation pairs, with traffic (TRAFFIC vehicles and pedestrians)
Each scenario's timeout is the shortest route's length at 10 km/h plus 10 s.
A scenario also carries the shortest route to its goal from every lane of the
town, so the simulator replans when the car leaves its route (env.step).
`benchmark(task, town, weather)` stacks a task's scenarios for `vmap(env.reset)`.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import errors
from jaxdrive.sim import dynamics, env, traffic
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import town as town_lib
from jaxdrive.sim import weather as weather_lib

TASKS = ("straight", "one_turn", "navigation", "navigation_dynamic")
NUM_EPISODES = 25
TRAFFIC = {"town1": (20, 50), "town2": (15, 50)}  # (vehicles, pedestrians) in navigation_dynamic
MAX_VEHICLES, MAX_PEDESTRIANS = 20, 50  # padding, so all tasks and towns batch together
TIMEOUT_MARGIN = 10.0  # s
# Route length ranges (m) that make a task's episodes comparable to CARLA's.
_LENGTHS = {
    "town1": {"straight": (40, 250), "one_turn": (60, 300), "navigation": (200, 750)},
    "town2": {"straight": (40, 200), "one_turn": (60, 250), "navigation": (150, 500)},
}


class UnknownTaskError(errors.JaxdriveError, ValueError):
    """A task name outside `TASKS`."""


def _check_task(task):
    if task not in TASKS:
        raise UnknownTaskError(f"unknown task {task!r}; valid tasks are {list(TASKS)}")


def length_range(town_name, task):
    """(shortest, longest) route length (m) of a task's routes in a town."""
    _check_task(task)
    return _LENGTHS[town_name]["navigation" if task == "navigation_dynamic" else task]


def timeout_steps(length):
    """Route length (m) at 10 km/h plus TIMEOUT_MARGIN s, in 0.1 s steps."""
    return int(np.ceil((length / dynamics.CRUISE_SPEED + TIMEOUT_MARGIN) / dynamics.DT))


def _random_pose(town, rng):
    lanes = town.directed_edges()
    lane = lanes[rng.integers(len(lanes))]
    s = float(np.round(rng.uniform(town_lib.PASSAGE + 2, town.length(*lane) - town_lib.PASSAGE - 2)))
    return lane, s


def _task_of(turns):
    return "straight" if turns == 0 else "one_turn" if turns == 1 else "navigation"


@functools.cache
def benchmark_routes(town_name, task, num=NUM_EPISODES):
    """The task's fixed routes in the town: tuple of route.Route, deterministic."""
    _check_task(task)
    town = town_lib.get_town(town_name)
    kind = "navigation" if task == "navigation_dynamic" else task
    lo, hi = _LENGTHS[town_name][kind]
    rng = np.random.default_rng([town.spec.seed, TASKS.index(kind), 2017])
    routes, seen = [], set()
    for _ in range(200_000):
        (start, s0), (goal, s1) = _random_pose(town, rng), _random_pose(town, rng)
        key = (start, s0, goal, s1)
        if key in seen:
            continue
        seen.add(key)
        lanes = route_lib.plan(town, start, goal, s0, s1)
        turns = sum(route_lib.turn(town, a, b) != "straight" for a, b in zip(lanes, lanes[1:], strict=False))
        if _task_of(turns) != kind:
            continue
        r = route_lib.build(town, lanes, s0, s1)
        if lo <= r.length <= hi and len(r.xy) <= env.MAX_WAYPOINTS:
            routes.append(r)
            if len(routes) == num:
                return tuple(routes)
    raise RuntimeError(f"{town_name}: found only {len(routes)} {task} routes")


class PaddingError(errors.JaxdriveError, ValueError):
    """More traffic than a scenario's padding holds."""


def _pad(paths, count, length, what):
    """(paths padded to [count, length, 2], active [count]) of paths [n, length, 2] or None."""
    out = np.zeros((count, length, 2), np.float32)
    active = np.zeros(count, bool)
    if paths is not None and len(paths):
        if len(paths) > count:
            raise PaddingError(f"{len(paths)} {what}, more than the padding max_{what}={count}")
        out[: len(paths)] = paths
        active[: len(paths)] = True
    return out, active


def make_scenario(
    town_name,
    route,
    weather_number,
    vehicle_paths=None,
    pedestrian_paths=None,
    max_vehicles=MAX_VEHICLES,
    max_pedestrians=MAX_PEDESTRIANS,
    crossing=None,
    collision_ends=False,
    timeout=None,
    pedestrians_pass=False,
):
    """One Scenario (numpy leaves) from a route and traffic paths (padded to the max counts).

    The paths' lengths are the padded paths' (traffic.VEHICLE_PATH and
    traffic.PEDESTRIAN_PATH unless given longer). crossing: bool per given
    pedestrian, those who cross roads and yield to nothing (default none);
    collision_ends: a collision ends the episode as a failure; timeout: steps
    (default `timeout_steps` of the route); pedestrians_pass: pedestrians walk
    through other vehicles, held only by the car's body (env.Scenario).
    """
    tid = town_lib.town_id(town_name)
    w = weather_lib.index(weather_number)
    xy, heading, command = route_lib.padded(route, env.MAX_WAYPOINTS)
    lane_xy, lane_command, lane_length, lane_waypoints = _lane_routes(town_name, route)
    vlen = traffic.VEHICLE_PATH if vehicle_paths is None else vehicle_paths.shape[1]
    plen = traffic.PEDESTRIAN_PATH if pedestrian_paths is None else pedestrian_paths.shape[1]
    vp, va = _pad(vehicle_paths, max_vehicles, vlen, "vehicles")
    pp, pa = _pad(pedestrian_paths, max_pedestrians, plen, "pedestrians")
    pc = np.zeros(max_pedestrians, bool)
    if crossing is not None:
        pc[: len(crossing)] = crossing
    return env.Scenario(
        town=np.int32(tid),
        weather=np.int32(w),
        route_xy=xy,
        route_heading=heading,
        route_command=command.astype(np.int32),
        route_length=np.float32(route.length),
        num_waypoints=np.int32(len(route.xy)),
        goal=route.xy[-1].copy(),
        timeout_steps=np.int32(timeout_steps(route.length) if timeout is None else timeout),
        lane_route_xy=lane_xy,
        lane_route_command=lane_command,
        lane_route_length=lane_length,
        lane_route_waypoints=lane_waypoints,
        vehicle_path=vp,
        vehicle_active=va,
        pedestrian_path=pp,
        pedestrian_active=pa,
        pedestrian_crossing=pc,
        collision_ends=np.bool_(collision_ends),
        pedestrians_pass=np.bool_(pedestrians_pass),
        cruise_speed=np.float32(dynamics.CRUISE_SPEED),
    )


def check_cruise_speed(kmh):
    """`kmh` as a float (None kept: the default, dynamics.CRUISE_KMH); anything but a finite
    number above 0 is a ValueError naming it."""
    if kmh is None:
        return None
    if isinstance(kmh, bool) or not isinstance(kmh, (int, float)) or not np.isfinite(kmh) or kmh <= 0:
        raise ValueError(f"cruise_speed={kmh!r}: expected a finite number above 0 (km/h)")
    return float(kmh)


def with_cruise_speed(scenario, kmh):
    """`scenario` (one or a stacked batch) whose expert cruises at `kmh` km/h (env.Scenario's
    cruise_speed, checked by `check_cruise_speed`); None leaves it as it is. The timeout keeps
    its 10 km/h basis."""
    kmh = check_cruise_speed(kmh)
    if kmh is None:
        return scenario
    cruise = np.full(np.shape(scenario.cruise_speed), kmh / 3.6, np.float32)
    return scenario.replace(cruise_speed=cruise)


@functools.cache
def _lane_routes_of_goal(town_name, goal_lane, goal_s):
    lanes = route_lib.MAX_LANES
    xy = np.zeros((lanes, env.MAX_WAYPOINTS, 2), np.float32)
    command = np.full((lanes, env.MAX_WAYPOINTS), route_lib.FOLLOW, np.int8)
    length = np.zeros(lanes, np.float32)
    waypoints = np.ones(lanes, np.int32)
    for lane, r in enumerate(route_lib.routes_from_lanes(town_name, goal_lane, goal_s)):
        lane_xy, _, lane_command = route_lib.padded(r, env.MAX_WAYPOINTS)
        xy[lane], command[lane] = lane_xy, lane_command
        length[lane], waypoints[lane] = r.length, len(r.xy)
    for a in (xy, command, length, waypoints):
        a.flags.writeable = False  # shared by every scenario with this goal
    return xy, command, length, waypoints


def _lane_routes(town_name, route):
    """(xy [L, R, 2], command int8 [L, R], length [L], waypoints [L]): lane l's route to the goal."""
    town = town_lib.get_town(town_name)
    goal_lane = route.lanes[-1]
    goal_s = round(route_lib.lane_s(town, goal_lane, route.xy[-1]), 3)
    return _lane_routes_of_goal(town_name, goal_lane, goal_s)


def _traffic(town, route, seed, num_vehicles, num_pedestrians):
    rng = np.random.default_rng(seed)
    vehicles = traffic.vehicle_paths(town, rng, num_vehicles, avoid=route.xy[:25])
    pedestrians = traffic.pedestrian_paths(town, rng, num_pedestrians)
    return vehicles, pedestrians


@functools.cache
def _benchmark_numpy(task, town_name, num, max_vehicles, max_pedestrians):
    """The task's scenarios stacked (numpy leaves), under weather row 0: weathers share the rest."""
    town = town_lib.get_town(town_name)
    scenarios = []
    for i, r in enumerate(benchmark_routes(town_name, task, num)):
        vehicles = pedestrians = None
        if task == "navigation_dynamic":
            nv, npd = TRAFFIC[town_name]
            vehicles, pedestrians = _traffic(
                town, r, [town.spec.seed, 7, i], min(nv, max_vehicles), min(npd, max_pedestrians)
            )
        scenarios.append(
            make_scenario(
                town_name, r, weather_lib.NUMBERS[0], vehicles, pedestrians, max_vehicles, max_pedestrians
            )
        )
    return stack(scenarios)


def benchmark(
    task,
    town,
    weather,
    num=NUM_EPISODES,
    max_vehicles=MAX_VEHICLES,
    max_pedestrians=MAX_PEDESTRIANS,
):
    """A task's scenarios in a town under a weather (CARLA number), stacked: leaves [num, ...].

    Traffic is padded to (max_vehicles, max_pedestrians) so every task and town
    batches together; pass 0, 0 for a cheaper simulation of the tasks without
    traffic (navigation_dynamic then loses its traffic).
    """
    _check_task(task)
    town_lib.town_id(town)
    batch = _benchmark_numpy(task, town, num, max_vehicles, max_pedestrians)
    batch = batch.replace(weather=np.full(num, weather_lib.index(weather), np.int32))
    return jax.tree.map(jnp.asarray, batch)


def benchmark_scenario(task, town, weather, index):
    """Episode `index` of a task in a town under a weather: one Scenario, numpy leaves."""
    _check_task(task)
    town_lib.town_id(town)
    if not 0 <= index < NUM_EPISODES:
        raise ValueError(f"episode index {index}; the benchmark has {NUM_EPISODES} per task")
    batch = _benchmark_numpy(task, town, NUM_EPISODES, MAX_VEHICLES, MAX_PEDESTRIANS)
    one = jax.tree.map(lambda x: x[index], batch)
    return one.replace(weather=np.int32(weather_lib.index(weather)))


def benchmark_pairs(town_name):
    """The benchmark's start/goal pairs of a town as ((start lane, x, y), (goal lane, x, y)), in m."""
    pairs = set()
    for task in TASKS:
        for r in benchmark_routes(town_name, task):
            pairs.add(_pair(r))
    return frozenset(pairs)


def _pair(route):
    start, goal = np.round(route.xy[0], 1), np.round(route.xy[-1], 1)
    return (route.lanes[0], *map(float, start)), (route.lanes[-1], *map(float, goal))


def stack(scenarios):
    """Stacks Scenarios (numpy or jnp leaves) along a new leading axis."""
    return jax.tree.map(lambda *xs: np.stack(xs), *scenarios)


def concatenate(batches):
    """Concatenates stacked Scenario batches (e.g. several tasks, towns, weathers)."""
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *batches)


def random_route(town_name, seed, min_length=150.0, avoid_benchmark=False):
    """random_scenario's route: a random walk of at least min_length m, a function of seed."""
    town = town_lib.get_town(town_name)
    rng = np.random.default_rng([town.spec.seed, 99, seed])
    avoid = benchmark_pairs(town_name) if avoid_benchmark else frozenset()
    while True:
        start, s0 = _random_pose(town, rng)
        lanes = route_lib.random_lanes(town, rng, start, min_length + 40.0, start_s=s0)
        goal_s = float(
            np.round(rng.uniform(town_lib.PASSAGE + 2, town.length(*lanes[-1]) - town_lib.PASSAGE))
        )
        r = route_lib.build(town, lanes, s0, goal_s)
        if min_length <= r.length and len(r.xy) <= env.MAX_WAYPOINTS and _pair(r) not in avoid:
            return r


def random_scenario(
    town_name,
    seed,
    weather_number,
    min_length=150.0,
    num_vehicles=MAX_VEHICLES,
    num_pedestrians=MAX_PEDESTRIANS,
    avoid_benchmark=False,
    max_vehicles=None,
    max_pedestrians=None,
):
    """A random route of at least min_length m with traffic, a deterministic function of seed.

    Traffic is padded to (max_vehicles, max_pedestrians), by default its own
    counts. With avoid_benchmark, a route that would start and end where one of the
    benchmark's fixed pairs does is drawn again (deterministically).
    """
    town = town_lib.get_town(town_name)
    r = random_route(town_name, seed, min_length, avoid_benchmark)
    vehicles, pedestrians = _traffic(town, r, [town.spec.seed, 98, seed], num_vehicles, num_pedestrians)
    return make_scenario(
        town_name,
        r,
        weather_number,
        vehicles,
        pedestrians,
        max(num_vehicles, 0) if max_vehicles is None else max_vehicles,
        max(num_pedestrians, 0) if max_pedestrians is None else max_pedestrians,
    )
