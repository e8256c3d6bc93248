"""The expert autopilot: pure pursuit on the current route's lane centre, stopping for traffic.

It reads only the simulator state (the current route, the car's pose, the
other road users), so it runs inside the same jitted scan as the simulator
and, after a wrong turn, follows the replanned route. The steering
is the pure-pursuit law about the rear axle,
    wheel angle = atan(2 L sin(alpha) / d),
with d the lookahead distance and alpha the bearing of the lookahead point;
the target speed is 10 km/h, reduced to a stop for vehicles and pedestrians
in its lane ahead (traffic.speed_factor), and for where a crossing pedestrian
(NoCrash's scenarios) will be in its lane within the next few seconds
(env.crossing_gap): those yield to nothing, so the expert yields to them.
"""

import jax.numpy as jnp

from jaxdrive.sim import dynamics, env, traffic
from jaxdrive.sim import route as route_lib

LOOKAHEAD_MIN, LOOKAHEAD_MAX = 4.0, 8.0  # m
LOOKAHEAD_TIME = 1.5  # s of travel at the current speed


def steer(state):
    """Expert steering in [-1, 1] (positive right) for one state."""
    heading = jnp.stack([jnp.cos(state.heading), jnp.sin(state.heading)])
    rear = state.position - 0.5 * dynamics.WHEELBASE * heading
    d = jnp.clip(LOOKAHEAD_TIME * state.speed, LOOKAHEAD_MIN, LOOKAHEAD_MAX)
    s = state.route_index.astype(jnp.float32) * route_lib.SPACING + d
    target, _ = traffic.path_pose(env.current_route(state)[0], s)
    v = target - rear
    alpha = jnp.arctan2(v[1], v[0]) - state.heading
    dist = jnp.maximum(jnp.linalg.norm(v), 1e-3)
    wheel = jnp.arctan(2 * dynamics.WHEELBASE * jnp.sin(alpha) / dist)
    return jnp.clip(wheel / (dynamics.STEER_SIGN * dynamics.MAX_WHEEL_ANGLE), -1.0, 1.0)


def target_speed(state):
    """Speed (m/s) the expert asks the speed controller for: the scenario's cruise speed
    (10 km/h by default), less before obstacles."""
    vehicle_gap, pedestrian_gap = env.traffic_gaps(state)
    pedestrian = jnp.minimum(pedestrian_gap[0], env.crossing_gap(state))
    return state.scenario.cruise_speed * traffic.speed_factor(vehicle_gap[0], pedestrian)


def policy(state):
    """(steer, target_speed) for env.step / env.rollout."""
    return steer(state), target_speed(state)
