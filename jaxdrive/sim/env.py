"""The simulator's functional API: reset(key, scenario), step(state, steer), observe(state).

observe_classes(state) is the ground truth of observe's frame: its per-pixel class map.

The car's route is replanned when it leaves it, as CARLA 0.8's planner does:
once the car is wholly on a lane (past the junction) and far from its route,
its route becomes the scenario's precomputed shortest route from that lane to
the goal, so a wrong turn costs time, not the episode.

Everything is a fixed-shape pytree (routes padded to MAX_WAYPOINTS, traffic to
its counts with `active` masks, town and weather as indices), so an episode is
a `lax.scan` of `step`, many episodes a `vmap`, and episodes of different
tasks, weathers and towns batch together. The whole closed loop (policy +
simulator) jit-compiles; nothing here runs Python per step.

Units: metres, seconds, radians (yaw from +x, counter-clockwise), m/s.
"""

import functools

import jax
import jax.numpy as jnp
from flax import struct

from jaxdrive.sim import dynamics, infractions, render, traffic
from jaxdrive.sim import route as route_lib
from jaxdrive.sim import town as town_lib
from jaxdrive.sim import weather as weather_lib
from jaxdrive.sim import world as world_lib

MAX_WAYPOINTS = 1024  # route waypoints, 1 m apart: routes up to ~1 km
GOAL_RADIUS = 2.0  # m: the episode succeeds when the car's centre gets this close to the goal
_TRACK_BACK, _TRACK_AHEAD = 2, 24  # waypoints searched around the last one each step
OFF_ROUTE = 3.0  # m from the route: farther, on another lane's body, and the car has left its route
_ALIGNED = 0.7  # cos of the largest angle (45 deg) between car and lane for being on the lane


@struct.dataclass
class Scenario:
    """One episode's task. Shapes for one scenario; a batch adds a leading axis.

    town:              int32   []            town id (town.TOWN_NAMES)
    weather:           int32   []            row of weather.TABLE (weather.index(carla_number))
    route_xy:          float32 [R, 2]        lane-centre waypoints 1 m apart, padded with the goal
    route_heading:     float32 [R]           travel direction at each waypoint (rad)
    route_command:     int32   [R]           high-level command at each waypoint (2, 3, 4, 5)
    route_length:      float32 []            shortest route length (m)
    num_waypoints:     int32   []            waypoints before the padding
    goal:              float32 [2]           the goal position (m)
    timeout_steps:     int32   []            route length at 10 km/h + 10 s, in 0.1 s steps
    lane_route_xy:     float32 [L, R, 2]     shortest route to the goal from lane l's entry
                                             (route.routes_from_lanes; L = route.MAX_LANES)
    lane_route_command: int8   [L, R]        its commands
    lane_route_length: float32 [L]           its length (m)
    lane_route_waypoints: int32 [L]          its waypoints before the padding
    vehicle_path:      float32 [V, Rv, 2]    other vehicles' lane paths, 1 m apart (m)
    vehicle_active:    bool    [V]
    pedestrian_path:   float32 [P, Rp, 2]    pedestrians' sidewalk paths, 1 m apart (m)
    pedestrian_active: bool    [P]
    pedestrian_crossing: bool  [P]           pedestrians who cross roads and yield to nothing
                                             (traffic.pedestrians_step; NoCrash's scenarios)
    collision_ends:    bool    []            a collision ends the episode as a failure (NoCrash)
    pedestrians_pass:  bool    []            pedestrians walk on through the other vehicles'
                                             bodies, held by the car's alone (NoCrash)
    cruise_speed:      float32 []            m/s: the expert's speed on a clear road, and what
                                             the speed controller holds for a steer-only model
                                             (dynamics.CRUISE_SPEED unless `scenarios.with_cruise_speed`)
    """

    town: jax.Array
    weather: jax.Array
    route_xy: jax.Array
    route_heading: jax.Array
    route_command: jax.Array
    route_length: jax.Array
    num_waypoints: jax.Array
    goal: jax.Array
    timeout_steps: jax.Array
    lane_route_xy: jax.Array
    lane_route_command: jax.Array
    lane_route_length: jax.Array
    lane_route_waypoints: jax.Array
    vehicle_path: jax.Array
    vehicle_active: jax.Array
    pedestrian_path: jax.Array
    pedestrian_active: jax.Array
    pedestrian_crossing: jax.Array
    collision_ends: jax.Array
    pedestrians_pass: jax.Array
    cruise_speed: jax.Array


@struct.dataclass
class State:
    """The simulator state of one episode (add a leading axis for a batch).

    scenario:               Scenario             the task (constant over the episode)
    key:                    PRNG key              what reset was given (drives traffic jitter)
    step:                   int32   []            steps since reset (0.1 s each)
    position:               float32 [2]           car centre (m)
    heading:                float32 []            car yaw (rad)
    speed:                  float32 []            m/s
    acceleration:           float32 [2]           m/s^2, world frame, over the last step
    steer, throttle, brake: float32 []            last controls (steer [-1, 1], others [0, 1])
    route_index:            int32   []            nearest waypoint of the current route
    route_lane:             int32   []            the current route: -1 the scenario's own,
                                                  l the route from lane l (after replanning)
    vehicle_s:              float32 [V]           arc length of each vehicle along its path (m)
    vehicle_speed:          float32 [V]           m/s
    pedestrian_s:           float32 [P]           m
    pedestrian_speed:       float32 [P]           walking pace, m/s
    collisions_pedestrian:  int32   []            collision events (rising edges) so far
    collisions_vehicle:     int32   []
    collisions_other:       int32   []            buildings, poles, trees
    touching:               bool    [3]           in contact now (vehicle, pedestrian, other)
    offroad_share:          float32 []            share of the footprint off the road now [0, 1]
    opposite_share:         float32 []            share of the footprint in the opposite lane now
    offroad_steps:          int32   []            steps with offroad_share > INFRACTION_SHARE
    opposite_steps:         int32   []
    offroad_events:         int32   []            rising edges of the above
    opposite_events:        int32   []
    distance:               float32 []            distance driven (m)
    reached_goal:           bool    []            came within GOAL_RADIUS of the goal (and, where
                                                  scenario.collision_ends, touched nothing then)
    done:                   bool    []            reached_goal, timed out or, where
                                                  scenario.collision_ends, collided; step() is then a no-op
    """

    scenario: Scenario
    key: jax.Array
    step: jax.Array
    position: jax.Array
    heading: jax.Array
    speed: jax.Array
    acceleration: jax.Array
    steer: jax.Array
    throttle: jax.Array
    brake: jax.Array
    route_index: jax.Array
    route_lane: jax.Array
    vehicle_s: jax.Array
    vehicle_speed: jax.Array
    pedestrian_s: jax.Array
    pedestrian_speed: jax.Array
    collisions_pedestrian: jax.Array
    collisions_vehicle: jax.Array
    collisions_other: jax.Array
    touching: jax.Array
    offroad_share: jax.Array
    opposite_share: jax.Array
    offroad_steps: jax.Array
    opposite_steps: jax.Array
    offroad_events: jax.Array
    opposite_events: jax.Array
    distance: jax.Array
    reached_goal: jax.Array
    done: jax.Array

    # --- what the benchmark reads ---
    @property
    def command(self):
        """High-level command code at the car's place on its current route (int32 [])."""
        if self.step.ndim:
            return jax.vmap(lambda s: s.command)(self)
        return current_route(self)[1][self.route_index]

    @property
    def distance_to_goal(self):
        """Straight-line distance from the car's centre to the goal (m)."""
        return jnp.linalg.norm(self.position - self.scenario.goal, axis=-1)

    @property
    def route_progress(self):
        """Fraction of the route completed, [0, 1]: 1 - (current route left) / (original length)."""
        if self.step.ndim:
            return jax.vmap(lambda s: s.route_progress)(self)
        _, _, _, length = current_route(self)
        left = length - self.route_index.astype(jnp.float32) * route_lib.SPACING
        done = 1.0 - left / jnp.maximum(self.scenario.route_length, 1e-6)
        return jnp.clip(jnp.where(self.reached_goal, 1.0, done), 0.0, 1.0)

    @property
    def timed_out(self):
        return self.done & ~self.reached_goal

    @property
    def time(self):
        """Simulated seconds since reset."""
        return self.step.astype(jnp.float32) * dynamics.DT


def _world():
    return world_lib.stacked_world()


def current_route(state):
    """The route the car follows now: (xy [R, 2], command int32 [R], waypoints, length m)."""
    sc = state.scenario
    lane = jnp.maximum(state.route_lane, 0)
    own = state.route_lane < 0
    return (
        jnp.where(own, sc.route_xy, sc.lane_route_xy[lane]),
        jnp.where(own, sc.route_command, sc.lane_route_command[lane].astype(jnp.int32)),
        jnp.where(own, sc.num_waypoints, sc.lane_route_waypoints[lane]),
        jnp.where(own, sc.route_length, sc.lane_route_length[lane]),
    )


def _replan(state, position, heading, route_index, gap):
    """(route_lane, route_index) after the step: the route from the car's lane if it left its own.

    gap: distance (m) from the car to the nearest waypoint of its current route.
    """
    sc = state.scenario
    lanes = route_lib.lane_geometry()
    start = jnp.asarray(lanes["start"])[sc.town]
    direction = jnp.asarray(lanes["direction"])[sc.town]
    length = jnp.asarray(lanes["length"])[sc.town]
    rel = position - start
    along = rel[:, 0] * direction[:, 0] + rel[:, 1] * direction[:, 1]
    across = rel[:, 0] * direction[:, 1] - rel[:, 1] * direction[:, 0]
    aligned = jnp.cos(heading) * direction[:, 0] + jnp.sin(heading) * direction[:, 1] > _ALIGNED
    on_lane = (
        (along >= town_lib.PASSAGE)
        & (along <= length - town_lib.PASSAGE)
        & (jnp.abs(across) < town_lib.LANE_WIDTH / 2)
        & aligned
    )
    lane = jnp.argmax(on_lane)
    leave = (gap > OFF_ROUTE) & on_lane[lane]
    # The lane's route starts at its entry: its first waypoint, along the lane.
    entry = jnp.dot(sc.lane_route_xy[lane, 0] - start[lane], direction[lane])
    index = jnp.round((along[lane] - entry) / route_lib.SPACING).astype(jnp.int32)
    index = jnp.clip(index, 0, sc.lane_route_waypoints[lane] - 1)
    return jnp.where(leave, lane, state.route_lane), jnp.where(leave, index, route_index)


def reset(key, scenario):
    """The state at the start of `scenario`: the car at rest on the first waypoint.

    key: PRNG key; it jitters where the other vehicles and pedestrians start
    along their paths (0-3 m, 0-5 m) and the pedestrians' pace (1.1-1.5 m/s).
    """
    kv, kp, ks = jax.random.split(key, 3)
    v = scenario.vehicle_active.shape[0]
    p = scenario.pedestrian_active.shape[0]
    zero_i = jnp.zeros((), jnp.int32)
    zero_f = jnp.zeros((), jnp.float32)
    state = State(
        scenario=scenario,
        key=key,
        step=zero_i,
        position=scenario.route_xy[0],
        heading=scenario.route_heading[0],
        speed=zero_f,
        acceleration=jnp.zeros(2, jnp.float32),
        steer=zero_f,
        throttle=zero_f,
        brake=zero_f,
        route_index=zero_i,
        route_lane=jnp.full((), -1, jnp.int32),
        vehicle_s=jax.random.uniform(kv, (v,), maxval=3.0),
        vehicle_speed=jnp.zeros(v, jnp.float32),
        pedestrian_s=jax.random.uniform(kp, (p,), maxval=5.0),
        pedestrian_speed=jax.random.uniform(ks, (p,), minval=1.1, maxval=1.5),
        collisions_pedestrian=zero_i,
        collisions_vehicle=zero_i,
        collisions_other=zero_i,
        touching=jnp.zeros(3, bool),
        offroad_share=zero_f,
        opposite_share=zero_f,
        offroad_steps=zero_i,
        opposite_steps=zero_i,
        offroad_events=zero_i,
        opposite_events=zero_i,
        distance=zero_f,
        reached_goal=jnp.zeros((), bool),
        done=jnp.zeros((), bool),
    )
    offroad, opposite = infractions.lane_shares(_world(), scenario.town, state.position, state.heading)
    return state.replace(offroad_share=offroad, opposite_share=opposite)


def traffic_poses(state):
    """(vehicle pose [V, 3], pedestrian pose [P, 3]) as (x, y, yaw) in m, rad."""
    sc = state.scenario
    vxy, vyaw = traffic.path_pose(sc.vehicle_path, state.vehicle_s)
    pxy, pyaw = traffic.path_pose(sc.pedestrian_path, state.pedestrian_s)
    return jnp.concatenate([vxy, vyaw[:, None]], -1), jnp.concatenate([pxy, pyaw[:, None]], -1)


def ego_lookahead(state):
    """Points LOOKAHEAD m ahead of the car along its current route [K, 2]."""
    s = state.route_index.astype(jnp.float32) * route_lib.SPACING
    return traffic.lookahead_points(current_route(state)[0][None], s[None])[0]


def traffic_gaps(state):
    """(vehicle_gap [1 + V], pedestrian_gap [1 + V]) in m; row 0 is the ego car."""
    sc = state.scenario
    vpose, ppose = traffic_poses(state)
    look = jnp.concatenate(
        [ego_lookahead(state)[None], traffic.lookahead_points(sc.vehicle_path, state.vehicle_s)]
    )
    agents = jnp.concatenate([state.position[None], vpose[:, :2]])
    active = jnp.concatenate([jnp.ones(1, bool), sc.vehicle_active])
    return traffic.gaps(look, agents, active, ppose[:, :2], sc.pedestrian_active, sc.pedestrians_pass)


def crossing_gap(state):
    """Distance ahead (m) along the car's route to where a crossing pedestrian will be, or inf.

    A crossing pedestrian yields to nothing, so its place over the next
    traffic.CROSSING_HORIZON s is known: the first lookahead point (LOOKAHEAD m
    ahead of the car) any of those places comes near, leaving out those waiting
    for the car's body in their way. Where collisions end the episode
    (NoCrash), every other pedestrian counts too, where it is now, in the same
    wider corridor (traffic.CROSSING_RADIUS). Inf without either.
    """
    sc = state.scenario
    crossing = sc.pedestrian_active & sc.pedestrian_crossing
    standing = sc.pedestrian_active & ~sc.pedestrian_crossing & sc.collision_ends
    return traffic.crossing_gap(
        ego_lookahead(state),
        sc.pedestrian_path,
        state.pedestrian_s,
        jnp.where(crossing, state.pedestrian_speed, 0.0),
        crossing | standing,
        jnp.append(state.position, state.heading),
        pedestrian_clearance(sc),
    )


def pedestrian_clearance(scenario):
    """m beyond a car's front and back that pedestrians keep clear (traffic.BODY_CLEARANCE
    in NoCrash's scenarios, 0 in CoRL2017's, whose tables were driven without it)."""
    return jnp.where(scenario.pedestrians_pass, traffic.BODY_CLEARANCE, 0.0)


def _traffic_step(state):
    """(vehicle_s, vehicle_speed, pedestrian_s) of the other road users after one step."""
    sc = state.scenario
    vehicle_gap, pedestrian_gap = traffic_gaps(state)
    vehicle_s, vehicle_speed = traffic.vehicles_step(
        sc.vehicle_path,
        state.vehicle_s,
        state.vehicle_speed,
        sc.vehicle_active,
        vehicle_gap[1:],
        pedestrian_gap[1:],
    )
    vpose_old, _ = traffic_poses(state)
    movers = jnp.concatenate([jnp.append(state.position, state.heading)[None], vpose_old])
    movers_speed = jnp.concatenate([state.speed[None], state.vehicle_speed])
    movers_active = jnp.concatenate([jnp.ones(1, bool), sc.vehicle_active])
    pedestrian_s = traffic.pedestrians_step(
        sc.pedestrian_path,
        state.pedestrian_s,
        state.pedestrian_speed,
        sc.pedestrian_active,
        movers,
        movers_speed,
        movers_active,
        sc.pedestrian_crossing,
        jnp.concatenate([jnp.ones(1, bool), jnp.broadcast_to(~sc.pedestrians_pass, sc.vehicle_active.shape)]),
        pedestrian_clearance(sc),
    )
    return vehicle_s, vehicle_speed, pedestrian_s


def _progress(state, position, heading):
    """(route_lane, route_index) after the car moved to (position, heading), replanning if it left."""
    # The nearest waypoint in a window around the last one (routes never come
    # back this close to themselves).
    route_xy, _, num_waypoints, _ = current_route(state)
    window = jnp.arange(_TRACK_BACK + _TRACK_AHEAD) + state.route_index - _TRACK_BACK
    window = jnp.clip(window, 0, num_waypoints - 1)
    d = jnp.linalg.norm(route_xy[window] - position, axis=-1)
    return _replan(state, position, heading, window[jnp.argmin(d)], d.min())


def _infractions(state, new):
    """`new` with the collisions, lane shares, goal and timeout of its pose counted."""
    sc, world = state.scenario, _world()
    vpose, ppose = traffic_poses(new)
    touching = jnp.stack(
        infractions.collisions(
            new.position,
            new.heading,
            vpose[:, :2],
            vpose[:, 2],
            sc.vehicle_active,
            ppose[:, :2],
            sc.pedestrian_active,
            world.boxes[sc.town],
        )
    )
    started = (touching & ~state.touching).astype(jnp.int32)
    offroad, opposite = infractions.lane_shares(world, sc.town, new.position, new.heading)
    off_now, opp_now = (
        offroad > infractions.INFRACTION_SHARE,
        opposite > infractions.INFRACTION_SHARE,
    )
    off_before = state.offroad_share > infractions.INFRACTION_SHARE
    opp_before = state.opposite_share > infractions.INFRACTION_SHARE
    # NoCrash: a collision ends the episode there, as a failure (its event counted above).
    crashed = sc.collision_ends & touching.any()
    reached = (state.reached_goal | (jnp.linalg.norm(new.position - sc.goal) < GOAL_RADIUS)) & ~crashed
    return new.replace(
        collisions_vehicle=state.collisions_vehicle + started[0],
        collisions_pedestrian=state.collisions_pedestrian + started[1],
        collisions_other=state.collisions_other + started[2],
        touching=touching,
        offroad_share=offroad,
        opposite_share=opposite,
        offroad_steps=state.offroad_steps + off_now,
        opposite_steps=state.opposite_steps + opp_now,
        offroad_events=state.offroad_events + (off_now & ~off_before),
        opposite_events=state.opposite_events + (opp_now & ~opp_before),
        reached_goal=reached,
        done=reached | crashed | (state.step + 1 >= sc.timeout_steps),
    )


def step(state, steer, target_speed=dynamics.CRUISE_SPEED):
    """Advances the episode by 0.1 s with the car's steering `steer` in [-1, 1].

    target_speed (m/s): what the speed controller holds (10 km/h unless the
    driver, e.g. the expert, asks to slow down or stop); or a
    `dynamics.Pedal`, the throttle and brake a braking driver applies itself
    (clipped to [0, 1]). Once the episode is done (goal reached or timed out)
    the state no longer changes.
    """
    sc = state.scenario
    steer = jnp.clip(jnp.asarray(steer, jnp.float32), -1.0, 1.0)
    if isinstance(target_speed, dynamics.Pedal):
        throttle, brake = (jnp.clip(jnp.asarray(v, jnp.float32), 0.0, 1.0) for v in target_speed)
    else:
        throttle, brake = dynamics.speed_control(state.speed, target_speed)
    position, heading, speed, accel = dynamics.bicycle_step(
        state.position, state.heading, state.speed, steer, throttle, brake
    )
    vehicle_s, vehicle_speed, pedestrian_s = _traffic_step(state)
    route_lane, route_index = _progress(state, position, heading)
    new = state.replace(
        step=state.step + 1,
        position=position,
        heading=heading,
        speed=speed,
        acceleration=accel,
        steer=steer,
        throttle=throttle,
        brake=brake,
        route_index=route_index,
        route_lane=route_lane,
        vehicle_s=vehicle_s,
        vehicle_speed=vehicle_speed,
        pedestrian_s=pedestrian_s,
        distance=state.distance + jnp.linalg.norm(position - state.position),
    )
    new = _infractions(state, new)
    # Freeze finished episodes; the scenario stays out of the select (it never
    # changes, and copying its traffic paths every step would dominate the cost).
    frozen = jax.tree.map(
        lambda old, n: jnp.where(state.done, old, n),
        state.replace(scenario=None),
        new.replace(scenario=None),
    )
    return frozen.replace(scenario=sc)


def _camera_and_boxes(state):
    """(camera xy [2], the boxes its frame traces: render.scene_boxes) of the state."""
    sc = state.scenario
    cam_xy = render.camera_pose(state.position, state.heading)
    vpose, ppose = traffic_poses(state)
    boxes = render.scene_boxes(
        _world().boxes[sc.town],
        cam_xy,
        state.heading,
        vpose,
        sc.vehicle_active,
        ppose,
        sc.pedestrian_active,
    )
    return cam_xy, boxes


def observe(state, supersample=1, cull=True):
    """The camera frame uint8 [88, 200, 3] (the CoRL2017 crop) of the state.

    cull=False traces every ray against every box (render.render's full trace): the same frame.
    """
    sc = state.scenario
    cam_xy, boxes = _camera_and_boxes(state)
    row = jnp.asarray(weather_lib.TABLE)[sc.weather]
    return render.render(
        _world(), sc.town, row, cam_xy, state.heading, boxes, state.step, supersample, cull=cull
    )


def observe_classes(state):
    """The class map int32 [88, 200] of `observe`'s frame (render.CLASSES), pixel for pixel."""
    cam_xy, boxes = _camera_and_boxes(state)
    return render.classes(_world(), state.scenario.town, cam_xy, state.heading, boxes)


# Frames rendered per group when a batch is rendered on one CPU device (see observe_batch).
CPU_RENDER_GROUP = 4


def observe_batch(states, supersample=1, cull=True):
    """Frames uint8 [B, 88, 200, 3] of a batch of states: `observe` over the batch.

    On one CPU device the batch is rendered CPU_RENDER_GROUP frames at a time
    (`lax.map` with a batch size), which keeps each frame's per-pixel arrays in
    cache: x1.3-1.5 over one `vmap` of the whole batch at batch 64. Elsewhere
    (GPUs, a batch sharded over devices) it is the plain `vmap`. Same frames.
    """
    observe_one = functools.partial(observe, supersample=supersample, cull=cull)
    if jax.default_backend() == "cpu" and jax.device_count() == 1:
        return jax.lax.map(observe_one, states, batch_size=CPU_RENDER_GROUP)
    return jax.vmap(observe_one)(states)


def rollout(policy, state, num_steps, record=lambda s: None):
    """Runs `num_steps` steps of `policy(state) -> (steer, target_speed or Pedal)` as one lax.scan.

    Returns (final state, record(state) after each step, stacked [num_steps, ...]).
    Jit it, vmap it over a batch of states for many episodes.
    """

    def body(s, _):
        steer, target = policy(s)
        s = step(s, steer, target)
        return s, record(s)

    return jax.lax.scan(body, state, None, length=num_steps)
