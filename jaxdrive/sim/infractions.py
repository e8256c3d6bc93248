"""What the CoRL2017 benchmark counts against a car: collisions, off-road and opposite lane.

Collisions are exact 2-D overlap tests of the car's footprint (an oriented
box) with vehicles (oriented boxes, separating axes), pedestrians (circles)
and static objects (buildings, poles, tree trunks: axis-aligned boxes). The
off-road and opposite-lane shares are the fractions of FOOTPRINT sample points
of the car that lie off the road surface, or on a lane whose direction is
opposed to the car's heading, read from the town's ground map.
"""

import jax.numpy as jnp
import numpy as np

from jaxdrive.sim import dynamics, render
from jaxdrive.sim import world as world_lib

# 4 x 3 sample points over the car's footprint (m, car frame: forward, left).
FOOTPRINT = np.array([(a, b) for a in (-1.8, -0.6, 0.6, 1.8) for b in (-0.8, 0.0, 0.8)], np.float32)
# A share above this counts as a step (and, on its rising edge, an event) off
# road / in the opposite lane, as CARLA's benchmark thresholds its per-frame shares.
INFRACTION_SHARE = 0.3
CAR_HALF = (dynamics.LENGTH / 2, dynamics.WIDTH / 2)
PEDESTRIAN_RADIUS = 0.3
CAR_HEIGHT = 1.5  # m: static boxes starting higher (tree crowns) cannot be hit


def _axes(yaw):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c, s], -1), jnp.stack([-s, c], -1)


def boxes_overlap(c1, h1, yaw1, c2, h2, yaw2):
    """Do oriented rectangles overlap? centres [..., 2], half sizes [..., 2], yaws [...]."""
    a1, b1 = _axes(yaw1)
    a2, b2 = _axes(yaw2)
    d = c2 - c1
    separated = jnp.zeros(d.shape[:-1], bool)
    for n in (a1, b1, a2, b2):
        r1 = h1[..., 0] * jnp.abs((a1 * n).sum(-1)) + h1[..., 1] * jnp.abs((b1 * n).sum(-1))
        r2 = h2[..., 0] * jnp.abs((a2 * n).sum(-1)) + h2[..., 1] * jnp.abs((b2 * n).sum(-1))
        separated |= jnp.abs((d * n).sum(-1)) > r1 + r2
    return ~separated


def circle_hits_box(p, radius, centre, half, yaw):
    """Does a circle at p [..., 2] touch the oriented rectangle (centre, half [2], yaw)?"""
    a, b = _axes(yaw)
    rel = p - centre
    local = jnp.stack([(rel * a).sum(-1), (rel * b).sum(-1)], -1)
    nearest = jnp.clip(local, -jnp.asarray(half), jnp.asarray(half))
    return jnp.linalg.norm(local - nearest, axis=-1) < radius


def collisions(
    position,
    heading,
    vehicle_xy,
    vehicle_yaw,
    vehicle_active,
    pedestrian_xy,
    pedestrian_active,
    static_boxes,
):
    """(vehicle, pedestrian, other) bools: does the car touch any of them now?

    static_boxes: world.Boxes [NB] of the car's town (axis-aligned).
    """
    half = jnp.asarray(CAR_HALF, jnp.float32)
    veh = boxes_overlap(position, half, heading, vehicle_xy, half, vehicle_yaw) & vehicle_active
    ped = circle_hits_box(pedestrian_xy, PEDESTRIAN_RADIUS, position, half, heading) & pedestrian_active
    solid = static_boxes.z0 < CAR_HEIGHT
    other = boxes_overlap(position, half, heading, static_boxes.centre, static_boxes.half, 0.0) & solid
    return veh.any(), ped.any(), other.any()


def lane_shares(world, town, position, heading):
    """(off-road share, opposite-lane share) in [0, 1] of the car's footprint."""
    c, s = jnp.cos(heading), jnp.sin(heading)
    fp = jnp.asarray(FOOTPRINT)
    px = position[0] + c * fp[:, 0] - s * fp[:, 1]
    py = position[1] + s * fp[:, 0] + c * fp[:, 1]
    texel, _, _ = render.ground_lookup(world, town, px, py)
    cls = texel & 15
    on_road = (cls == world_lib.ROAD) | (cls == world_lib.MARKING)
    lane = (texel >> 4).astype(jnp.int32)  # 0: no lane; 1..4: E, N, W, S
    lane_dir = jnp.asarray(np.array([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1]], np.float32))[lane]
    opposite = (lane > 0) & (lane_dir @ jnp.stack([c, s]) < -0.3)
    return 1.0 - on_road.mean(), opposite.mean()
