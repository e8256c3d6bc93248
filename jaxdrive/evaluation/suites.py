"""Closed-loop benchmark suites (CoRL2017, the paper's Table 4) in jaxdrive towns: which episodes to drive.

A suite is a list of groups (task, town, CARLA weather number, indices); a
group's episodes are those start/goal pairs of that task in that town
(`jaxdrive.sim.scenarios.benchmark`, fixed data per town). The `random`
suite's task is RANDOM: `episodes` random routes per town, driven under every
weather, drawn from the suite's seed (`episode_scenario`).
"""

import dataclasses

from jaxdrive.sim import scenarios as sim_scenarios
from jaxdrive.sim import town as town_lib
from jaxdrive.sim import weather as weather_lib

TASKS = sim_scenarios.TASKS
TOWNS = town_lib.TOWN_NAMES
TRAIN_WEATHERS = weather_lib.TRAIN_WEATHERS
NEW_WEATHERS = weather_lib.NEW_WEATHERS
WEATHERS = TRAIN_WEATHERS + NEW_WEATHERS
RANDOM = "random"  # the task name of the random suite's episodes
RANDOM_EPISODES = 25  # random routes per town and weather unless `episodes` says
# Random routes are drawn from seeds this far up, away from the seeds `sim_data.collect`
# draws its training routes with (seed * 1_000_003 + episode).
_RANDOM_SEED_BASE = 2**48
# The paper's ablation subset: town1, per weather.
ABLATION_EPISODES = {"straight": 10, "one_turn": 10, "navigation": 15, "navigation_dynamic": 15}


@dataclasses.dataclass(frozen=True)
class Group:
    task: str
    town: str
    weather: int
    indices: tuple

    @property
    def episodes(self):
        return len(self.indices)


def _first(n):
    return tuple(range(n))


def _corl2017():
    return [
        Group(t, town, w, _first(sim_scenarios.NUM_EPISODES))
        for town in TOWNS
        for t in TASKS
        for w in WEATHERS
    ]


def _ablation():
    return [Group(t, "town1", w, _first(n)) for t, n in ABLATION_EPISODES.items() for w in WEATHERS]


def _smoke():
    # The shortest pairs (40-75 m), so a smoke run takes seconds.
    return [
        Group("straight", "town1", 1, (2, 5)),
        Group("one_turn", "town1", 3, (20,)),
        Group("straight", "town2", 14, (18,)),
    ]


def _random(episodes):
    return [Group(RANDOM, town, w, _first(episodes)) for town in TOWNS for w in WEATHERS]


SUITES = {"corl2017": _corl2017, "ablation": _ablation, "smoke": _smoke, "random": _random}


def get_suite(name, tasks=None, towns=None, weathers=None, episodes=None):
    """The groups of suite `name`, optionally filtered; `episodes` caps each group's count.

    For `random`, `episodes` is the number of routes per town and weather
    (RANDOM_EPISODES if not given); its routes depend on the seed given to
    `episode_scenario`.
    """
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}; valid suites are {sorted(SUITES)}")
    for values, valid, what in (
        (tasks, TASKS + (RANDOM,), "task"),
        (towns, TOWNS, "town"),
        (weathers, WEATHERS, "weather"),
    ):
        bad = [v for v in values or () if v not in valid]
        if bad:
            raise ValueError(f"unknown {what}(s) {bad}; valid: {list(valid)}")
    suite = SUITES[name](episodes or RANDOM_EPISODES) if name == "random" else SUITES[name]()
    groups = [
        g
        for g in suite
        if (not tasks or g.task in tasks)
        and (not towns or g.town in towns)
        and (not weathers or g.weather in weathers)
    ]
    if episodes:
        groups = [dataclasses.replace(g, indices=g.indices[:episodes]) for g in groups]
    return groups


def episode_ids(groups):
    """[(task, town, weather, index)] for every episode of the groups, in order."""
    return [(g.task, g.town, g.weather, i) for g in groups for i in g.indices]


def episode_scenario(episode, seed=0):
    """The Scenario (numpy leaves) of episode (task, town, weather, index).

    Benchmark tasks: their fixed pairs (seed unused). RANDOM: random route
    `index` of the town for `seed` (the same under every weather), with the
    traffic of navigation_dynamic, never one of the benchmark's pairs.
    """
    task, town, weather, index = episode
    if task != RANDOM:
        return sim_scenarios.benchmark_scenario(task, town, weather, index)
    vehicles, pedestrians = sim_scenarios.TRAFFIC[town]
    return sim_scenarios.random_scenario(
        town,
        _RANDOM_SEED_BASE + seed * 1_000_003 + index,
        weather,
        num_vehicles=vehicles,
        num_pedestrians=pedestrians,
        avoid_benchmark=True,
        max_vehicles=sim_scenarios.MAX_VEHICLES,
        max_pedestrians=sim_scenarios.MAX_PEDESTRIANS,
    )
