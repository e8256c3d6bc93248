"""Routes on a town's road graph: planner, lane-centre waypoints and high-level commands.

A route is planned on lanes (directed edges u -> v), so it never makes a U-turn,
then turned into lane-centre waypoints 1 m apart: straight lane lines, joined
at every node by a "passage" (straight, a right arc of radius 6 m or a left arc
of radius 10 m; see town.PASSAGE). The high-level command at each waypoint is
the one CARLA's planner gives: left / right / straight from COMMAND_LEAD metres
before an intersection's passage until its end, follow lane elsewhere
(corners of a single road are curves to follow, not intersections).
All of this is numpy, computed once per scenario; the simulator only reads
the padded arrays.

Replanning (CARLA 0.8's planner): a car that leaves its route is given the
shortest route from the lane it is on. `routes_from_lanes` plans, for one
goal, the route from every lane of the town; `lane_geometry` is the table the
simulator uses to tell which lane the car is on.
"""

import dataclasses
import functools
import heapq

import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive.sim import town as town_lib

SPACING = 1.0  # m between waypoints
COMMAND_LEAD = 12.0  # m before a passage (so ~20 m before the node centre) a command starts
FOLLOW, LEFT, RIGHT, STRAIGHT = commands_lib.HEAD_TO_COMMAND  # 2, 3, 4, 5
TURN_COMMAND = {"left": LEFT, "right": RIGHT, "straight": STRAIGHT}
# Length (m) of the passage through a node, by kind: a straight line across, or the quarter arc.
PASSAGE_LENGTH = {
    "straight": 2 * town_lib.PASSAGE,
    "left": town_lib.LEFT_TURN_RADIUS * np.pi / 2,
    "right": town_lib.RIGHT_TURN_RADIUS * np.pi / 2,
}
MAX_LANES = max(2 * len(spec.roads) for spec in town_lib.TOWN_SPECS.values())  # lanes per town, padded


@dataclasses.dataclass(frozen=True)
class Route:
    """A planned route.

    xy:        float32 [N, 2]  lane-centre waypoints, SPACING m apart (m)
    heading:   float32 [N]     travel direction at each waypoint (rad, from +x, counter-clockwise)
    command:   int32   [N]     command code per waypoint (2 follow, 3 left, 4 right, 5 straight)
    length:    float           route length (m)
    lanes:     the directed edges driven, in order
    passages:  (node, turn, is_intersection, s_begin, s_end) per node crossed (m along the route)
    """

    xy: np.ndarray
    heading: np.ndarray
    command: np.ndarray
    length: float
    lanes: tuple
    passages: tuple

    @property
    def turns(self):
        """Number of left/right turns, at intersections and corners alike."""
        return sum(p[1] != "straight" for p in self.passages)


def turn(town, lane_in, lane_out):
    """'left', 'right' or 'straight' for going from lane (u, v) into lane (v, w)."""
    d1, d2 = town.direction(*lane_in), town.direction(*lane_out)
    cross = d1[0] * d2[1] - d1[1] * d2[0]
    return "left" if cross > 0.5 else "right" if cross < -0.5 else "straight"


def lane_point(town, lane, a):
    """(x, y) of the centre of lane (u, v), `a` metres from u's centre."""
    u, _ = lane
    d = town.direction(*lane)
    return town.nodes[u] + a * d + (town_lib.LANE_WIDTH / 2) * np.array([d[1], -d[0]])


def plan(town, start_lane, goal_lane, start_s=0.0, goal_s=np.inf):
    """Shortest sequence of lanes from start_lane to goal_lane (Dijkstra on lanes).

    A goal on the start lane ahead of the start is reached without leaving it.
    """
    if start_lane == goal_lane and goal_s > start_s:
        return (start_lane,)
    best = {start_lane: 0.0}
    parent = {}
    heap = [(0.0, start_lane)]
    while heap:
        cost, lane = heapq.heappop(heap)
        if lane == goal_lane and lane != start_lane:
            break
        if cost > best.get(lane, np.inf):
            continue
        for nxt in town.successors(*lane):
            c = cost + town.length(*nxt)
            if c < best.get(nxt, np.inf) or (nxt == start_lane and nxt not in parent):
                best[nxt] = c
                parent[nxt] = lane
                heapq.heappush(heap, (c, nxt))
    if goal_lane not in parent:
        raise ValueError(f"{town.name}: no route from lane {start_lane} to lane {goal_lane}")
    lanes = [goal_lane]
    while lanes[-1] != start_lane or len(lanes) == 1:
        lanes.append(parent[lanes[-1]])
        if lanes[-1] == start_lane:
            break
    return tuple(reversed(lanes))


def _arc(entry, d, side, radius, step=0.25):
    """Quarter circle from `entry` with heading d, turning side (+1 left, -1 right)."""
    normal = side * np.array([-d[1], d[0]])
    centre = entry + radius * normal
    phi0 = np.arctan2(*(entry - centre)[::-1])
    n = max(int(np.ceil(radius * np.pi / 2 / step)), 2)
    phi = phi0 + side * np.linspace(0, np.pi / 2, n + 1)
    return centre + radius * np.stack([np.cos(phi), np.sin(phi)], -1)


def _line(town, lane, a, b, step=0.25):
    n = max(int(np.ceil((b - a) / step)), 1)
    start, end = lane_point(town, lane, a), lane_point(town, lane, b)
    return start + np.linspace(0.0, 1.0, n + 1)[:, None] * (end - start)


def build(town, lanes, start_s, goal_s):
    """Route along `lanes`, from start_s m on the first lane to goal_s m on the last."""
    lanes = tuple(lanes)
    p = town_lib.PASSAGE
    if len(lanes) > 1 and not (start_s <= town.length(*lanes[0]) - p and goal_s >= p):
        raise ValueError(f"start_s {start_s} / goal_s {goal_s} fall inside a passage")
    pieces, passages, s = [], [], 0.0
    for i, lane in enumerate(lanes):
        a = start_s if i == 0 else p
        b = goal_s if i == len(lanes) - 1 else town.length(*lane) - p
        piece = _line(town, lane, a, b)
        pieces.append(piece)
        s += b - a
        if i == len(lanes) - 1:
            break
        kind = turn(town, lane, lanes[i + 1])
        entry = lane_point(town, lane, town.length(*lane) - p)
        d = town.direction(*lane)
        if kind == "straight":
            arc = _line(town, lane, town.length(*lane) - p, town.length(*lane) + p)
        elif kind == "left":
            arc = _arc(entry, d, 1, town_lib.LEFT_TURN_RADIUS)
        else:
            arc = _arc(entry, d, -1, town_lib.RIGHT_TURN_RADIUS)
        arc_len = PASSAGE_LENGTH[kind]
        node = lane[1]
        passages.append((node, kind, town.is_intersection(node), s, s + arc_len))
        pieces.append(arc)
        s += arc_len
    dense = np.concatenate(pieces)
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])
    dense = dense[keep]
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    length = float(cum[-1])
    n = int(np.floor(length / SPACING)) + 1
    at = np.minimum(np.arange(n) * SPACING, length)
    if at[-1] < length - 1e-6:
        at = np.append(at, length)
    xy = np.stack([np.interp(at, cum, dense[:, 0]), np.interp(at, cum, dense[:, 1])], -1)
    # Scale the analytic passage bounds to the measured length (they agree to < 1 mm).
    scale = length / max(s, 1e-9)
    passages = tuple((n_, k, inter, b0 * scale, b1 * scale) for n_, k, inter, b0, b1 in passages)
    ahead = np.diff(xy, axis=0, append=xy[-1:] + (xy[-1:] - xy[-2:-1]))
    heading = np.arctan2(ahead[:, 1], ahead[:, 0])
    command = np.full(len(xy), FOLLOW, np.int32)
    for _, kind, inter, b0, b1 in passages:
        if inter:
            command[(at >= b0 - COMMAND_LEAD) & (at <= b1)] = TURN_COMMAND[kind]
    return Route(xy.astype(np.float32), heading.astype(np.float32), command, length, lanes, passages)


def random_lanes(town, rng, start_lane, min_length, start_s=0.0):
    """A random walk over lanes (no U-turns) at least min_length m long from start_s."""
    lanes, total = [start_lane], town.length(*start_lane) - start_s
    while total < min_length + town_lib.PASSAGE:
        options = town.successors(*lanes[-1])
        lanes.append(options[rng.integers(len(options))])
        total += town.length(*lanes[-1])
    return tuple(lanes)


def padded(route, max_waypoints):
    """Route arrays padded to max_waypoints by repeating the goal: (xy, heading, command)."""
    n = len(route.xy)
    if n > max_waypoints:
        raise ValueError(f"route of {n} waypoints is longer than max_waypoints={max_waypoints}")
    idx = np.minimum(np.arange(max_waypoints), n - 1)
    command = route.command[idx].copy()
    command[n:] = FOLLOW
    return route.xy[idx], route.heading[idx], command


def lane_s(town, lane, xy):
    """Metres along lane (u, v) from u's centre of the point xy (its projection on the lane)."""
    return float((np.asarray(xy, np.float64) - town.nodes[lane[0]]) @ town.direction(*lane))


@functools.cache
def routes_from_lanes(town_name, goal_lane, goal_s):
    """The shortest route to (goal_lane, goal_s) from each lane's entry, in directed_edges() order.

    A lane's entry is where the passage into it ends (PASSAGE m from its start
    node): where a car that took a turn is first wholly on the lane.
    """
    town = town_lib.get_town(town_name)
    routes = []
    for lane in town.directed_edges():
        entry = town_lib.PASSAGE
        if lane == goal_lane:
            entry = max(0.0, min(entry, goal_s - SPACING))
        routes.append(build(town, plan(town, lane, goal_lane, entry, goal_s), entry, goal_s))
    return tuple(routes)


@functools.cache
def lane_geometry():
    """Every town's lanes as arrays [towns, MAX_LANES, ...], padded; lane l is directed_edges()[l].

    start:  float32 [T, L, 2]  lane centre at the start node (m)
    direction: float32 [T, L, 2]  unit travel direction
    length: float32 [T, L]     node centre to node centre (m); 0 for padding
    """
    towns = [town_lib.get_town(name) for name in town_lib.TOWN_NAMES]
    start = np.zeros((len(towns), MAX_LANES, 2), np.float32)
    direction = np.zeros((len(towns), MAX_LANES, 2), np.float32)
    length = np.zeros((len(towns), MAX_LANES), np.float32)
    for t, town in enumerate(towns):
        for i, lane in enumerate(town.directed_edges()):
            start[t, i] = lane_point(town, lane, 0.0)
            direction[t, i] = town.direction(*lane)
            length[t, i] = town.length(*lane)
    return {"start": start, "direction": direction, "length": length}
