"""The CoRL2017 camera, rendered straight to the 88 x 200 crop (pure jnp, per-pixel rays).

CARLA's camera: 800 x 600, 100 degrees horizontal field of view, 2.0 m forward
of the car's centre and 1.4 m up, pitched 15 degrees down. The dataset crops
rows 115:510 and resizes to 200 x 88; here each output pixel's ray is computed
from that crop geometry directly, so the frames match without rendering the
800 x 600 image. The ground is found by intersecting each ray with the ground
plane and sampling the town's raster; buildings, poles, trees, vehicles and
pedestrians are boxes, hit by exact slab ray-box tests. To keep the cost fixed,
only the K_STATIC nearest static boxes (and the nearest vehicles and
pedestrians) are traced per frame, and each strip of STRIP_COLS columns only
against those of them its rays can meet (`_trace_strips`; the same frame as
tracing them all, bit for bit).

`classes` gives each pixel of a frame one of the eight CLASSES, from the same
rays and the same nearest hit (box, ground or sky) as `render` (both read
`_hits`), so the class map agrees with the frame pixel for pixel. The town's
ground classes and the box kinds map onto them as follows: ROAD -> road;
MARKING -> lane_marking; SIDEWALK, CURB and LOT (the bare ground of a
building's plot, seen around its walls) -> sidewalk, the paved or bare ground
off the road; GRASS (and the land beyond the map) -> vegetation; BUILDING and
POLE (lamp poles, static structures like the walls) -> building; FOLIAGE (tree
trunks and crowns) -> vegetation; VEHICLE -> vehicle; PEDESTRIAN -> pedestrian;
a ray that meets neither box nor ground -> sky. Ground so far away that the
haze hides it is still ground.

Conventions: world x east, y north, z up (m); yaw in rad from +x, counter-clockwise.
Rays are (forward, left, up) in the car's frame.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive.sim import weather as weather_lib
from jaxdrive.sim import world as world_lib

IMAGE_W, IMAGE_H = 800, 600  # CARLA's camera image (px)
FOV_DEG = 100.0
FOCAL = (IMAGE_W / 2) / np.tan(np.radians(FOV_DEG / 2))  # px
CROP_TOP, CROP_BOTTOM = 115, 510  # rows of the 800 x 600 image kept by the dataset
OUT_H, OUT_W = 88, 200
CAMERA_FORWARD, CAMERA_UP = 2.0, 1.4  # m, from the car's centre on the ground
PITCH = np.radians(15.0)  # down

K_STATIC, K_VEHICLES, K_PEDESTRIANS = 20, 6, 6
_FAR = 1e9

# The class map's classes (`classes`), named CLASS_* apart from the town's ground classes.
CLASSES = ("road", "lane_marking", "sidewalk", "vehicle", "pedestrian", "building", "vegetation", "sky")
(
    CLASS_ROAD,
    CLASS_LANE_MARKING,
    CLASS_SIDEWALK,
    CLASS_VEHICLE,
    CLASS_PEDESTRIAN,
    CLASS_BUILDING,
    CLASS_VEGETATION,
    CLASS_SKY,
) = range(len(CLASSES))
# The town's ground classes and box kinds -> classes, as the module docstring explains.
_CLASS_OF_GROUND = {
    world_lib.GRASS: CLASS_VEGETATION,
    world_lib.ROAD: CLASS_ROAD,
    world_lib.MARKING: CLASS_LANE_MARKING,
    world_lib.SIDEWALK: CLASS_SIDEWALK,
    world_lib.CURB: CLASS_SIDEWALK,
    world_lib.LOT: CLASS_SIDEWALK,
}
_CLASS_OF_BOX = {
    world_lib.BUILDING: CLASS_BUILDING,
    world_lib.POLE: CLASS_BUILDING,
    world_lib.FOLIAGE: CLASS_VEGETATION,
    world_lib.VEHICLE: CLASS_VEHICLE,
    world_lib.PEDESTRIAN: CLASS_PEDESTRIAN,
}
# The class map's class of each of the world's ground classes (uint8 texel & 15).
GROUND_CLASS = np.array([_CLASS_OF_GROUND.get(c, CLASS_VEGETATION) for c in range(16)], np.int32)
_BOX_CLASS = np.array([_CLASS_OF_BOX[k] for k in range(len(_CLASS_OF_BOX))], np.int32)


def pixel_to_image(row, col):
    """Output pixel centre (row, col) -> (u, v) in the 800 x 600 image, in px.

    (u, v) are continuous coordinates whose integers are pixel edges, as image
    resizing maps them: the output pixel covers [4 col, 4 col + 4] horizontally.
    """
    u = (np.asarray(col, np.float64) + 0.5) * IMAGE_W / OUT_W
    v = CROP_TOP + (np.asarray(row, np.float64) + 0.5) * (CROP_BOTTOM - CROP_TOP) / OUT_H
    return u, v


def horizon_row():
    """The (fractional) output row whose centre sees the horizon: above it, sky."""
    v = IMAGE_H / 2 - FOCAL * np.tan(PITCH)
    return (v - CROP_TOP) * OUT_H / (CROP_BOTTOM - CROP_TOP) - 0.5


@functools.cache
def camera_rays(supersample=1):
    """Unit rays float32 [88 s, 200 s, 3] in the car frame (forward, left, up)."""
    s = supersample
    rows = (np.arange(OUT_H * s) + 0.5) / s - 0.5
    cols = (np.arange(OUT_W * s) + 0.5) / s - 0.5
    u, v = pixel_to_image(rows[:, None], cols[None, :])
    return image_rays(u, v)


def image_rays(u, v):
    """Unit rays float32 [..., 3] in the car frame through points (u, v) [...] of the 800 x 600 image (px)."""
    xc = (u - IMAGE_W / 2) / FOCAL  # right
    yc = (v - IMAGE_H / 2) / FOCAL  # down
    c, sn = np.cos(PITCH), np.sin(PITCH)
    forward = c - yc * sn
    up = -sn - yc * c
    left = -xc
    rays = np.stack(np.broadcast_arrays(forward, left, up), -1)
    return (rays / np.linalg.norm(rays, axis=-1, keepdims=True)).astype(np.float32)


def camera_pose(position, heading):
    """Camera (x, y) in m from the car's centre position [2] and heading (rad)."""
    return position + CAMERA_FORWARD * jnp.stack([jnp.cos(heading), jnp.sin(heading)])


def _hash(a, b, c=0):
    """Integer hash of int32 arrays -> float32 in [0, 1): procedural texture and rain."""
    h = a.astype(jnp.uint32) * jnp.uint32(374761393) + b.astype(jnp.uint32) * jnp.uint32(668265263)
    h = h + jnp.asarray(c).astype(jnp.uint32) * jnp.uint32(2246822519)
    h = (h ^ (h >> 13)) * jnp.uint32(1274126177)
    h = h ^ (h >> 16)
    return (h >> 8).astype(jnp.float32) / float(1 << 24)


def scene_boxes(
    static_boxes, cam_xy, cam_yaw, vehicle_pose, vehicle_active, pedestrian_pose, pedestrian_active
):
    """The boxes one frame traces: a world.Boxes [K_STATIC + K_VEHICLES + K_PEDESTRIANS].

    static_boxes: world.Boxes [NB]; vehicle_pose [V, 3] and pedestrian_pose
    [P, 3] as (x, y, yaw); the nearest of each kind are kept by a top-k on
    distance, static boxes first (render traces those without yaw). Boxes
    behind the camera count as far, since they cannot be seen.
    """
    fwd = jnp.stack([jnp.cos(cam_yaw), jnp.sin(cam_yaw)])

    def distance(centre, half):
        rel = centre - cam_xy
        nearest = jnp.clip(cam_xy, centre - half, centre + half) - cam_xy
        behind = (rel @ fwd + jnp.abs(half).max(-1)) < -1.0
        return jnp.linalg.norm(nearest, axis=-1) + jnp.where(behind, 1e4, 0.0)

    d = distance(static_boxes.centre, static_boxes.half)
    k = min(K_STATIC, static_boxes.count)
    _, idx = jax.lax.top_k(-d, k)
    parts = [static_boxes[idx]]
    for pose, active, count, kind, size in (
        (vehicle_pose, vehicle_active, K_VEHICLES, world_lib.VEHICLE, (2.3, 1.0, 1.55)),
        (pedestrian_pose, pedestrian_active, K_PEDESTRIANS, world_lib.PEDESTRIAN, (0.25, 0.3, 1.8)),
    ):
        n = pose.shape[0]
        k = min(count, n)
        if k == 0:
            continue
        dist = jnp.where(active, distance(pose[:, :2], jnp.full((n, 2), size[0])), _FAR)
        _, idx = jax.lax.top_k(-dist, k)
        far = jnp.where(active[idx], 0.0, world_lib.FAR_AWAY)[:, None]
        parts.append(
            world_lib.Boxes(
                centre=pose[idx, :2] + far,
                half=jnp.broadcast_to(jnp.array(size[:2], jnp.float32), (k, 2)),
                z0=jnp.zeros(k, jnp.float32),
                z1=jnp.full(k, size[2], jnp.float32),
                yaw=pose[idx, 2],
                kind=jnp.full(k, kind, jnp.int32),
                colour=_palette(kind)[idx % _palette(kind).shape[0]],
                variant=(idx % 3).astype(jnp.int32),
            )
        )
    return world_lib.concatenate_boxes(parts, jnp)


def _palette(kind):
    if kind == world_lib.VEHICLE:  # red, blue, white, dark grey, silver, green, yellow
        return jnp.array(
            [
                [0.65, 0.05, 0.05],
                [0.08, 0.15, 0.55],
                [0.85, 0.85, 0.85],
                [0.15, 0.15, 0.17],
                [0.55, 0.56, 0.58],
                [0.10, 0.40, 0.18],
                [0.80, 0.65, 0.10],
            ]
        )
    return jnp.array(
        [
            [0.7, 0.2, 0.2],
            [0.2, 0.35, 0.7],
            [0.85, 0.8, 0.3],
            [0.25, 0.55, 0.3],
            [0.9, 0.9, 0.9],
            [0.4, 0.25, 0.5],
        ]
    )


def _safe_inverse(x):
    return 1.0 / jnp.where(jnp.abs(x) < 1e-9, 1e-9, x)


def _trace(d, origin, boxes, num_axis_aligned):
    """Nearest box hit per ray: (t [P], box index [P], face axis [P]; t = _FAR if none).

    d: world ray directions (dx, dy, dz), each [P]; boxes: world.Boxes. The first num_axis_aligned
    boxes have no yaw (the static ones): their slab tests reuse the rays'
    inverse directions, the others rotate the ray first.
    """
    ox, oy, oz = origin
    dx, dy, dz = d
    inv_dx, inv_dy, inv_z = _safe_inverse(dx), _safe_inverse(dy), _safe_inverse(dz)

    def slab(carry, b, i, lox, loy, inv_x, inv_y):
        return _slab(carry, b.half[0], b.half[1], b.z0 - oz, b.z1 - oz, i, lox, loy, inv_x, inv_y, inv_z)

    def aligned_box(carry, box_and_index):
        b, i = box_and_index
        return slab(carry, b, i, ox - b.centre[0], oy - b.centre[1], inv_dx, inv_dy), None

    def rotated_box(carry, box_and_index):
        b, i = box_and_index
        cb, sb = jnp.cos(b.yaw), jnp.sin(b.yaw)
        rx, ry = ox - b.centre[0], oy - b.centre[1]
        lox = cb * rx + sb * ry
        loy = -sb * rx + cb * ry
        inv_x = _safe_inverse(cb * dx + sb * dy)
        inv_y = _safe_inverse(-sb * dx + cb * dy)
        return slab(carry, b, i, lox, loy, inv_x, inv_y), None

    n = dx.shape[0]
    carry = (jnp.full(n, _FAR, jnp.float32), jnp.zeros(n, jnp.int32), jnp.zeros(n, jnp.int32))
    index = jnp.arange(boxes.count)
    k = num_axis_aligned
    carry, _ = jax.lax.scan(aligned_box, carry, (boxes[:k], index[:k]), unroll=2)
    if boxes.count > k:
        carry, _ = jax.lax.scan(rotated_box, carry, (boxes[k:], index[k:]), unroll=2)
    return carry


def _slab(carry, hx, hy, dz0, dz1, i, lox, loy, inv_x, inv_y, inv_z, valid=True):
    """One box's slab test, kept where it is nearer than the carry's (t, box index, face axis).

    The ray starts at (lox, loy) in the box's own frame, dz0 and dz1 below and above the box's
    bottom and top; inv_*: the inverse direction. Every argument broadcasts against the rays.
    """
    t_best, i_best, a_best = carry
    tx1, tx2 = (-hx - lox) * inv_x, (hx - lox) * inv_x
    ty1, ty2 = (-hy - loy) * inv_y, (hy - loy) * inv_y
    tz1, tz2 = dz0 * inv_z, dz1 * inv_z
    nx, ny, nz = jnp.minimum(tx1, tx2), jnp.minimum(ty1, ty2), jnp.minimum(tz1, tz2)
    t_near = jnp.maximum(jnp.maximum(nx, ny), nz)
    t_far = jnp.minimum(jnp.minimum(jnp.maximum(tx1, tx2), jnp.maximum(ty1, ty2)), jnp.maximum(tz1, tz2))
    hit = (t_near <= t_far) & (t_near > 0) & (t_near < t_best) & valid
    axis = jnp.where(t_near == nx, 0, jnp.where(t_near == ny, 1, 2))
    return (
        jnp.where(hit, t_near, t_best),
        jnp.where(hit, i, i_best),
        jnp.where(hit, axis, a_best),
    )


# Culling: a frame's rays are traced strip by strip, STRIP_COLS output columns a strip, each
# strip against only the boxes whose footprint, seen from the camera, spans an azimuth that
# one of its rays has (a ray can only meet a box whose footprint its ground track crosses).
# The boxes a strip keeps are traced in their order, so the nearest hit, its box and its face
# are those of tracing every box (`_trace`): the frames are the same, bit for bit (tested).
STRIP_COLS = 8
AZIMUTH_MARGIN = 0.01  # rad, added to either side of a strip's and a box's azimuth range
INSIDE_MARGIN = 0.1  # m: a camera this near a footprint traces the box in every strip


@functools.cache
def _strip_azimuths(supersample):
    """(lowest, highest) azimuth [S] (rad, left of forward) of the camera rays of each strip."""
    rays = camera_rays(supersample).astype(np.float64)  # [H, W, 3]
    h, w, _ = rays.shape
    cols = STRIP_COLS * supersample
    azimuth = np.arctan2(rays[..., 1], rays[..., 0]).reshape(h, w // cols, cols)
    return azimuth.min((0, 2)) - AZIMUTH_MARGIN, azimuth.max((0, 2)) + AZIMUTH_MARGIN


def _strip_boxes(boxes, cam_xy, cam_yaw, num_axis_aligned, supersample):
    """(box indices [S, K], the first count[s] of them those strip s traces, in order; count [S])."""
    k = boxes.count
    yaw = jnp.where(jnp.arange(k) < num_axis_aligned, 0.0, boxes.yaw)
    cb, sb = jnp.cos(yaw)[:, None], jnp.sin(yaw)[:, None]
    ux = boxes.half[:, :1] * jnp.array([1.0, 1.0, -1.0, -1.0])
    uy = boxes.half[:, 1:] * jnp.array([1.0, -1.0, 1.0, -1.0])
    rel = boxes.centre - cam_xy  # [K, 2]
    corners_x = rel[:, :1] + cb * ux - sb * uy  # [K, 4], from the camera
    corners_y = rel[:, 1:] + sb * ux + cb * uy
    c, s = jnp.cos(cam_yaw), jnp.sin(cam_yaw)

    def azimuth(x, y):  # left of the camera's forward
        return jnp.arctan2(-x * s + y * c, x * c + y * s)

    centre = azimuth(rel[:, 0], rel[:, 1])[:, None]
    # The footprint is convex and the camera outside it, so its corners lie within pi of the
    # centre's direction, and their azimuths' range is the footprint's.
    offset = jnp.mod(azimuth(corners_x, corners_y) - centre + np.pi, 2 * np.pi) - np.pi
    low = (centre + offset.min(1, keepdims=True))[:, 0] - AZIMUTH_MARGIN
    high = (centre + offset.max(1, keepdims=True))[:, 0] + AZIMUTH_MARGIN
    local_x = -(cb[:, 0] * rel[:, 0] + sb[:, 0] * rel[:, 1])  # the camera in the box's frame
    local_y = -(-sb[:, 0] * rel[:, 0] + cb[:, 0] * rel[:, 1])
    inside = (jnp.abs(local_x) <= boxes.half[:, 0] + INSIDE_MARGIN) & (
        jnp.abs(local_y) <= boxes.half[:, 1] + INSIDE_MARGIN
    )
    strip_low, strip_high = (jnp.asarray(a, jnp.float32)[:, None] for a in _strip_azimuths(supersample))
    overlap = inside[None]
    for turn in (-2 * np.pi, 0.0, 2 * np.pi):
        overlap = overlap | ((low[None] + turn <= strip_high) & (high[None] + turn >= strip_low))
    order = jnp.argsort(~overlap, axis=1, stable=True)  # the kept boxes first, in index order
    return order.astype(jnp.int32), overlap.sum(1)


def _strips(x, supersample):
    """Pixels [..., H * W] in row-major order -> [..., H * W] strip by strip (each strip row-major)."""
    h, w, cols = OUT_H * supersample, OUT_W * supersample, STRIP_COLS * supersample
    lead = x.shape[:-1]
    x = x.reshape(*lead, h, w // cols, cols)
    return x.swapaxes(-3, -2).reshape(*lead, h * w)


def _unstrip(x, supersample):
    """The inverse of `_strips`: [..., H * W] strip by strip -> [..., H, W]."""
    h, w, cols = OUT_H * supersample, OUT_W * supersample, STRIP_COLS * supersample
    lead = x.shape[:-1]
    return x.reshape(*lead, w // cols, h, cols).swapaxes(-3, -2).reshape(*lead, h, w)


def _trace_strips(d, origin, boxes, num_axis_aligned, cam_yaw, supersample):
    """`_trace` of the camera's ray grid in strip order (`_world_rays(..., strips=True)`).

    Each strip is traced against the boxes it can meet (`_strip_boxes`): first its boxes
    without yaw, then the others, each as `_trace` does it. Each loop runs as many times as
    the strip with the most such boxes has; each time every strip traces its next box (or
    none, once its boxes are done). The hits come back in strip order too.

    XLA CPU fuses multiplies and adds (FMA) as the shape of the expression suggests, so the
    two loops spell the slab tests as `_trace` spells them, with the box's numbers a column
    against the strip's rays: spelt otherwise (one loop choosing the rotation per box with
    `where`), some distances moved by an ulp.
    """
    ox, oy, oz = origin
    h, w = OUT_H * supersample, OUT_W * supersample
    cols = STRIP_COLS * supersample
    strips = w // cols
    dx, dy, dz = (jnp.broadcast_to(x, (h * w,)).reshape(strips, h * cols) for x in d)
    inv_dx, inv_dy, inv_z = _safe_inverse(dx), _safe_inverse(dy), _safe_inverse(dz)
    order, count = _strip_boxes(boxes, jnp.stack([ox, oy]), cam_yaw, num_axis_aligned, supersample)
    kept = jnp.arange(boxes.count)[None, :] < count[:, None]
    num_aligned = jnp.sum(kept & (order < num_axis_aligned), axis=1)  # [S], the first of each strip's boxes

    def column(x):
        return x[:, None]

    def slab(carry, b, i, lox, loy, inv_x, inv_y, valid):
        return _slab(
            carry,
            column(b.half[:, 0]),
            column(b.half[:, 1]),
            column(b.z0 - oz),
            column(b.z1 - oz),
            column(i),
            lox,
            loy,
            inv_x,
            inv_y,
            inv_z,
            column(valid),
        )

    def aligned_box(state):
        n, carry = state
        i = order[:, n]
        b = boxes[i]
        lox, loy = column(ox - b.centre[:, 0]), column(oy - b.centre[:, 1])
        return n + 1, slab(carry, b, i, lox, loy, inv_dx, inv_dy, n < num_aligned)

    def rotated_box(state):
        n, carry = state
        i = jnp.take_along_axis(order, column(jnp.minimum(num_aligned + n, boxes.count - 1)), 1)[:, 0]
        b = boxes[i]
        cb, sb = jnp.cos(b.yaw), jnp.sin(b.yaw)
        rx, ry = ox - b.centre[:, 0], oy - b.centre[:, 1]
        lox = cb * rx + sb * ry
        loy = -sb * rx + cb * ry
        inv_x = _safe_inverse(column(cb) * dx + column(sb) * dy)
        inv_y = _safe_inverse(-column(sb) * dx + column(cb) * dy)
        return n + 1, slab(carry, b, i, column(lox), column(loy), inv_x, inv_y, num_aligned + n < count)

    shape = (strips, h * cols)
    carry = (jnp.full(shape, _FAR, jnp.float32), jnp.zeros(shape, jnp.int32), jnp.zeros(shape, jnp.int32))
    _, carry = jax.lax.while_loop(lambda state: state[0] < num_aligned.max(), aligned_box, (0, carry))
    rotated = (count - num_aligned).max()
    _, carry = jax.lax.while_loop(lambda state: state[0] < rotated, rotated_box, (0, carry))
    return tuple(x.reshape(h * w) for x in carry)


# Colours are channel-major, [3, P] (structure of arrays): every per-pixel
# operation is then a contiguous vector loop, where [P, 3] made XLA CPU stride
# by 3 (measured: the whole frame x1.9 faster at batch 64).


def _col(v):
    """A weather colour [3] (or a scalar) broadcastable against [3, P]."""
    return v[:, None] if jnp.ndim(v) == 1 else v


def _sky(w, dx, dy, dz):
    top, horizon = _col(weather_lib.param(w, "sky_top")), _col(weather_lib.param(w, "sky_horizon"))
    g = jnp.clip(dz, 0.0, 1.0) ** 0.6
    colour = horizon * (1 - g) + top * g
    sun = weather_lib.param(w, "sun_dir")
    cos_sun = dx * sun[0] + dy * sun[1] + dz * sun[2]
    glow = 0.35 * jnp.exp((cos_sun - 1) * 30) + 0.8 * jnp.exp((cos_sun - 1) * 900)
    glow = glow * (1 - weather_lib.param(w, "clouds"))
    return colour + glow * _col(weather_lib.param(w, "light"))


# Ground class -> (base colour, texture amplitude).
_GROUND = np.zeros((8, 4), np.float32)
_GROUND[world_lib.GRASS] = (0.27, 0.44, 0.17, 0.35)
_GROUND[world_lib.ROAD] = (0.31, 0.31, 0.33, 0.22)
_GROUND[world_lib.MARKING] = (0.86, 0.86, 0.84, 0.08)
_GROUND[world_lib.SIDEWALK] = (0.63, 0.63, 0.61, 0.10)
_GROUND[world_lib.CURB] = (0.52, 0.52, 0.52, 0.10)
_GROUND[world_lib.LOT] = (0.36, 0.31, 0.27, 0.20)


def ground_lookup(world, town, gx, gy):
    """Ground map texels (uint8) at world points (m); grass outside the map."""
    res = world_lib.RESOLUTION
    j = jnp.floor((gx - world.origin[town, 0]) / res).astype(jnp.int32)
    i = jnp.floor((gy - world.origin[town, 1]) / res).astype(jnp.int32)
    h, w = world.shape[town, 0], world.shape[town, 1]
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    texel = world.ground[town, jnp.clip(i, 0, h - 1), jnp.clip(j, 0, w - 1)]
    return jnp.where(inside, texel, jnp.uint8(world_lib.GRASS)), i, j


def _ground_colour(cls, i, j, gx, gy):
    """[3, P] ground colour of ground classes cls [P] at texels (i, j), world points (gx, gy)."""
    base = jnp.asarray(_GROUND.T)[:, cls]  # [4, P]
    fine = _hash(i // 2, j // 2) - 0.5
    coarse = _hash(i // 12, j // 12, 7) - 0.5
    colour = base[:3] * (1 + base[3] * (fine + 0.6 * coarse))
    # Sidewalk slabs: darker seams every 2 m.
    seam = (jnp.mod(gx, 2.0) < 0.12) | (jnp.mod(gy, 2.0) < 0.12)
    return jnp.where((cls == world_lib.SIDEWALK) & seam, colour * 0.82, colour)


def _box_colour(box, axis, local_x, local_y, z, sky_reflection):
    """[3, P] colour of box faces with their detail: windows, car glass and wheels, clothes.

    box: the hit box of each pixel, from _per_pixel.
    """
    kind, base = box.kind, box.colour
    u = jnp.where(axis == 0, local_y, local_x)
    side = axis != 2
    shift = box.variant.astype(jnp.float32) * 0.3
    window = (
        side
        & (jnp.mod(u / 3.2 + shift, 1.0) > 0.28)
        & (jnp.mod(u / 3.2 + shift, 1.0) < 0.72)
        & (jnp.mod((z - 0.6) / 3.0, 1.0) > 0.35)
        & (jnp.mod((z - 0.6) / 3.0, 1.0) < 0.8)
        & (z > 1.5)
        & (z < box.z1 - 0.8)
    )
    glass = jnp.array([0.13, 0.16, 0.2])[:, None] + 0.25 * sky_reflection
    colour = jnp.where((kind == world_lib.BUILDING) & window, glass, base)
    car_glass = (kind == world_lib.VEHICLE) & side & (z > 0.95) & (z < 1.42)
    wheel = (kind == world_lib.VEHICLE) & (z < 0.35)
    colour = jnp.where(car_glass, 0.6 * glass, colour)
    colour = jnp.where(wheel, _col(jnp.array([0.05, 0.05, 0.05])), colour)
    ped = kind == world_lib.PEDESTRIAN
    colour = jnp.where(ped & (z > 1.55), _col(jnp.array([0.75, 0.6, 0.48])), colour)
    colour = jnp.where(ped & (z < 0.85), _col(jnp.array([0.15, 0.15, 0.28])), colour)
    return colour


def _world_rays(cam_yaw, supersample, strips=False):
    """Camera rays in the world, (dx, dy, dz) each [P]: the car-frame rays turned by the yaw.

    strips: the pixels in strip order (`_strips`) rather than row by row.
    """
    rays_car = camera_rays(supersample).reshape(-1, 3)
    if strips:
        rays_car = _strips(rays_car.T, supersample).T
    c, s = jnp.cos(cam_yaw), jnp.sin(cam_yaw)
    dx = rays_car[:, 0] * c - rays_car[:, 1] * s
    dy = rays_car[:, 0] * s + rays_car[:, 1] * c
    return dx, dy, jnp.asarray(rays_car[:, 2])  # a turn about z leaves z as it is


@functools.cache
def _ground_distance(supersample, strips=False):
    """Distance to the ground plane along each car-frame ray [P] (_FAR for rays above it).

    strips: in strip order, as `_world_rays`.
    """
    up = camera_rays(supersample)[..., 2].reshape(-1)
    if strips:
        up = _strips(up, supersample)
    return np.where(up < -1e-6, CAMERA_UP / -np.minimum(up, -1e-6), _FAR).astype(np.float32)


def render(
    world, town, weather_row, cam_xy, cam_yaw, boxes, step, supersample=1, num_static=K_STATIC, cull=True
):
    """One camera frame: uint8 [88, 200, 3].

    world: `world.stacked_world()`, a world.World; town: int32 [] town id; weather_row: [NUM_PARAMS];
    cam_xy [2] (m) and cam_yaw (rad): the camera pose (see camera_pose);
    boxes: world.Boxes [K] from scene_boxes, the first num_static of them without yaw;
    step: int32 [] (animates the rain);
    cull: trace strip by strip, each strip against the boxes it can meet (see STRIP_COLS),
    x1.5 faster at batch 64 on a CPU; False traces every ray against every box. Same frame.
    """
    rays, t_ground, grid = _camera_grid(cam_yaw, supersample, cull)
    hits = _hits(world, town, cam_xy, rays, t_ground, boxes, num_static, grid)
    colour = _shade(weather_row, cam_xy, rays, hits, boxes)
    rain = weather_lib.param(weather_row, "rain")
    if cull and supersample == 1:
        # Rain and the conversion to bytes pixel by pixel in strip order, then one
        # reordering of the bytes (the same frame: the same operations on each pixel).
        rows, cols = (x[None] for x in _strip_pixels())
        return jnp.transpose(_unstrip(_to_bytes(_rain(colour, rain, step, rows, cols)), 1), (1, 2, 0))
    h, wd = OUT_H * supersample, OUT_W * supersample
    colour = _unstrip(colour, supersample) if cull else colour.reshape(3, h, wd)
    if supersample > 1:
        colour = colour.reshape(3, OUT_H, supersample, OUT_W, supersample).mean((2, 4))
    return jnp.transpose(_to_bytes(_rain(colour, rain, step)), (1, 2, 0))


def _to_bytes(colour):
    return (jnp.clip(colour, 0.0, 1.0) * 255 + 0.5).astype(jnp.uint8)


@functools.cache
def _strip_pixels():
    """(row, column) int32 [88 * 200] of each output pixel, in strip order (`_strips`)."""
    rows, cols = np.meshgrid(np.arange(OUT_H), np.arange(OUT_W), indexing="ij")
    return tuple(_strips(x.reshape(-1), 1).astype(np.int32) for x in (rows, cols))


def classes(world, town, cam_xy, cam_yaw, boxes, num_static=K_STATIC, cull=True):
    """The class map int32 [88, 200] of the frame `render` draws: CLASSES indices, per pixel.

    Each pixel's class is that of what render's ray through it meets first
    (a box's kind, the ground's class, or the sky), from the same `_hits`.
    Arguments as for `render` (one ray per pixel, as render's supersample=1).
    """
    rays, t_ground, grid = _camera_grid(cam_yaw, 1, cull)
    hits = _hits(world, town, cam_xy, rays, t_ground, boxes, num_static, grid)
    hit_box, _, sky = _nearest(hits)
    box_class = jnp.asarray(_BOX_CLASS)[jnp.take(boxes.kind, hits.box)]
    cls = jnp.where(hit_box, box_class, jnp.asarray(GROUND_CLASS)[hits.ground])
    cls = jnp.where(sky, CLASS_SKY, cls)
    return _unstrip(cls, 1) if cull else cls.reshape(OUT_H, OUT_W)


def _camera_grid(cam_yaw, supersample, cull):
    """(world rays, their ground distances, `_hits`'s grid) of the camera's pixels.

    cull: in strip order, traced strip by strip; else row by row, every ray against every box.
    """
    rays = _world_rays(cam_yaw, supersample, strips=cull)
    t_ground = _ground_distance(supersample, strips=cull)
    return rays, t_ground, (cam_yaw, supersample) if cull else None


def render_camera(world, town, weather_row, cam_xy, cam_yaw, boxes, rows, cols, num_static=K_STATIC):
    """Pixels of the full 800 x 600 camera: uint8 [len(rows), len(cols), 3].

    rows, cols: NumPy integer pixel indices of the 800 x 600 image (static
    under jit; close over them), each pixel's ray through its centre. The same
    scene and shading as `render`, one ray per pixel, without the rain streaks
    and sensor noise, which `render` draws on the 88 x 200 grid. Arguments as
    for `render`.
    """
    v, u = np.meshgrid(np.asarray(rows, np.float64) + 0.5, np.asarray(cols, np.float64) + 0.5, indexing="ij")
    rays_car = image_rays(u, v).reshape(-1, 3)
    c, s = jnp.cos(cam_yaw), jnp.sin(cam_yaw)
    dx = rays_car[:, 0] * c - rays_car[:, 1] * s
    dy = rays_car[:, 0] * s + rays_car[:, 1] * c
    up = rays_car[:, 2]
    t_ground = np.where(up < -1e-6, CAMERA_UP / -np.minimum(up, -1e-6), _FAR).astype(np.float32)
    rays = (dx, dy, jnp.asarray(up))
    hits = _hits(world, town, cam_xy, rays, t_ground, boxes, num_static)
    colour = _shade(weather_row, cam_xy, rays, hits, boxes)
    colour = colour.reshape(3, len(rows), len(cols))
    return jnp.transpose((jnp.clip(colour, 0.0, 1.0) * 255 + 0.5).astype(jnp.uint8), (1, 2, 0))


class _Hits(NamedTuple):
    """What each of P rays from the camera meets: the nearest box, and the ground plane.

    t_box:    float32 [P]  distance to the nearest box (m), _FAR if none
    box:      int32   [P]  that box's index in the traced boxes
    axis:     int32   [P]  its face: 0 or 1 (a side, across the box's own x or y), 2 (the top)
    t_ground: float32 [P]  distance to the ground plane (m), _FAR for rays above it
    gx, gy:   float32 [P]  where the ray meets the ground (m; at most 5 km away)
    ground:   int32   [P]  the ground class there (world.GRASS ...)
    i, j:     int32   [P]  the ground map texel there (row, column)
    """

    t_box: jax.Array
    box: jax.Array
    axis: jax.Array
    t_ground: jax.Array
    gx: jax.Array
    gy: jax.Array
    ground: jax.Array
    i: jax.Array
    j: jax.Array


def _hits(world, town, cam_xy, rays, t_ground, boxes, num_static, grid=None):
    """The _Hits of world rays (dx, dy, dz) [P] from the camera at cam_xy; t_ground [P] as in _Hits.

    grid: (cam_yaw, supersample) where the rays are `_world_rays(cam_yaw, supersample,
    strips=True)`, which are traced strip by strip (`_trace_strips`, the same hits, in strip
    order); None traces every ray against every box.
    """
    dx, dy, dz = rays
    origin = (cam_xy[0], cam_xy[1], jnp.float32(CAMERA_UP))
    num_aligned = min(num_static, boxes.count)
    if grid is None:
        t_box, idx, axis = _trace((dx, dy, dz), origin, boxes, num_aligned)
    else:
        t_box, idx, axis = _trace_strips((dx, dy, dz), origin, boxes, num_aligned, *grid)
    t_ground = jnp.asarray(t_ground)
    tg = jnp.minimum(t_ground, 5e3)  # keeps far texel indices inside int32
    gx, gy = cam_xy[0] + tg * dx, cam_xy[1] + tg * dy
    texel, i, j = ground_lookup(world, town, gx, gy)
    ground = (texel & 15).astype(jnp.int32)
    return _Hits(t_box, idx, axis, t_ground, gx, gy, ground, i, j)


def _nearest(hits):
    """Which hit each ray shows: (box nearer than the ground [P], its distance t [P], sky [P])."""
    hit_box = hits.t_box < hits.t_ground
    t = jnp.minimum(hits.t_box, hits.t_ground)
    return hit_box, t, t >= _FAR


def _shade(weather_row, cam_xy, rays, hits, boxes):
    """Colour float [3, P] of world rays (dx, dy, dz) [P] from the camera at cam_xy, before rain.

    hits: their _Hits among `boxes` and the ground.
    """
    dx, dy, dz = rays
    t_box, idx, axis = hits.t_box, hits.box, hits.axis
    w = weather_row
    light, ambient = _col(weather_lib.param(w, "light")), weather_lib.param(w, "ambient")
    sun = weather_lib.param(w, "sun_dir")
    wet = weather_lib.param(w, "wetness")

    # Ground.
    cls, i, j, gx, gy = hits.ground, hits.i, hits.j, hits.gx, hits.gy
    ground = _ground_colour(cls, i, j, gx, gy) * light * (ambient + (1 - ambient) * jnp.maximum(sun[2], 0))
    paved = (
        (cls == world_lib.ROAD)
        | (cls == world_lib.MARKING)
        | (cls == world_lib.SIDEWALK)
        | (cls == world_lib.CURB)
    )
    puddle = jnp.clip((_hash(i // 15, j // 15, 3) - 0.2) * 2.0, 0.0, 1.0)
    fresnel = (0.15 + 0.85 * (1 - jnp.abs(dz)) ** 5) * wet * (0.4 + 0.6 * puddle) * paved
    ground = ground * (1 - 0.4 * wet * paved) + fresnel * _sky(w, dx, dy, -dz) * 0.8

    # Boxes: the hit box of each pixel.
    box = _per_pixel(boxes, idx)
    cb, sb = box.cos_yaw, box.sin_yaw
    hx, hy = cam_xy[0] + t_box * dx - box.centre_x, cam_xy[1] + t_box * dy - box.centre_y
    local_x, local_y = cb * hx + sb * hy, -sb * hx + cb * hy
    z = CAMERA_UP + t_box * dz
    ldx, ldy = cb * dx + sb * dy, -sb * dx + cb * dy
    facing = -jnp.sign(jnp.where(axis == 0, ldx, ldy))
    # The face normal (cb, sb, 0) or (-sb, cb, 0) turned to the camera, or (0, 0, 1) on top.
    side_dot_sun = jnp.where(axis == 0, cb * sun[0] + sb * sun[1], -sb * sun[0] + cb * sun[1])
    normal_dot_sun = jnp.where(axis == 2, sun[2], facing * side_dot_sun)
    lit = ambient + (1 - ambient) * jnp.maximum(normal_dot_sun, 0)
    sky_d = _sky(w, dx, dy, dz)
    boxc = _box_colour(box, axis, local_x, local_y, z, sky_d) * light * lit

    hit_box, t, sky = _nearest(hits)
    colour = jnp.where(hit_box, boxc, ground)
    haze = 1 - jnp.exp(-t / weather_lib.param(w, "haze_distance"))
    colour = colour * (1 - haze) + _col(weather_lib.param(w, "haze")) * haze
    colour = jnp.where(sky, sky_d, colour)
    grey = colour.mean(0)
    return colour + 0.3 * weather_lib.param(w, "clouds") * (grey - colour)


class _PixelBox(NamedTuple):
    """The fields of its hit box that shading reads, per pixel: each [P], colour [3, P]."""

    centre_x: jax.Array
    centre_y: jax.Array
    cos_yaw: jax.Array
    sin_yaw: jax.Array
    z1: jax.Array
    kind: jax.Array
    variant: jax.Array
    colour: jax.Array


def _per_pixel(boxes, idx):
    """The box of each pixel, boxes world.Boxes [K] gathered at idx [P]: a _PixelBox.

    Only the fields shading reads travel, in one gather of a [10, K] float32 table; the
    yaw's cosine and sine are taken per box, before the gather (the same values).
    """
    per_box = [
        boxes.centre[:, 0],
        boxes.centre[:, 1],
        jnp.cos(boxes.yaw),
        jnp.sin(boxes.yaw),
        boxes.z1,
        boxes.kind.astype(jnp.float32),
        boxes.variant.astype(jnp.float32),
    ]
    table = jnp.take(jnp.concatenate([jnp.stack(per_box), boxes.colour.T.astype(jnp.float32)]), idx, axis=1)
    centre_x, centre_y, cos_yaw, sin_yaw, z1, kind, variant = table[: len(per_box)]
    return _PixelBox(
        centre_x, centre_y, cos_yaw, sin_yaw, z1,
        kind.astype(boxes.kind.dtype), variant.astype(boxes.variant.dtype), colour=table[len(per_box) :],
    )  # fmt: skip


def _rain(colour, rain, step, r=None, c=None):
    """Falling streaks (6 rows long, moving 9 rows a step) and sensor noise, scaled by rain.

    colour: [3, 88, 200]; or [3, P] with r and c [1, P], each pixel's output row and column.
    """
    if r is None:
        r, c = jnp.arange(OUT_H)[:, None], jnp.arange(OUT_W)[None, :]
    streak = _hash(c, (r + 9 * step) // 6, 11) < 0.07 * rain
    noise = (_hash(r, c, step + 101) - 0.5) * 0.08 * rain
    return colour + (0.22 * streak + noise)


def ground_classes(world, town, cam_xy, cam_yaw, supersample=1):
    """Ground class per pixel int32 [88 s, 200 s], -1 for sky: for checking the geometry."""
    dx, dy, _ = _world_rays(cam_yaw, supersample)
    t = jnp.asarray(_ground_distance(supersample))
    tg = jnp.minimum(t, 5e3)
    texel, _, _ = ground_lookup(world, town, cam_xy[0] + tg * dx, cam_xy[1] + tg * dy)
    cls = jnp.where(t < _FAR, (texel & 15).astype(jnp.int32), -1)
    return cls.reshape(OUT_H * supersample, OUT_W * supersample)
