"""Towns as data: a small road-graph description per town, and its geometry.

A town is a set of named nodes (intersections, corners) and straight two-lane
roads between them, axis-aligned, in metres (x east, y north). Traffic keeps to
the right. Everything else (the raster, buildings, routes) is derived from this
description, so a new town is a few lines of data.

Road cross-section, from the centre line outwards: lane (LANE_WIDTH), curb,
sidewalk (to SIDEWALK_OUTER), grass, buildings (from LOT_OFFSET).
"""

import dataclasses
import functools

import numpy as np

from jaxdrive import errors

LANE_WIDTH = 4.0  # m; a road is two lanes, so the road edge is 4 m from its centre line
ROAD_HALF = LANE_WIDTH
SIDEWALK_OUTER = 7.0  # m from the centre line
LOT_OFFSET = 8.5  # m from the centre line: where building lots may start
# Every node is crossed by a "passage" that starts and ends this far from its
# centre, along the route: a right turn is an arc of radius 6 m, a left turn of
# radius 10 m, both tangent to the lane centres at exactly this distance.
PASSAGE = 8.0
RIGHT_TURN_RADIUS = PASSAGE - LANE_WIDTH / 2
LEFT_TURN_RADIUS = PASSAGE + LANE_WIDTH / 2

# Unit vectors of the four road directions; index = direction code.
DIRECTIONS = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], np.float64)  # E, N, W, S


@dataclasses.dataclass(frozen=True)
class TownSpec:
    """The data of one town: node name -> (x, y) in m, and roads as node-name pairs."""

    name: str
    nodes: dict
    roads: tuple
    seed: int  # buildings, trees and colours are drawn from this seed


TOWN1 = TownSpec(
    name="town1",
    nodes={
        "a0": (0, 0), "b0": (100, 0), "c0": (200, 0), "d0": (320, 0),
        "a1": (0, 90), "b1": (100, 90), "c1": (200, 90), "d1": (320, 90),
        "a2": (0, 180), "b2": (100, 180), "c2": (200, 180),
        "a3": (0, 260), "b3": (100, 260), "c3": (200, 260), "d3": (320, 260),
    },
    roads=(
        ("a0", "b0"), ("b0", "c0"), ("c0", "d0"),
        ("a1", "b1"), ("b1", "c1"), ("c1", "d1"),
        ("a2", "b2"), ("b2", "c2"),
        ("a3", "b3"), ("b3", "c3"), ("c3", "d3"),
        ("a0", "a1"), ("a1", "a2"), ("a2", "a3"),
        ("b0", "b1"), ("b1", "b2"), ("b2", "b3"),
        ("c0", "c1"), ("c1", "c2"), ("c2", "c3"),
        ("d0", "d1"), ("d1", "d3"),
    ),
    seed=1,
)  # fmt: skip

# Town2: smaller, an L-shaped layout with one 4-way junction, two T junctions
# and five corners (curves), so test routes differ in kind from town1's.
TOWN2 = TownSpec(
    name="town2",
    nodes={
        "a": (0, 0), "b": (80, 0), "c": (170, 0),
        "d": (0, 70), "e": (80, 70), "f": (170, 70),
        "g": (0, 150), "h": (80, 150),
    },
    roads=(
        ("a", "b"), ("b", "c"), ("c", "f"), ("f", "e"), ("e", "h"),
        ("h", "g"), ("g", "d"), ("d", "a"), ("d", "e"), ("b", "e"),
    ),
    seed=2,
)  # fmt: skip

TOWN_SPECS = {spec.name: spec for spec in (TOWN1, TOWN2)}
TOWN_NAMES = tuple(TOWN_SPECS)  # index = town id in the simulator state
TRAIN_TOWN = TOWN1.name  # CoRL2017 trains in Town01; every other town is a "new town"


class UnknownTownError(errors.JaxdriveError, ValueError):
    pass


def town_id(name):
    """Town name -> index into TOWN_NAMES; a clear error listing the valid names."""
    if name not in TOWN_SPECS:
        raise UnknownTownError(f"unknown town {name!r}; valid towns are {list(TOWN_NAMES)}")
    return TOWN_NAMES.index(name)


def direction_code(vector):
    """Axis-aligned vector -> direction code (0 E, 1 N, 2 W, 3 S)."""
    return int(np.argmax(DIRECTIONS @ np.asarray(vector, np.float64)))


@dataclasses.dataclass(frozen=True)
class Town:
    """A town's road graph.

    nodes:     float64 [N, 2]   node centres (m)
    neighbour: int64   [N, 4]   neighbour node in each direction (E, N, W, S), -1 if no road
    edges:     int64   [E, 2]   undirected roads (node indices)
    """

    spec: TownSpec
    names: tuple
    nodes: np.ndarray
    neighbour: np.ndarray
    edges: np.ndarray

    @property
    def name(self):
        return self.spec.name

    def degree(self, node):
        return int((self.neighbour[node] >= 0).sum())

    def is_intersection(self, node):
        """3 or more roads meet: the commands left/right/straight apply here."""
        return self.degree(node) >= 3

    def length(self, u, v):
        return float(np.abs(self.nodes[v] - self.nodes[u]).sum())

    def direction(self, u, v):
        """Unit vector of the road from node u to node v."""
        return (self.nodes[v] - self.nodes[u]) / self.length(u, v)

    def directed_edges(self):
        """Every lane of the town as (u, v): traffic from u to v, sorted."""
        return sorted(
            [(int(u), int(v)) for u, v in self.edges] + [(int(v), int(u)) for u, v in self.edges]
        )

    def successors(self, u, v):
        """Directed edges reachable from lane (u, v) through node v, without a U-turn."""
        out = [(v, int(w)) for w in self.neighbour[v] if w >= 0 and w != u]
        return out or [(v, u)]

    def bounds(self, margin):
        """(x_min, y_min, x_max, y_max) of the nodes plus margin (m)."""
        lo, hi = self.nodes.min(0) - margin, self.nodes.max(0) + margin
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _check_spec(spec):
    for a, b in spec.roads:
        for n in (a, b):
            if n not in spec.nodes:
                raise ValueError(f"{spec.name}: road ({a}, {b}) names unknown node {n!r}")
        (xa, ya), (xb, yb) = spec.nodes[a], spec.nodes[b]
        if (xa != xb) == (ya != yb):
            raise ValueError(f"{spec.name}: road ({a}, {b}) is not axis-aligned")
        if abs(xa - xb) + abs(ya - yb) < 2 * PASSAGE + 20:
            raise ValueError(f"{spec.name}: road ({a}, {b}) is shorter than {2 * PASSAGE + 20} m")


@functools.cache
def get_town(name):
    """The road graph of the named town (cached; towns are immutable)."""
    town_id(name)
    spec = TOWN_SPECS[name]
    _check_spec(spec)
    names = tuple(spec.nodes)
    nodes = np.array([spec.nodes[n] for n in names], np.float64)
    neighbour = np.full((len(names), 4), -1, np.int64)
    edges = []
    for a, b in spec.roads:
        i, j = names.index(a), names.index(b)
        d = direction_code(nodes[j] - nodes[i])
        if neighbour[i, d] >= 0 or neighbour[j, (d + 2) % 4] >= 0:
            raise ValueError(f"{name}: two roads leave node {a!r} or {b!r} in the same direction")
        neighbour[i, d], neighbour[j, (d + 2) % 4] = j, i
        edges.append((i, j))
    town = Town(spec, names, nodes, neighbour, np.array(edges, np.int64))
    for n in range(len(names)):
        if town.degree(n) < 2:
            raise ValueError(f"{name}: node {names[n]!r} is a dead end; every node needs 2+ roads")
    return town
