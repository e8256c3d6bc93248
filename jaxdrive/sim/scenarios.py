"""Episodes: the CoRL2017 benchmark's start/goal pairs per town and task, and random ones.

The benchmark's pairs are fixed: drawn once from a fixed seed per (town, task)
and kept only when the planner's shortest route means what the task says:
  straight            no turn (it may go straight through intersections)
  one_turn            exactly one turn (left or right, at an intersection or a corner)
  navigation          two turns or more
  navigation_dynamic  the navigation pairs, with traffic (TRAFFIC vehicles and pedestrians)
Each scenario's timeout is the shortest route's length at 10 km/h plus 10 s.
`benchmark(task, town, weather)` stacks a task's scenarios for `vmap(env.reset)`.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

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


class UnknownTaskError(ValueError):
    pass


def _check_task(task):
    if task not in TASKS:
        raise UnknownTaskError(f"unknown task {task!r}; valid tasks are {list(TASKS)}")


def timeout_steps(length):
    """Route length (m) at 10 km/h plus TIMEOUT_MARGIN s, in 0.1 s steps."""
    return int(np.ceil((length / dynamics.CRUISE_SPEED + TIMEOUT_MARGIN) / dynamics.DT))


def _random_pose(town, rng):
    lanes = town.directed_edges()
    lane = lanes[rng.integers(len(lanes))]
    s = float(
        np.round(rng.uniform(town_lib.PASSAGE + 2, town.length(*lane) - town_lib.PASSAGE - 2))
    )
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
        turns = sum(
            route_lib.turn(town, a, b) != "straight" for a, b in zip(lanes, lanes[1:], strict=False)
        )
        if _task_of(turns) != kind:
            continue
        r = route_lib.build(town, lanes, s0, s1)
        if lo <= r.length <= hi and len(r.xy) <= env.MAX_WAYPOINTS:
            routes.append(r)
            if len(routes) == num:
                return tuple(routes)
    raise RuntimeError(f"{town_name}: found only {len(routes)} {task} routes")


def make_scenario(
    town_name,
    route,
    weather_number,
    vehicle_paths=None,
    pedestrian_paths=None,
    max_vehicles=MAX_VEHICLES,
    max_pedestrians=MAX_PEDESTRIANS,
):
    """One Scenario (numpy leaves) from a route and traffic paths (padded to the max counts)."""
    tid = town_lib.town_id(town_name)
    w = weather_lib.index(weather_number)
    xy, heading, command = route_lib.padded(route, env.MAX_WAYPOINTS)

    def pad(paths, count, length):
        out = np.zeros((count, length, 2), np.float32)
        active = np.zeros(count, bool)
        if paths is not None and len(paths):
            if len(paths) > count:
                raise ValueError(f"{len(paths)} traffic paths, more than the padding {count}")
            out[: len(paths)] = paths
            active[: len(paths)] = True
        return out, active

    vp, va = pad(vehicle_paths, max_vehicles, traffic.VEHICLE_PATH)
    pp, pa = pad(pedestrian_paths, max_pedestrians, traffic.PEDESTRIAN_PATH)
    return env.Scenario(
        town=np.int32(tid),
        weather=np.int32(w),
        route_xy=xy,
        route_heading=heading,
        route_command=command.astype(np.int32),
        route_length=np.float32(route.length),
        num_waypoints=np.int32(len(route.xy)),
        goal=route.xy[-1].copy(),
        timeout_steps=np.int32(timeout_steps(route.length)),
        vehicle_path=vp,
        vehicle_active=va,
        pedestrian_path=pp,
        pedestrian_active=pa,
    )


def _traffic(town, route, seed, num_vehicles, num_pedestrians):
    rng = np.random.default_rng(seed)
    vehicles = traffic.vehicle_paths(town, rng, num_vehicles, avoid=route.xy[:25])
    pedestrians = traffic.pedestrian_paths(town, rng, num_pedestrians)
    return vehicles, pedestrians


@functools.cache
def _benchmark_numpy(task, town_name, weather_number, num, max_vehicles, max_pedestrians):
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
                town_name, r, weather_number, vehicles, pedestrians, max_vehicles, max_pedestrians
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
    weather_lib.index(weather)
    return jax.tree.map(
        jnp.asarray, _benchmark_numpy(task, town, int(weather), num, max_vehicles, max_pedestrians)
    )


def stack(scenarios):
    """Stacks Scenarios (numpy or jnp leaves) along a new leading axis."""
    return jax.tree.map(lambda *xs: np.stack(xs), *scenarios)


def concatenate(batches):
    """Concatenates stacked Scenario batches (e.g. several tasks, towns, weathers)."""
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *batches)


def random_scenario(
    town_name,
    seed,
    weather_number,
    min_length=150.0,
    num_vehicles=MAX_VEHICLES,
    num_pedestrians=MAX_PEDESTRIANS,
):
    """A random route of at least min_length m with traffic, a deterministic function of seed."""
    town = town_lib.get_town(town_name)
    rng = np.random.default_rng([town.spec.seed, 99, seed])
    while True:
        start, s0 = _random_pose(town, rng)
        lanes = route_lib.random_lanes(town, rng, start, min_length + 40.0, start_s=s0)
        goal_s = float(
            np.round(rng.uniform(town_lib.PASSAGE + 2, town.length(*lanes[-1]) - town_lib.PASSAGE))
        )
        r = route_lib.build(town, lanes, s0, goal_s)
        if min_length <= r.length and len(r.xy) <= env.MAX_WAYPOINTS:
            break
    vehicles, pedestrians = _traffic(
        town, r, [town.spec.seed, 98, seed], num_vehicles, num_pedestrians
    )
    return make_scenario(
        town_name,
        r,
        weather_number,
        vehicles,
        pedestrians,
        max(num_vehicles, 0),
        max(num_pedestrians, 0),
    )
