"""Closed-loop benchmark suites (SPEC §4) in jaxdrive towns: which episodes to drive.

A suite is a list of groups (task, town, CARLA weather number, indices); a
group's episodes are those start/goal pairs of that task in that town
(`jaxdrive.sim.scenarios.benchmark`, fixed data per town).
"""

import dataclasses

from jaxdrive.sim import scenarios as sim_scenarios

TASKS = sim_scenarios.TASKS
TOWNS = ("town1", "town2")
TRAIN_WEATHERS = (1, 3, 6, 8)
NEW_WEATHERS = (4, 14)
WEATHERS = TRAIN_WEATHERS + NEW_WEATHERS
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


SUITES = {"corl2017": _corl2017, "ablation": _ablation, "smoke": _smoke}


def get_suite(name, tasks=None, towns=None, weathers=None, episodes=None):
    """The groups of suite `name`, optionally filtered; `episodes` caps each group's count."""
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}; valid suites are {sorted(SUITES)}")
    for values, valid, what in (
        (tasks, TASKS, "task"),
        (towns, TOWNS, "town"),
        (weathers, WEATHERS, "weather"),
    ):
        bad = [v for v in values or () if v not in valid]
        if bad:
            raise ValueError(f"unknown {what}(s) {bad}; valid: {list(valid)}")
    groups = [
        g
        for g in SUITES[name]()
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
