"""CARLA's route commands -> the command codes of jaxdrive/commands.py, and a GNSS route follower.

Leaderboard routes carry a RoadOption per waypoint (agents.navigation.local_planner,
CARLA 0.9.x): VOID -1, LEFT 1, RIGHT 2, STRAIGHT 3, LANEFOLLOW 4,
CHANGELANELEFT 5, CHANGELANERIGHT 6. The CoRL2017 model knows four
commands, so a lane change is driven as follow lane (decision: the
dataset has no lane-change command, and follow lane keeps the car in a lane
while the route moves on). VOID means the planner has no maneuver and is an
error, as is any other value.

The 0.8.4 benchmark's planner gives directions as floats: REACH_GOAL 0,
LANE_FOLLOW 2, TURN_LEFT 3, TURN_RIGHT 4, GO_STRAIGHT 5, the dataset's own
codes; reaching the goal is driven as follow lane.
"""

import math

import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive import errors

FOLLOW, LEFT, RIGHT, STRAIGHT = commands_lib.HEAD_TO_COMMAND  # 2, 3, 4, 5

ROAD_OPTION_TO_COMMAND = {
    "LEFT": LEFT,
    "RIGHT": RIGHT,
    "STRAIGHT": STRAIGHT,
    "LANEFOLLOW": FOLLOW,
    "CHANGELANELEFT": FOLLOW,
    "CHANGELANERIGHT": FOLLOW,
}
# RoadOption's integer values (CARLA 0.9.x), for plans that carry plain ints.
ROAD_OPTION_VALUES = {
    -1: "VOID",
    1: "LEFT",
    2: "RIGHT",
    3: "STRAIGHT",
    4: "LANEFOLLOW",
    5: "CHANGELANELEFT",
    6: "CHANGELANERIGHT",
}
DIRECTION_TO_COMMAND = {0: FOLLOW, 2: FOLLOW, 3: LEFT, 4: RIGHT, 5: STRAIGHT}

EARTH_RADIUS = 6378137.0  # m, the equatorial radius CARLA's GNSS uses


class UnknownRouteCommandError(errors.JaxdriveError, ValueError):
    """A RoadOption or a 0.8 direction with no command of the CoRL2017 table."""


def road_option_to_command(option):
    """A RoadOption (the enum, its name, or its int value) -> command code 2/3/4/5."""
    name = getattr(option, "name", option)
    if isinstance(name, (int, np.integer)) and not isinstance(name, bool):
        name = ROAD_OPTION_VALUES.get(int(name), name)
    if isinstance(name, str) and name.upper() in ROAD_OPTION_TO_COMMAND:
        return ROAD_OPTION_TO_COMMAND[name.upper()]
    raise UnknownRouteCommandError(
        f"route option {option!r} has no CoRL2017 command; expected one of "
        f"{sorted(ROAD_OPTION_TO_COMMAND)} (lane changes drive as LANEFOLLOW)"
    )


def direction_to_command(direction):
    """A CARLA 0.8 planner direction (0, 2, 3, 4, 5; floats as the planner gives them) -> command code."""
    try:
        value = float(direction)
    except (TypeError, ValueError):
        value = math.nan
    if value.is_integer() and int(value) in DIRECTION_TO_COMMAND:
        return DIRECTION_TO_COMMAND[int(value)]
    raise UnknownRouteCommandError(
        f"CARLA 0.8 direction {direction!r} is unknown; expected one of {sorted(DIRECTION_TO_COMMAND)} "
        "(0 reach goal, 2 follow lane, 3 left, 4 right, 5 straight)"
    )


def gnss_to_metres(lat, lon, lat0, lon0):
    """(east, north) in m of (lat, lon) in degrees from (lat0, lon0): a local tangent plane."""
    north = math.radians(lat - lat0) * EARTH_RADIUS
    east = math.radians(lon - lon0) * EARTH_RADIUS * math.cos(math.radians(lat0))
    return east, north


class RouteFollower:
    """The command of the route's next waypoint, from GNSS fixes along a Leaderboard GPS plan.

    plan: [(gps, option)], gps a dict with 'lat', 'lon' (degrees) as the
    Leaderboard's global_plan_gps holds. A waypoint is passed once the car is
    within `reached_m` of it, or nearer to a later one within `lookahead`
    waypoints, so a missed waypoint does not hold the route back.
    """

    def __init__(self, plan, reached_m=4.0, lookahead=10):
        if not plan:
            raise UnknownRouteCommandError("the route plan is empty: set_global_plan got no waypoints")
        lat0, lon0 = float(plan[0][0]["lat"]), float(plan[0][0]["lon"])
        self._origin = (lat0, lon0)
        self.points = np.array(
            [gnss_to_metres(float(g["lat"]), float(g["lon"]), lat0, lon0) for g, _ in plan]
        )
        self.commands = [road_option_to_command(option) for _, option in plan]
        self.reached_m, self.lookahead = reached_m, lookahead
        self.index = 0

    def command(self, lat, lon):
        """Command code at the car's GNSS fix (degrees)."""
        here = np.array(gnss_to_metres(lat, lon, *self._origin))
        ahead = self.points[self.index : self.index + self.lookahead]
        distance = np.linalg.norm(ahead - here, axis=1)
        nearest = int(np.argmin(distance))
        self.index += nearest
        if distance[nearest] < self.reached_m and self.index < len(self.points) - 1:
            self.index += 1
        return self.commands[self.index]
