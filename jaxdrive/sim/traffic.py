"""Other road users: vehicles that follow lanes, pedestrians on sidewalks that sometimes cross.

Their paths are drawn once per scenario (numpy, from a seed): a vehicle's path
is a random walk over lanes (turning at intersections as it pleases), a
pedestrian's a random walk over the sidewalk corners of the town, crossing a
road at a zebra crossing now and then. In the simulator each one only moves
along its path (arc length s, metres) at its own speed, so the traffic step is
a handful of vectorised distance tests:

- a vehicle slows down and stops for whatever is in its lane ahead (vehicles
  keep CAR_GAP m, pedestrians PEDESTRIAN_GAP m); where two vehicles' paths
  conflict (crossing at an intersection), the one farther from the conflict
  yields (see `gaps`);
- a pedestrian waits while a vehicle is right in front of it, unless it is a
  crossing pedestrian (NoCrash's scenarios): those walk paths that cross roads
  at zebra crossings and between them (`pedestrian_paths`' mid-block crossings)
  and wait for nothing but a car's body in their way; since they never wait
  for traffic, where they will be is known (`crossing_gap`, which the expert
  reads to stop before them).
"""

import jax.numpy as jnp
import numpy as np

from jaxdrive.sim import dynamics, infractions
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import town as town_lib

VEHICLE_SPEED = 15.0 / 3.6  # m/s
VEHICLE_PATH = 1500  # waypoints (1 m apart) per vehicle path
PEDESTRIAN_PATH = 600
SIDEWALK_LINE = 5.5  # m from a road's centre line, where pedestrians walk
CROSS_PROBABILITY = 0.3
# Lookahead along a vehicle's path (m from its centre) tested for obstacles.
LOOKAHEAD = np.arange(2.5, 14.0, 1.5, dtype=np.float32)
IN_LANE = 1.8  # m: a pedestrian this close (less 0.2 m) to a lookahead point is in the lane
CONFLICT = 2.2  # m: two vehicles' paths closer than this conflict
CAR_GAP, PEDESTRIAN_GAP = 7.0, 4.5  # m, centre to centre, at which a vehicle stops
SLOW_DOWN = 6.0  # m over which it slows down before that
VEHICLE_SPACING = 10.0  # m between vehicles' starting points
# Seconds ahead over which a crossing pedestrian's path is read (`crossing_gap`), and their step.
CROSSING_HORIZON, CROSSING_STEP = 8.0, 0.5
# m from the car's lookahead points at which `crossing_gap` counts a pedestrian: wider than
# IN_LANE, as wide as the front corner of a turning car sweeps outside its lane's centre.
CROSSING_RADIUS = 2.0
STEP_AHEAD = 1.2  # m along its path: where a pedestrian looks for a car in its way
# m: where pedestrians keep clear (NoCrash's scenarios), how much farther from a car's front and
# back than its body: the collision's pedestrian radius (infractions.PEDESTRIAN_RADIUS, 0.3 m)
# and a margin, so one passing a stopped car's bumper never touches it. CoRL2017's pedestrians
# keep the body's length (0), as its tables were driven.
BODY_CLEARANCE = 0.4
CAR_HALF_LENGTH, CAR_HALF_WIDTH = infractions.CAR_HALF
# m from a car's axis: a pedestrian's centre this close is in its way (the collision's reach).
BODY_ACROSS = CAR_HALF_WIDTH + infractions.PEDESTRIAN_RADIUS
CORRIDOR_ACROSS = BODY_ACROSS + 0.2  # m: a pedestrian ahead of the car this close to its axis is in its way


# --- paths (numpy, once per scenario) -------------------------------------------


def vehicle_paths(town, rng, count, avoid, length=VEHICLE_PATH, spacing=VEHICLE_SPACING):
    """float32 [count, length, 2]: lane-centre paths of `count` vehicles.

    Starting points keep 12 m from the points in `avoid` [M, 2] (the ego car's
    start and first metres) and `spacing` m from each other.
    """
    lanes = town.directed_edges()
    avoid = [np.asarray(a, np.float64) for a in avoid]
    paths, starts = [], []
    tries = 0
    while len(paths) < count:
        tries += 1
        if tries > 1000 * (count + 1):
            raise ValueError(f"{town.name}: no room for {count} vehicles")
        lane = lanes[rng.integers(len(lanes))]
        # Clear of intersections and zebra crossings, whole body included.
        s0 = rng.uniform(town_lib.PASSAGE + 4.0, town.length(*lane) - town_lib.PASSAGE - 4.0)
        p = route_lib.lane_point(town, lane, s0)
        to_avoid = min((np.linalg.norm(p - q) for q in avoid), default=np.inf)
        to_others = min((np.linalg.norm(p - q) for q in starts), default=np.inf)
        if to_avoid < 12.0 or to_others < spacing:
            continue
        walk = route_lib.random_lanes(
            town, rng, lane, 1.5 * length * route_lib.SPACING + 50, start_s=s0
        )
        r = route_lib.build(town, walk, s0, town.length(*walk[-1]) - town_lib.PASSAGE)
        paths.append(r.xy[:length])
        starts.append(p)
    return np.stack(paths) if paths else np.zeros((0, length, 2), np.float32)


def _corner(town, n, sx, sy):
    return town.nodes[n] + SIDEWALK_LINE * np.array([sx, sy], np.float64)


def _walk_options(town, n, sx, sy):
    """From corner (n, sx, sy): the walks along a road to the next node and the corners around n.

    Each option is (node, sx, sy, is_crossing), the corner it ends at.
    """
    along, around = [], []
    for axis, sign in ((0, sx), (1, sy)):
        code = (0 if sign > 0 else 2) if axis == 0 else (1 if sign > 0 else 3)
        m = town.neighbour[n, code]
        if m >= 0:  # walk along this road's sidewalk to the next node
            along.append((int(m), -sx if axis == 0 else sx, sy if axis == 0 else -sy, False))
        # to the next corner around this node: a crossing if the road exists
        around.append((n, sx if axis == 0 else -sx, -sy if axis == 0 else sy, m >= 0))
    return along, around


def _midblock_crossing(town, rng, start, n, choice):
    """Points [a, b] of a crossing between nodes n and choice's node, and the corner it then ends at.

    The pedestrian walks along the sidewalk to a point clear of both nodes'
    junctions, crosses the road straight, and walks on along the other sidewalk.
    """
    m, sx, sy, _ = choice
    axis = 0 if town.nodes[m][0] != town.nodes[n][0] else 1
    length = np.linalg.norm(town.nodes[m] - town.nodes[n])
    end = _corner(town, m, sx, sy)
    a = start + rng.uniform(town_lib.PASSAGE + 2, length - town_lib.PASSAGE - 2) / length * (end - start)
    b = a.copy()
    b[1 - axis] = 2 * town.nodes[n][1 - axis] - a[1 - axis]  # the other side of the road
    corner = (m, sx, -sy) if axis == 0 else (m, -sx, sy)
    return [a, b], corner


def pedestrian_paths(
    town, rng, count, length=PEDESTRIAN_PATH, cross_probability=CROSS_PROBABILITY, midblock_probability=0.0
):
    """float32 [count, length, 2]: sidewalk paths, 1 m apart, some crossing roads.

    At each node a pedestrian crosses a road at its zebra crossing with
    `cross_probability`; on each walk along a road it crosses between the
    nodes with `midblock_probability` (0: never, as in the CoRL2017 scenarios).
    """
    paths = []
    for _ in range(count):
        n = int(rng.integers(len(town.nodes)))
        sx, sy = rng.choice((-1, 1)), rng.choice((-1, 1))
        points, prev = [_corner(town, n, sx, sy)], None
        total = 0.0
        while total < length + 5:
            along, around = _walk_options(town, n, sx, sy)
            options = [o for o in along + around if o[:3] != prev] or along + around
            crossings = [o for o in options if o[3]]
            if crossings and rng.random() < cross_probability:
                choice = crossings[rng.integers(len(crossings))]
            else:
                walks = [o for o in options if not o[3]] or options
                choice = walks[rng.integers(len(walks))]
            prev = (n, sx, sy)
            via = []
            if choice[0] != n and midblock_probability > 0 and rng.random() < midblock_probability:
                via, corner = _midblock_crossing(town, rng, points[-1], n, choice)
                choice = (*corner, True)
            n, sx, sy = choice[0], choice[1], choice[2]
            for q in [*via, _corner(town, n, sx, sy)]:
                total += np.linalg.norm(q - points[-1])
                points.append(q)
        pts = np.array(points)
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        at = np.arange(length) * route_lib.SPACING
        paths.append(np.stack([np.interp(at, cum, pts[:, 0]), np.interp(at, cum, pts[:, 1])], -1))
    return np.stack(paths).astype(np.float32) if paths else np.zeros((0, length, 2), np.float32)


# --- the traffic step (jnp) ------------------------------------------------------


def path_pose(path, s):
    """Pose on a 1 m-spaced path [..., R, 2] at arc length s [...] (m): (xy [..., 2], yaw [...])."""
    r = path.shape[-2]
    i = jnp.clip(jnp.floor(s / route_lib.SPACING).astype(jnp.int32), 0, r - 2)
    f = jnp.clip(s / route_lib.SPACING - i, 0.0, 1.0)[..., None]
    a = jnp.take_along_axis(path, i[..., None, None].repeat(2, -1), axis=-2)[..., 0, :]
    b = jnp.take_along_axis(path, (i + 1)[..., None, None].repeat(2, -1), axis=-2)[..., 0, :]
    step = b - a
    yaw = jnp.arctan2(step[..., 1], step[..., 0])
    return a + f * step, yaw


def lookahead_points(path, s):
    """Points LOOKAHEAD m ahead along paths [A, R, 2] from arc lengths s [A]: [A, K, 2]."""
    ahead = s[:, None] + jnp.asarray(LOOKAHEAD)[None, :]
    xy, _ = path_pose(
        jnp.broadcast_to(path[:, None], (path.shape[0], ahead.shape[1], *path.shape[1:])), ahead
    )
    return xy


def _squared_distances(p, q):
    """[N, M] squared distances between points p [N, 2] and q [M, 2].

    Per coordinate on 2-D arrays: XLA runs this well vectorised under vmap,
    unlike a broadcast over a trailing axis of 2 or a matrix product with K = 2.
    """
    dx = p[:, 0:1] - q[None, :, 0]
    dy = p[:, 1:2] - q[None, :, 1]
    return dx * dx + dy * dy


def _rings(yields):
    """bool [A, A]: i and j wait, through a chain of vehicles each yielding to the next, for
    each other (a ring of yields); yields [A, A] is i yields to j."""
    reach = yields
    for _ in range(max(1, int(np.ceil(np.log2(max(yields.shape[0], 2)))))):
        reach = reach | ((reach.astype(jnp.float32) @ reach.astype(jnp.float32)) > 0)
    return reach & reach.T


def gaps(look, agent_xy, agent_active, pedestrian_xy, pedestrian_active, break_rings=False):
    """Distance ahead (m) to the nearest vehicle and pedestrian each vehicle must stop for.

    look [A, K, 2]: each vehicle's lookahead points; agent_xy [A, 2], agent_active [A]
    (index 0 the ego car); pedestrians [P, 2], [P].
    Returns (vehicle_gap [A], pedestrian_gap [A]), inf where the way is clear.

    Two vehicles conflict where their paths (the body now, then the lookahead)
    come within CONFLICT m of each other; the one farther from the conflict
    yields (ties: the higher index). A leader's body is 0 m from the conflict
    with its follower's lookahead, so followers keep behind leaders, and at a
    crossing whoever is nearer goes first: the rule is asymmetric, so two
    vehicles never wait for each other. Three or more can, each yielding to
    the next in a ring at a junction; with break_rings (NoCrash's scenarios)
    the lowest-indexed vehicle of a ring goes where no body of the ring lies
    on its path (it waited for their lookahead, not for them), and the ring
    opens. Without it the yields are as above (CoRL2017's tables).
    """
    a = agent_xy.shape[0]
    ahead = look[:, 0] - agent_xy
    ahead = ahead / jnp.maximum(jnp.linalg.norm(ahead, axis=-1, keepdims=True), 1e-6)
    rear = agent_xy - 2.0 * ahead
    points = jnp.concatenate([rear[:, None], agent_xy[:, None], look], 1)  # [A, K + 2, 2]
    offsets = jnp.concatenate([jnp.zeros(2), jnp.asarray(LOOKAHEAD)])
    flat = points.reshape(-1, 2)
    d2 = _squared_distances(flat, flat)
    kp = points.shape[1]
    near = (d2.reshape(a, kp, a, kp) < CONFLICT**2).any(3)  # [i, ki, j]: ki near j's path
    pair = agent_active[:, None] & agent_active[None, :] & ~jnp.eye(a, dtype=bool)
    first = jnp.where(near, offsets[None, :, None], jnp.inf).min(1)  # [i, j] (m along i's path)
    first = jnp.where(pair, first, jnp.inf)
    index = jnp.arange(a)
    farther = (first > first.T) | ((first == first.T) & (index[None, :] < index[:, None]))
    yields = jnp.isfinite(first) & farther
    # Where the bodies (rear and centre) of the others lie on each vehicle's path.
    on_body = (d2.reshape(a, kp, a, kp)[..., :2] < CONFLICT**2).any((1, 3)) & pair  # [i, j]
    ring = _rings(yields)
    lowest = jnp.where(ring | jnp.eye(a, dtype=bool), index[None, :], a).min(1) == index
    free = ~(ring & yields & on_body).any(1)
    release = break_rings & lowest & free  # [i]: goes, ignoring its ring (a row of False if none)
    yields = yields & ~(release[:, None] & ring)
    vehicle_gap = jnp.where(yields, first, jnp.inf).min(1)
    if pedestrian_xy.shape[0] == 0:
        return vehicle_gap, jnp.full(a, jnp.inf)
    lookahead = jnp.asarray(LOOKAHEAD)
    dp2 = _squared_distances(look.reshape(-1, 2), pedestrian_xy).reshape(a, look.shape[1], -1)
    ped = (dp2 < (IN_LANE - 0.2) ** 2) & pedestrian_active[None, None, :]
    pedestrian_gap = jnp.where(ped, lookahead[None, :, None], jnp.inf).min((1, 2))
    return vehicle_gap, pedestrian_gap


def speed_factor(vehicle_gap, pedestrian_gap):
    """Share of the cruise speed [0, 1] a vehicle may drive at, given its gaps (m)."""
    car = jnp.clip((vehicle_gap - CAR_GAP) / SLOW_DOWN, 0.0, 1.0)
    ped = jnp.clip((pedestrian_gap - PEDESTRIAN_GAP) / SLOW_DOWN, 0.0, 1.0)
    return jnp.minimum(car, ped)


def vehicles_step(path, s, speed, active, vehicle_gap, pedestrian_gap):
    """Advances the vehicles: (s [V], speed [V]) after one step.

    path [V, R, 2]; s, speed [V] (m, m/s); gaps from `gaps` (without the ego row).
    Vehicles speed up at 2.5 m/s^2 and slow down as hard as they need to.
    """
    target = VEHICLE_SPEED * speed_factor(vehicle_gap, pedestrian_gap)
    new_speed = jnp.minimum(target, speed + 2.5 * dynamics.DT)
    end = (path.shape[1] - 1) * route_lib.SPACING
    new_speed = jnp.where(active & (s < end), new_speed, 0.0)
    return jnp.minimum(s + new_speed * dynamics.DT, end), new_speed


def _next_step_in_body(xy_next, vehicle_pose, clearance=0.0):
    """(along [P, M], across [P, M], into_body [P, M]) of where pedestrians step next, per vehicle.

    xy_next [P, 2]; vehicle_pose [M, 3]. along and across are in the vehicle's
    frame (m); into_body: that place is in the vehicle's body, lengthened by
    `clearance` m at the front and the back (0: the bare body, so a pedestrian
    may brush past the bumper; BODY_CLEARANCE: clear of it).
    """
    rel = xy_next[:, None] - vehicle_pose[None, :, :2]  # [P, M, 2]
    c, sn = jnp.cos(vehicle_pose[:, 2]), jnp.sin(vehicle_pose[:, 2])
    along = rel[..., 0] * c + rel[..., 1] * sn
    across = jnp.abs(-rel[..., 0] * sn + rel[..., 1] * c)
    return along, across, (jnp.abs(along) < CAR_HALF_LENGTH + clearance) & (across < BODY_ACROSS)


def pedestrians_step(
    path, s, speed, active, vehicle_pose, vehicle_speed, vehicle_active, crossing=None, body_holds=None,
    clearance=0.0,
):
    """Advances the pedestrians: s [P] after one step (speed [P] m/s is their walking pace).

    vehicle_pose [M, 3] (x, y, yaw), vehicle_speed [M], vehicle_active [M]: every car.
    A pedestrian waits while where it steps next is in front of a moving vehicle
    (within 2 s of its travel), or would be into a vehicle's body. It walks on in
    front of a car that has stopped (for it), or the two would wait forever.
    crossing [P] (None: no one): pedestrians who never wait for a moving
    vehicle, only for a vehicle's body in their way. body_holds [M] (None:
    all): the vehicles whose body is in a pedestrian's way; a pedestrian walks
    on through the others (NoCrash's scenarios: only the driven car's, so no
    pedestrian and stopped vehicle wait for each other for good). clearance (m,
    `_next_step_in_body`): how far beyond a body's front and back they keep.
    """
    if path.shape[0] == 0:
        return s
    xy_next, _ = path_pose(path, s + STEP_AHEAD)
    along, across, into_body = _next_step_in_body(xy_next, vehicle_pose, clearance)
    # In front of a moving car, within the distance it covers in 2 s (plus its half length).
    reach = CAR_HALF_LENGTH + 2.0 * vehicle_speed[None] + 1.0
    near_moving = (along > -2.5) & (along < reach) & (across < 2.2) & (vehicle_speed > 0.5)[None]
    holds = vehicle_active if body_holds is None else vehicle_active & body_holds
    into = (into_body & holds[None]).any(1)
    near = (near_moving & vehicle_active[None]).any(1)
    blocked = into | (near if crossing is None else near & ~crossing)
    end = (path.shape[1] - 1) * route_lib.SPACING
    moving = active & ~blocked
    return jnp.minimum(s + jnp.where(moving, speed, 0.0) * dynamics.DT, end)


def _points_on_paths(path, s):
    """Points at arc lengths s [P, T] (m) on 1 m-spaced paths [P, R, 2]: [P, T, 2]."""
    i = jnp.clip(jnp.floor(s / route_lib.SPACING).astype(jnp.int32), 0, path.shape[1] - 2)
    f = jnp.clip(s / route_lib.SPACING - i, 0.0, 1.0)[..., None]
    rows = jnp.arange(path.shape[0])[:, None]
    a, b = path[rows, i], path[rows, i + 1]
    return a + f * (b - a)


def crossing_gap(look, path, s, speed, crossing, car_pose, clearance=0.0):
    """Distance ahead (m) to where a crossing pedestrian will be, within CROSSING_HORIZON s; inf if none.

    look [K, 2]: the car's lookahead points (LOOKAHEAD m ahead); path [P, R, 2],
    s [P] (m), speed [P] (m/s): the pedestrians; crossing [P]: those to read
    (crossing pedestrians never wait for traffic, so they will be at
    s + speed t; a speed of 0 reads where one is now); car_pose [3]: the car
    (x, y, yaw). The gap is the first lookahead point that one of their places
    over the horizon comes within CROSSING_RADIUS m of. A pedestrian whose next step
    is into the car's body (with `clearance`, as pedestrians_step reads it) waits
    for the car, so where it is not in the car's way ahead (beside the car, or
    ahead of the front but off to the side, as at a front corner) it is left
    out: the car goes on and clears its way, or the two would wait for each
    other. One in the way ahead (in front of the body, within CORRIDOR_ACROSS of
    its axis) still stops the car.
    """
    if path.shape[0] == 0:
        return jnp.float32(jnp.inf)
    xy, _ = path_pose(path, s)
    xy_next, _ = path_pose(path, s + STEP_AHEAD)
    along, across, _ = _next_step_in_body(xy, car_pose[None])
    in_the_way = (along[:, 0] >= CAR_HALF_LENGTH) & (across[:, 0] < CORRIDOR_ACROSS)
    held = _next_step_in_body(xy_next, car_pose[None], clearance)[2][:, 0] & ~in_the_way
    times = jnp.asarray(np.arange(0.0, CROSSING_HORIZON + 1e-6, CROSSING_STEP, dtype=np.float32))
    future = _points_on_paths(path, s[:, None] + speed[:, None] * times[None])  # [P, T, 2]
    d2 = _squared_distances(look, future.reshape(-1, 2)).reshape(look.shape[0], -1, times.shape[0])
    near = (d2 < CROSSING_RADIUS**2) & (crossing & ~held)[None, :, None]
    return jnp.where(near, jnp.asarray(LOOKAHEAD)[:, None, None], jnp.inf).min()
