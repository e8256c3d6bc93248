"""A town's description rasterised once: the top-down ground map and the static boxes.

The ground map is uint8 [H, W] at RESOLUTION m per texel; each texel holds its
ground class in the low 4 bits and, on lane texels between intersections, the
lane's travel direction + 1 (E, N, W, S -> 1..4) in the high 4 bits. The
renderer samples the class, the off-road and opposite-lane checks read both.

Static boxes (buildings, lamp poles, trees) are a `Boxes` record, axis-aligned
(yaw 0); the renderer adds the vehicles and pedestrians as yawed boxes.

`stacked_world()` stacks both towns (padded to a common shape) as a `World` of
jnp arrays, so episodes in different towns batch together, indexed by the town id.
"""

import functools

import jax
import numpy as np
from flax import struct

from jaxdrive.sim import town as town_lib

RESOLUTION = 0.2  # m per texel
MARGIN = 60.0  # m of land around the outermost nodes

GRASS, ROAD, MARKING, SIDEWALK, CURB, LOT = range(6)  # ground classes

BUILDING, POLE, FOLIAGE, VEHICLE, PEDESTRIAN = range(5)  # box kinds
FAR_AWAY = 1e6  # m: where padding boxes sit, never hit by a ray nor touched by a car


@struct.dataclass
class Boxes:
    """N boxes standing on the ground plane. Shapes for N boxes; leading axes may precede N.

    centre:  float32 [N, 2]   x, y of the footprint's centre (m)
    half:    float32 [N, 2]   half length and half width along the box's own axes (m)
    z0:      float32 [N]      bottom (m above the ground)
    z1:      float32 [N]      top (m)
    yaw:     float32 [N]      rad from +x, counter-clockwise (0 for static boxes)
    kind:    int32   [N]      BUILDING, POLE, FOLIAGE, VEHICLE or PEDESTRIAN
    colour:  float32 [N, 3]   base colour, linear RGB in [0, 1]
    variant: int32   [N]      shifts the window pattern of buildings, one of 0, 1, 2
    """

    centre: jax.Array
    half: jax.Array
    z0: jax.Array
    z1: jax.Array
    yaw: jax.Array
    kind: jax.Array
    colour: jax.Array
    variant: jax.Array

    @property
    def count(self):
        return self.kind.shape[-1]

    def __getitem__(self, index):
        """The boxes selected by `index` along the leading axis (a town id, a slice, indices)."""
        return jax.tree.map(lambda x: x[index], self)


def padding_boxes(n, xp=np):
    """n zero-size boxes FAR_AWAY: never seen, never collided with (numpy, or xp=jnp)."""
    zeros = xp.zeros(n, xp.float32)
    return Boxes(
        centre=xp.full((n, 2), FAR_AWAY, xp.float32),
        half=xp.zeros((n, 2), xp.float32),
        z0=zeros,
        z1=zeros,
        yaw=zeros,
        kind=xp.zeros(n, xp.int32),
        colour=xp.zeros((n, 3), xp.float32),
        variant=xp.zeros(n, xp.int32),
    )


def concatenate_boxes(parts, xp=np):
    """One Boxes of the given Boxes, in order (numpy, or xp=jnp)."""
    return jax.tree.map(lambda *xs: xp.concatenate(xs, 0), *parts)


@struct.dataclass
class World:
    """Every town's ground map and static boxes, padded to common shapes, indexed by town id.

    ground:  uint8   [T, H, W]   ground map (see the module docstring), padded with grass
    origin:  float32 [T, 2]      each map's lower-left corner (m)
    shape:   int32   [T, 2]      (H, W) of each town's own map
    boxes:   Boxes   [T, NB]     static boxes, padded with padding_boxes
    """

    ground: jax.Array
    origin: jax.Array
    shape: jax.Array
    boxes: Boxes


_BUILDING_COLOURS = np.array(
    [
        [0.52, 0.33, 0.28],
        [0.63, 0.55, 0.43],
        [0.55, 0.55, 0.56],
        [0.70, 0.63, 0.52],
        [0.44, 0.30, 0.27],
        [0.60, 0.46, 0.38],
        [0.66, 0.66, 0.60],
    ],
    np.float32,
)


class _Canvas:
    """A ground map with world-coordinate painting helpers (numpy, once per town)."""

    def __init__(self, bounds):
        self.x0, self.y0, x1, y1 = bounds
        self.w = int(np.ceil((x1 - self.x0) / RESOLUTION))
        self.h = int(np.ceil((y1 - self.y0) / RESOLUTION))
        self.cls = np.full((self.h, self.w), GRASS, np.uint8)
        self.lane = np.zeros((self.h, self.w), np.uint8)

    def window(self, xa, ya, xb, yb):
        """Index slices and texel-centre coordinates covering [xa, xb] x [ya, yb]."""
        i0 = max(int(np.floor((ya - self.y0) / RESOLUTION)), 0)
        i1 = min(int(np.ceil((yb - self.y0) / RESOLUTION)), self.h)
        j0 = max(int(np.floor((xa - self.x0) / RESOLUTION)), 0)
        j1 = min(int(np.ceil((xb - self.x0) / RESOLUTION)), self.w)
        ys = self.y0 + (np.arange(i0, i1) + 0.5) * RESOLUTION
        xs = self.x0 + (np.arange(j0, j1) + 0.5) * RESOLUTION
        return (slice(i0, i1), slice(j0, j1)), xs[None, :], ys[:, None]

    def rect(self, xa, ya, xb, yb, value, layer="cls", where=None):
        (si, sj), xs, ys = self.window(min(xa, xb), min(ya, yb), max(xa, xb), max(ya, yb))
        target = getattr(self, layer)[si, sj]
        inside = (xs >= min(xa, xb)) & (xs < max(xa, xb)) & (ys >= min(ya, yb)) & (ys < max(ya, yb))
        if where is not None:
            inside &= where(self.cls[si, sj])
        target[inside] = value

    def road_frame_rect(self, origin, d, along, lateral, value, layer="cls"):
        """Paints the rectangle at `along` x `lateral` (m) in the frame of a road.

        origin: node centre; d: unit road direction; lateral is to the left of d.
        """
        left = np.array([-d[1], d[0]])
        corners = [origin + a * d + b * left for a in along for b in lateral]
        xs, ys = zip(*corners, strict=True)
        self.rect(min(xs), min(ys), max(xs), max(ys), value, layer)


def _paint_roads(town, cv):
    nodes = town.nodes
    # Every edge's sidewalk band first, then every road on top of them.
    for half, layer in ((town_lib.SIDEWALK_OUTER, SIDEWALK), (town_lib.ROAD_HALF, ROAD)):
        for u, v in town.edges:
            d, length = town.direction(u, v), town.length(u, v)
            cv.road_frame_rect(nodes[u], d, (-half, length + half), (-half, half), layer)
    # Rounded curbs where two roads meet at a right angle, so turning cars have room.
    r = town_lib.PASSAGE - town_lib.ROAD_HALF
    for n, centre in enumerate(nodes):
        for sx in (-1, 1):
            for sy in (-1, 1):
                if town.neighbour[n, 0 if sx > 0 else 2] < 0 or town.neighbour[n, 1 if sy > 0 else 3] < 0:
                    continue
                cx, cy = centre[0] + sx * town_lib.PASSAGE, centre[1] + sy * town_lib.PASSAGE
                xa, xb = sorted((centre[0] + sx * town_lib.ROAD_HALF, cx))
                ya, yb = sorted((centre[1] + sy * town_lib.ROAD_HALF, cy))
                (si, sj), xs, ys = cv.window(xa, ya, xb, yb)
                outside = (xs - cx) ** 2 + (ys - cy) ** 2 > r * r
                cv.cls[si, sj][outside] = ROAD
    # A curb: the sidewalk's first texels next to the road.
    road = cv.cls == ROAD
    near = road.copy()
    for shift in (1, 2):
        near[shift:] |= road[:-shift]
        near[:-shift] |= road[shift:]
        near[:, shift:] |= road[:, :-shift]
        near[:, :-shift] |= road[:, shift:]
    cv.cls[near & (cv.cls == SIDEWALK)] = CURB


def _paint_markings_and_lanes(town, cv):
    nodes = town.nodes
    for u, v in town.edges:
        d, length = town.direction(u, v), town.length(u, v)
        for sign in (1.0, -1.0):
            # The lane of traffic along sign * d lies right of that direction.
            code = town_lib.direction_code(sign * d) + 1
            lateral = (-town_lib.ROAD_HALF, 0.0) if sign > 0 else (0.0, town_lib.ROAD_HALF)
            cv.road_frame_rect(
                nodes[u],
                d,
                (town_lib.ROAD_HALF, length - town_lib.ROAD_HALF),
                lateral,
                code << 4,
                layer="lane",
            )
        # Centre line: 3 m dashes, 3 m gaps, clear of the junction areas.
        start = 9.0 if town.is_intersection(u) else town_lib.ROAD_HALF
        end = length - (9.0 if town.is_intersection(v) else town_lib.ROAD_HALF)
        for a in np.arange(start, end - 1.0, 6.0):
            # Two texels wide (0.4 m), so it is centred on the centre line exactly
            # (texel borders fall on whole metres).
            cv.road_frame_rect(nodes[u], d, (a, min(a + 3.0, end)), (-0.2, 0.2), MARKING)
    for n, centre in enumerate(nodes):
        if not town.is_intersection(n):
            continue
        for code in range(4):
            m = town.neighbour[n, code]
            if m < 0:
                continue
            d = town_lib.DIRECTIONS[code]
            # Zebra crossing across the whole road, stripes parallel to the road.
            for b in np.arange(-town_lib.ROAD_HALF + 0.3, town_lib.ROAD_HALF - 0.3, 1.0):
                cv.road_frame_rect(centre, d, (4.6, 7.0), (b, b + 0.5), MARKING)
            # Stop line across the incoming lane (traffic towards n is left of d).
            cv.road_frame_rect(centre, d, (7.4, 7.8), (0.0, town_lib.ROAD_HALF - 0.2), MARKING)


def _box(cx, cy, z0, hx, hy, z1, kind, colour, variant=0):
    """One axis-aligned static box, as a dict of Boxes' fields (stacked by _stack)."""
    return dict(
        centre=(cx, cy),
        half=(hx, hy),
        z0=z0,
        z1=z1,
        yaw=0.0,
        kind=kind,
        colour=colour,
        variant=variant,
    )


def _stack(boxes):
    dtypes = dict(kind=np.int32, variant=np.int32)
    return Boxes(
        **{name: np.array([b[name] for b in boxes], dtypes.get(name, np.float32)) for name in boxes[0]}
    )


def _lots(rng, x0, y0, x1, y1):
    """Splits the block [x0, x1] x [y0, y1] into building lots along its sides."""
    w, h = x1 - x0, y1 - y0
    if w < 8 or h < 8:
        return []
    depth = min(14.0, w / 2, h / 2)
    if w <= 2 * depth + 4 or h <= 2 * depth + 4:
        return [(x0, y0, x1, y1)]

    def split(a, b):
        cuts = [a]
        while b - cuts[-1] > 30:
            cuts.append(cuts[-1] + rng.uniform(14, 26))
        return list(zip(cuts, cuts[1:] + [b], strict=True))

    lots = [(a, y0, b, y0 + depth) for a, b in split(x0, x1)]
    lots += [(a, y1 - depth, b, y1) for a, b in split(x0, x1)]
    lots += [(x0, a, x0 + depth, b) for a, b in split(y0 + depth, y1 - depth)]
    lots += [(x1 - depth, a, x1, b) for a, b in split(y0 + depth, y1 - depth)]
    return lots


def _tree(rng, x, y):
    s = rng.uniform(1.2, 2.0)
    green = np.array([0.22, 0.42, 0.16]) * rng.uniform(0.8, 1.2)
    return [
        _box(x, y, 0.0, 0.18, 0.18, 2.6, FOLIAGE, (0.35, 0.25, 0.15)),
        _box(x, y, 2.2, s, s, 2.2 + 2 * s, FOLIAGE, green),
    ]


def _static_boxes(town, cv):
    rng = np.random.default_rng(town.spec.seed)
    boxes = []
    xs = np.unique(town.nodes[:, 0])
    ys = np.unique(town.nodes[:, 1])
    xs = np.concatenate([[xs[0] - MARGIN + 5], xs, [xs[-1] + MARGIN - 5]])
    ys = np.concatenate([[ys[0] - MARGIN + 5], ys, [ys[-1] + MARGIN - 5]])
    off = town_lib.LOT_OFFSET
    for xa, xb in zip(xs[:-1], xs[1:], strict=True):
        for ya, yb in zip(ys[:-1], ys[1:], strict=True):
            for lx0, ly0, lx1, ly1 in _lots(rng, xa + off, ya + off, xb - off, yb - off):
                if rng.random() < 0.2:  # a small park with trees instead of a building
                    for _ in range(2):
                        boxes += _tree(rng, rng.uniform(lx0 + 2, lx1 - 2), rng.uniform(ly0 + 2, ly1 - 2))
                    continue
                inset = rng.uniform(0.0, 1.5)
                cx, cy = (lx0 + lx1) / 2, (ly0 + ly1) / 2
                hx, hy = (lx1 - lx0) / 2 - inset - 0.3, (ly1 - ly0) / 2 - inset - 0.3
                colour = _BUILDING_COLOURS[rng.integers(len(_BUILDING_COLOURS))] * rng.uniform(0.9, 1.1)
                boxes.append(
                    _box(
                        cx,
                        cy,
                        0.0,
                        hx,
                        hy,
                        rng.uniform(7, 22),
                        BUILDING,
                        colour,
                        variant=rng.integers(3),
                    )
                )
                cv.rect(cx - hx, cy - hy, cx + hx, cy + hy, LOT, where=lambda c: c == GRASS)
    # Lamp poles on the sidewalks and trees on the grass verge, along every road.
    for u, v in town.edges:
        d, length = town.direction(u, v), town.length(u, v)
        left = np.array([-d[1], d[0]])
        for a in np.arange(14.0, length - 13.0, 28.0):
            for side in (-1, 1):
                p = town.nodes[u] + a * d + side * (town_lib.SIDEWALK_OUTER - 0.8) * left
                boxes.append(_box(p[0], p[1], 0.0, 0.12, 0.12, 6.0, POLE, (0.35, 0.35, 0.38)))
        for a in np.arange(26.0, length - 20.0, 28.0):
            side = rng.choice((-1, 1))
            p = town.nodes[u] + a * d + side * (town_lib.SIDEWALK_OUTER + 1.0) * left
            boxes += _tree(rng, p[0], p[1])
    return _stack(boxes)


@functools.cache
def build(name):
    """(ground uint8 [H, W], origin float32 [2] (m, the map's lower-left corner), Boxes [NB]).

    Cached: a town is rasterised once per process.
    """
    town = town_lib.get_town(name)
    cv = _Canvas(town.bounds(MARGIN))
    _paint_roads(town, cv)
    _paint_markings_and_lanes(town, cv)
    boxes = _static_boxes(town, cv)
    ground = cv.cls | cv.lane
    ground.setflags(write=False)
    return ground, np.array([cv.x0, cv.y0], np.float32), boxes


@functools.cache
def stacked_world():
    """Every town as one World of jnp arrays (see World), indexed by town id."""
    import jax.numpy as jnp

    built = [build(n) for n in town_lib.TOWN_NAMES]
    h = max(g.shape[0] for g, _, _ in built)
    w = max(g.shape[1] for g, _, _ in built)
    nb = max(b.count for _, _, b in built)
    ground = np.full((len(built), h, w), GRASS, np.uint8)
    for t, (g, _, _) in enumerate(built):
        ground[t, : g.shape[0], : g.shape[1]] = g
    boxes = [concatenate_boxes([b, padding_boxes(nb - b.count)]) for _, _, b in built]
    world = World(
        ground=ground,
        origin=np.stack([o for _, o, _ in built]),
        shape=np.array([g.shape for g, _, _ in built], np.int32),
        boxes=jax.tree.map(lambda *xs: np.stack(xs), *boxes),
    )
    # The first call may come from inside a jit trace; the cached arrays must be
    # concrete device arrays all the same, never that trace's tracers.
    with jax.ensure_compile_time_eval():
        return jax.tree.map(jnp.asarray, world)
