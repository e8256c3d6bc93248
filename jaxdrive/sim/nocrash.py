"""NoCrash (Codevilla et al., ICCV 2019) in jaxdrive towns: its routes, traffic levels and scenarios.

- Routes: NUM_ROUTES goal-directed routes per town, with the CoRL2017
  navigation task's lengths and at least two turns, drawn once from a fixed
  seed and the same under every traffic level and weather. None is a training
  route: their ends lie half a metre off the whole metres along their lanes
  where every route of the training data (expert collection, coverage
  manoeuvres, DAgger rounds) and every CoRL2017 pair starts and ends, and
  none starts and ends within ROUTE_APART m of a CoRL2017 pair on the same
  lanes (the rule `coverage` applies to its manoeuvres).
- Traffic levels (`TRAFFIC`, vehicles and pedestrians): empty, regular and
  dense, as NoCrash's CARLA Town01 and Town02. CROSSING_SHARE of the
  pedestrians cross roads at zebra crossings and between them and yield to
  nothing (traffic.pedestrians_step), as NoCrash's pedestrians did. Only the
  driven car's body stops a pedestrian: through the other vehicles they walk
  on (Scenario.pedestrians_pass), so a pedestrian and a vehicle stopped on a
  crossing never wait for each other for good (CARLA's NoCrash, in LBC's
  0.9.6 port, teleports stuck pedestrians for the same reason).
- Weathers: CoRL2017's four training weathers, and 10 and 14 as new ones.
- Outcome: a collision with a vehicle, a pedestrian or the static world ends
  the episode as a failure at that step (Scenario.collision_ends); so does
  the timeout, NoCrash's: the route's length at TIMEOUT_SPEED plus
  TIMEOUT_MARGIN.
- Padding: each level's own (`PADDING`), so the episodes of one level batch
  together and the empty and regular ones do not pay for dense traffic.
  Vehicle and pedestrian paths are longer than CoRL2017's (VEHICLE_PATH,
  PEDESTRIAN_PATH), so no one reaches the end of its path before the longest
  timeout and stops there for good.
"""

import functools

import jax
import numpy as np

from jaxdrive import errors
from jaxdrive.sim import dynamics, env, traffic
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import scenarios as scenarios_lib
from jaxdrive.sim import town as town_lib
from jaxdrive.sim import weather as weather_lib

LEVELS = ("empty", "regular", "dense")
TRAFFIC = {  # level -> town -> (vehicles, pedestrians)
    "empty": {"town1": (0, 0), "town2": (0, 0)},
    "regular": {"town1": (20, 50), "town2": (15, 50)},
    "dense": {"town1": (100, 250), "town2": (70, 150)},
}
PADDING = {  # level -> (max vehicles, max pedestrians) over the towns
    level: tuple(max(counts[i] for counts in towns.values()) for i in range(2))
    for level, towns in TRAFFIC.items()
}
NUM_ROUTES = 25
TRAIN_WEATHERS = weather_lib.TRAIN_WEATHERS
NEW_WEATHERS = weather_lib.NOCRASH_NEW_WEATHERS
WEATHERS = TRAIN_WEATHERS + NEW_WEATHERS
TIMEOUT_SPEED = 5.0 / 3.6  # m/s: NoCrash's calculate_time_out, route km / 5 km/h
TIMEOUT_MARGIN = 20.0  # s
CROSSING_SHARE = 0.25  # of each level's pedestrians
CROSS_PROBABILITY, MIDBLOCK_PROBABILITY = 0.5, 0.4  # a crossing pedestrian's, per node and per road
VEHICLE_PATH, PEDESTRIAN_PATH = 2500, 900  # m: beyond what 15 km/h and 1.5 m/s cover in a timeout
VEHICLE_SPACING = 6.0  # m between vehicles' starts: CoRL2017's 10 m (or 7 m) leaves no room for dense town2
ROUTE_APART = 5.0  # m
_SEED = 2019


class UnknownTrafficLevelError(errors.JaxdriveError, ValueError):
    """A traffic level outside `LEVELS`."""


def check_level(level):
    if level not in LEVELS:
        valid = list(LEVELS)
        raise UnknownTrafficLevelError(f"unknown traffic level {level!r}; valid traffic levels are {valid}")


def timeout_steps(length):
    """Route length (m) at TIMEOUT_SPEED plus TIMEOUT_MARGIN s, in 0.1 s steps."""
    return int(np.ceil((length / TIMEOUT_SPEED + TIMEOUT_MARGIN) / dynamics.DT))


def _pose(town, rng):
    """(lane, s): a place half a metre off the whole metres along a lane, clear of its passages."""
    lanes = town.directed_edges()
    lane = lanes[rng.integers(len(lanes))]
    lo, hi = town_lib.PASSAGE + 2, town.length(*lane) - town_lib.PASSAGE - 3
    return lane, float(np.floor(rng.uniform(lo, hi))) + 0.5


def _near_corl2017(route, pairs):
    return any(
        route.lanes[0] == r.lanes[0]
        and route.lanes[-1] == r.lanes[-1]
        and np.linalg.norm(route.xy[0] - r.xy[0]) < ROUTE_APART
        and np.linalg.norm(route.xy[-1] - r.xy[-1]) < ROUTE_APART
        for r in pairs
    )


@functools.cache
def routes(town_name, num=NUM_ROUTES):
    """The town's NoCrash routes: tuple of route.Route, deterministic."""
    town = town_lib.get_town(town_name)
    lo, hi = scenarios_lib.length_range(town_name, "navigation")
    corl2017 = [r for t in scenarios_lib.TASKS[:3] for r in scenarios_lib.benchmark_routes(town_name, t)]
    rng = np.random.default_rng([town.spec.seed, _SEED])
    out = []
    for _ in range(200_000):
        (start, s0), (goal, s1) = _pose(town, rng), _pose(town, rng)
        r = route_lib.build(town, route_lib.plan(town, start, goal, s0, s1), s0, s1)
        if r.turns < 2 or not lo <= r.length <= hi or len(r.xy) > env.MAX_WAYPOINTS:
            continue
        if _near_corl2017(r, corl2017) or any(_near_corl2017(r, [o]) for o in out):
            continue
        out.append(r)
        if len(out) == num:
            return tuple(out)
    raise RuntimeError(f"{town_name}: found only {len(out)} NoCrash routes")


def _traffic(town, route, level, index, training=False):
    """(vehicle paths, pedestrian paths, crossing [pedestrians]) of one level's episode
    (with training, of training episode `index`: other draws than the suite's)."""
    vehicles, pedestrians = TRAFFIC[level][town.name]
    crossers = int(round(CROSSING_SHARE * pedestrians))
    draw = [town.spec.seed, _SEED, LEVELS.index(level), index] + ([1] if training else [])
    rng = np.random.default_rng(draw)
    vehicle = traffic.vehicle_paths(
        town, rng, vehicles, avoid=route.xy[:25], length=VEHICLE_PATH, spacing=VEHICLE_SPACING
    )
    walking = traffic.pedestrian_paths(town, rng, pedestrians - crossers, length=PEDESTRIAN_PATH)
    crossing = traffic.pedestrian_paths(
        town, rng, crossers, PEDESTRIAN_PATH, CROSS_PROBABILITY, MIDBLOCK_PROBABILITY
    )
    flags = np.arange(pedestrians) >= pedestrians - crossers
    return vehicle, np.concatenate([walking, crossing]), flags


@functools.cache
def _level_numpy(level, town_name):
    """The level's scenarios in the town stacked (numpy leaves), under weather row 0."""
    town = town_lib.get_town(town_name)
    max_vehicles, max_pedestrians = PADDING[level]
    out = []
    for i, r in enumerate(routes(town_name)):
        vehicles, pedestrians, crossing = _traffic(town, r, level, i)
        out.append(
            scenarios_lib.make_scenario(
                town_name, r, weather_lib.NUMBERS[0], vehicles, pedestrians, max_vehicles,
                max_pedestrians, crossing=crossing, collision_ends=True, timeout=timeout_steps(r.length),
                pedestrians_pass=True,
            )
        )  # fmt: skip
    return scenarios_lib.stack(out)


def training_scenario(level, town_name, seed, weather, min_length):
    """A random route of at least min_length m (`scenarios.random_route`, seed) with the level's
    traffic and crossing pedestrians, for training data: numpy leaves. A collision does
    not end it (the expert's data goes on), and its timeout is the route's CoRL2017 one."""
    check_level(level)
    town = town_lib.get_town(town_name)
    r = scenarios_lib.random_route(town_name, seed, min_length)
    vehicles, pedestrians, crossing = _traffic(town, r, level, seed, training=True)
    return scenarios_lib.make_scenario(
        town_name, r, weather, vehicles, pedestrians, *PADDING[level], crossing=crossing,
        pedestrians_pass=True,
    )  # fmt: skip


def scenario(level, town, weather, index):
    """Episode `index` of a traffic level in a town under a weather (CARLA number): numpy leaves."""
    check_level(level)
    town_lib.town_id(town)
    if weather not in WEATHERS:
        valid = list(WEATHERS)
        raise weather_lib.UnknownWeatherError(f"weather {weather!r} is not NoCrash's; valid: {valid}")
    if not 0 <= index < NUM_ROUTES:
        raise ValueError(f"episode index {index}; NoCrash has {NUM_ROUTES} routes per town")
    one = jax.tree.map(lambda x: x[index], _level_numpy(level, town))
    return one.replace(weather=np.int32(weather_lib.index(weather)))
