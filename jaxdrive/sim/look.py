"""Where the scene says a driver must look: a coarse map of the route ahead and its road users.

`look_map(state)` gives each cell of a LOOK_H x LOOK_W grid over the 88 x 200
frame (4 x 4 pixels a cell) one of `jaxdrive.look_codes`, from the simulator's state
alone (no rendering, so collection stays as fast):
  ROUTE_NEAR  ground the car is about to drive over: cells whose centre ray
              meets the ground within TRACK m (half the car's width) of the
              car's current route, less than FAR_FROM m ahead: a strip up the
              bottom middle of the frame that leans into a bend.
  ROUTE_FAR   the same, FAR_FROM to ROUTE_AHEAD m ahead: the look-ahead a
              pure-pursuit driver steers by, near the horizon; it bends into
              the turn at a junction.
  ROAD_USER   a vehicle or pedestrian within USER_RANGE m in front of the
              camera: the cells its projected 3-D box overlaps.
  ROUTE_AGENT the nearest road user on the route ahead (`route_agent`, the
              pointing game's target), drawn over the others.
With ground=True, cells that hold none of those and whose ground point lies
within GROUND_AHEAD m in front of the camera also get what the ground is there:
  SIDEWALK    sidewalk, kerb or parking lot (the class map's sidewalk class);
  MARKING     a lane marking: centre-line dashes, stop lines, zebra crossings.
These are what the paper says its straight head looks at (claim (d) of
docs/design.md); the look loss reads them only where asked
(config.attention_loss.straight_ground_share).
Occlusion is ignored: ground or a road user behind a building keeps its code.
The map is privileged ground truth. The collector stores it beside each frame
(`corl2017.write_file`'s `look`), and an optional training loss
(`losses.look_loss`, config.attention_loss.look_weight) pulls the attention
towards it; a model never sees it at test time.
"""

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import look_codes
from jaxdrive.look_codes import MARKING, NONE, ROAD_USER, ROUTE_AGENT, ROUTE_FAR, ROUTE_NEAR, SIDEWALK
from jaxdrive.sim import env, render
from jaxdrive.sim import town as town_lib
from jaxdrive.sim import world as world_lib

LOOK_H, LOOK_W = look_codes.SHAPE  # cells over the 88 x 200 frame
FAR_FROM, ROUTE_AHEAD = 8, 30  # m (waypoints, 1 m apart) of the route ahead
ON_ROUTE = town_lib.LANE_WIDTH / 2  # m from the route's lane centre: a road user on the route
TRACK = 1.0  # m either side of the route: the strip of the ROUTE cells, the car's width
USER_RANGE = 40.0  # m in front of the camera
# The road users' boxes as the renderer draws them (render.scene_boxes): half length, half width, height.
# What decides a map's contents: a collected folder records it (`sim_data`), so maps of two
# definitions never mix.
DEFINITION = "22x50 cells; route 0-8-30 m within 1.0 m; road users within 40 m"
GROUND_AHEAD = 30.0  # m in front of the camera: the ground codes of a map drawn with the ground
# The world's ground classes -> look codes: as the class map classes them (render.GROUND_CLASS).
_GROUND_CODE = np.select(
    [render.GROUND_CLASS == render.CLASS_SIDEWALK, render.GROUND_CLASS == render.CLASS_LANE_MARKING],
    [SIDEWALK, MARKING], NONE,
).astype(np.uint8)  # fmt: skip
VEHICLE_SIZE, PEDESTRIAN_SIZE = (2.3, 1.0, 1.55), (0.25, 0.3, 1.8)


def definition(ground=False):
    """What decides a map's contents (DEFINITION), with the ground codes when `ground`."""
    return DEFINITION + (f"; sidewalk and lane markings within {GROUND_AHEAD:g} m" if ground else "")


def route_agent(state):
    """The nearest road user on the route ahead, one-hot: (vehicle [V], pedestrian [P]) bool.

    All False when none is within ON_ROUTE m of the next ROUTE_AHEAD waypoints.
    """
    route_xy, _, waypoints, _ = env.current_route(state)
    index = jnp.minimum(state.route_index + jnp.arange(ROUTE_AHEAD), waypoints - 1)
    ahead = route_xy[index]  # [K, 2], 1 m apart
    vpose, ppose = env.traffic_poses(state)
    sc = state.scenario
    poses = jnp.concatenate([vpose[:, :2], ppose[:, :2]])
    active = jnp.concatenate([sc.vehicle_active, sc.pedestrian_active])
    d2 = ((poses[:, None] - ahead[None]) ** 2).sum(-1)  # [V + P, K]
    along = jnp.where(d2 < ON_ROUTE**2, jnp.arange(ROUTE_AHEAD)[None], ROUTE_AHEAD).min(-1)
    along = jnp.where(active, along, ROUTE_AHEAD)
    nearest = jnp.arange(len(active)) == jnp.argmin(along)
    nearest = nearest & (along < ROUTE_AHEAD)
    v = sc.vehicle_active.shape[0]
    return nearest[:v], nearest[v:]


def camera_frame(state, xyz):
    """World points xyz [..., 3] (z up from the ground) -> (forward, left, up) [..., 3] from the camera."""
    cam = render.camera_pose(state.position, state.heading)
    rel = xyz[..., :2] - cam
    c, s = jnp.cos(state.heading), jnp.sin(state.heading)
    forward = rel[..., 0] * c + rel[..., 1] * s
    left = -rel[..., 0] * s + rel[..., 1] * c
    return jnp.stack([forward, left, xyz[..., 2] - render.CAMERA_UP], -1)


def project(points):
    """Camera-frame points (forward, left, up) [..., 3] -> ((x, y) [..., 2] in frame units, depth [...]).

    The camera's pinhole model, the inverse of `render.image_rays`: x to the
    right and y down, in [0, 1] over the 88 x 200 frame; depth along the
    optical axis (m), in front of the camera when > 0.
    """
    forward, left, up = points[..., 0], points[..., 1], points[..., 2]
    cp, sp = np.cos(render.PITCH), np.sin(render.PITCH)
    depth = forward * cp - up * sp
    safe = jnp.where(depth > 1e-3, depth, 1e-3)
    u = render.IMAGE_W / 2 + render.FOCAL * (-left / safe)
    v = render.IMAGE_H / 2 + render.FOCAL * ((-forward * sp - up * cp) / safe)
    x = u / render.IMAGE_W
    y = (v - render.CROP_TOP) / (render.CROP_BOTTOM - render.CROP_TOP)
    return jnp.stack([x, y], -1), depth


def _cell_rays():
    """Unit rays float32 [LOOK_H, LOOK_W, 3] (forward, left, up) through the cells' centres."""
    rows = (np.arange(LOOK_H) + 0.5) * render.OUT_H / LOOK_H - 0.5
    cols = (np.arange(LOOK_W) + 0.5) * render.OUT_W / LOOK_W - 0.5
    u, v = render.pixel_to_image(rows[:, None], cols[None, :])
    return render.image_rays(u, v)


def _cell_ground():
    """float32 [LOOK_H, LOOK_W, 2]: where each cell's centre ray meets the ground, (forward, left)
    m from the camera; 1e6 for a ray above the horizon."""
    rays = _cell_rays()
    up = rays[..., 2]
    t = np.where(up < 0, render.CAMERA_UP / np.maximum(-up, 1e-9), np.inf)
    ground = np.stack([t * rays[..., 0], t * rays[..., 1]], -1)  # [H, W, 2] from the camera
    return np.where(np.isfinite(ground), ground, 1e6).astype(np.float32)


def _route_cells(state):
    """int32 [LOOK_H, LOOK_W]: the index of the route waypoint (0 = the car's, 1 m apart) nearest
    each cell's ground point, ROUTE_AHEAD where none of the next ROUTE_AHEAD is within TRACK m."""
    ground = _cell_ground()
    route_xy, _, waypoints, _ = env.current_route(state)
    index = jnp.minimum(state.route_index + jnp.arange(ROUTE_AHEAD), waypoints - 1)
    ahead = camera_frame(state, jnp.pad(route_xy[index], ((0, 0), (0, 1))))[:, :2]  # [K, 2]
    d2 = ((ground[:, :, None] - ahead[None, None]) ** 2).sum(-1)  # [H, W, K]
    return jnp.where(d2.min(-1) < TRACK**2, jnp.argmin(d2, -1), ROUTE_AHEAD)


def _ground_cells(state):
    """uint8 [LOOK_H, LOOK_W]: SIDEWALK, MARKING or NONE, what the town's ground is at each cell's
    ground point within GROUND_AHEAD m in front of the camera (NONE beyond, and for other ground)."""
    ground = _cell_ground()
    cam = render.camera_pose(state.position, state.heading)
    c, s = jnp.cos(state.heading), jnp.sin(state.heading)
    gx = cam[0] + ground[..., 0] * c - ground[..., 1] * s
    gy = cam[1] + ground[..., 0] * s + ground[..., 1] * c
    texel, _, _ = render.ground_lookup(world_lib.stacked_world(), state.scenario.town, gx, gy)
    code = jnp.asarray(_GROUND_CODE)[texel & 15]
    return jnp.where(ground[..., 0] < GROUND_AHEAD, code, jnp.uint8(NONE))


def _corners(pose, size):
    """The 8 corners [N, 8, 3] of boxes at pose (x, y, yaw) [N, 3] with (half length, half width, height)."""
    hl, hw, h = size
    local = np.array(
        [(sx * hl, sy * hw, z) for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, h)], np.float32
    )
    c, s = jnp.cos(pose[:, 2])[:, None], jnp.sin(pose[:, 2])[:, None]
    x = pose[:, None, 0] + c * local[None, :, 0] - s * local[None, :, 1]
    y = pose[:, None, 1] + s * local[None, :, 0] + c * local[None, :, 1]
    return jnp.stack([x, y, jnp.broadcast_to(local[None, :, 2], x.shape)], -1)


def _user_cells(state, corners, active):
    """bool [N, LOOK_H, LOOK_W]: the cells each road user's projected box overlaps."""
    points = camera_frame(state, corners)  # [N, 8, 3]
    xy, depth = project(points)
    visible = active & (depth > 0.5).all(-1) & (points[..., 0].min(-1) < USER_RANGE)
    x0, y0 = xy[..., 0].min(-1) * LOOK_W, xy[..., 1].min(-1) * LOOK_H
    x1, y1 = xy[..., 0].max(-1) * LOOK_W, xy[..., 1].max(-1) * LOOK_H
    cols, rows = jnp.arange(LOOK_W), jnp.arange(LOOK_H)
    in_x = (cols[None] + 1 > x0[:, None]) & (cols[None] < x1[:, None])  # a cell [c, c + 1) overlaps
    in_y = (rows[None] + 1 > y0[:, None]) & (rows[None] < y1[:, None])
    return visible[:, None, None] & in_y[:, :, None] & in_x[:, None, :]


def look_map(state, ground=False):
    """uint8 [LOOK_H, LOOK_W]: each cell's LOOK code for the frame `env.observe(state)` renders;
    with `ground`, the sidewalk and lane-marking cells too (under the route and road users)."""
    vpose, ppose = env.traffic_poses(state)
    sc = state.scenario
    on_route = jnp.concatenate(route_agent(state))
    corners = jnp.concatenate([_corners(vpose, VEHICLE_SIZE), _corners(ppose, PEDESTRIAN_SIZE)])
    active = jnp.concatenate([sc.vehicle_active, sc.pedestrian_active])
    users = _user_cells(state, corners, active)  # [V + P, H, W]
    along = _route_cells(state)
    code = _ground_cells(state) if ground else jnp.uint8(NONE)
    code = jnp.where(along < FAR_FROM, ROUTE_NEAR, jnp.where(along < ROUTE_AHEAD, ROUTE_FAR, code))
    code = jnp.where(users.any(0), ROAD_USER, code)
    code = jnp.where((users & on_route[:, None, None]).any(0), ROUTE_AGENT, code)
    return code.astype(jnp.uint8)


def look_batch(states, ground=False):
    """`look_map` over a batch of states: uint8 [B, LOOK_H, LOOK_W]."""
    return jax.vmap(lambda s: look_map(s, ground))(states)
