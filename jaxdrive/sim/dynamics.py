"""The car: a kinematic bicycle model at 10 Hz and the speed controller that drives it.

Steering in [-1, 1] maps linearly to the front wheel angle (MAX_WHEEL_ANGLE at
|steer| = 1); positive steer turns right, as in CARLA and the CoRL2017 labels.
Throttle and brake in [0, 1] come from a proportional speed
controller holding a target speed (CRUISE_SPEED, 10 km/h, by default), as the
CoRL2017 agents do: only the steering is learned. A braking driver applies
its own throttle and brake instead: a `Pedal`.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

DT = 0.1  # s per step (CARLA's CoRL2017 server runs at 10 Hz)
WHEELBASE = 2.9  # m
LENGTH, WIDTH = 4.6, 2.0  # m, the car's footprint
MAX_WHEEL_ANGLE = np.radians(40.0)
# CARLA's steer is positive to the right; our yaw is counter-clockwise, so a
# positive steer turns the heading clockwise (negative yaw rate).
STEER_SIGN = -1.0
CRUISE_KMH = 10.0  # the default cruise speed, km/h (a scenario's own: env.Scenario.cruise_speed)
CRUISE_SPEED = CRUISE_KMH / 3.6  # m/s
MAX_ACCEL = 3.0  # m/s^2 at full throttle
MAX_DECEL = 8.0  # m/s^2 at full brake
SPEED_GAIN = 2.0  # 1/s: acceleration asked per m/s of speed error


class Pedal(NamedTuple):
    """Throttle and brake in [0, 1] a driver applies itself, in place of a target speed."""

    throttle: jax.Array
    brake: jax.Array


def speed_control(speed, target_speed):
    """(throttle, brake) in [0, 1] that bring `speed` (m/s) to `target_speed` (m/s)."""
    accel = SPEED_GAIN * (target_speed - speed)
    throttle = jnp.clip(accel / MAX_ACCEL, 0.0, 1.0)
    brake = jnp.clip(-accel / MAX_DECEL, 0.0, 1.0)
    # Coasting on small negative errors: brake only when clearly too fast or stopping.
    brake = jnp.where((target_speed > 0.1) & (accel > -0.5), 0.0, brake)
    return throttle, brake


def wheel_angle(steer):
    """Front wheel angle (rad, counter-clockwise positive) for steer in [-1, 1]."""
    return STEER_SIGN * jnp.clip(steer, -1.0, 1.0) * MAX_WHEEL_ANGLE


def bicycle_step(position, heading, speed, steer, throttle, brake):
    """One 0.1 s step of the kinematic bicycle model about the car's centre.

    position [2] (m), heading (rad), speed (m/s), steer [-1, 1], throttle and brake [0, 1].
    Returns (position [2], heading, speed, acceleration [2] (m/s^2, world frame)).
    """
    delta = wheel_angle(steer)
    beta = jnp.arctan(0.5 * jnp.tan(delta))  # slip angle at the centre (lf = lr)
    accel = MAX_ACCEL * throttle - MAX_DECEL * brake
    new_speed = jnp.maximum(speed + accel * DT, 0.0)
    v = 0.5 * (speed + new_speed)
    direction = jnp.stack([jnp.cos(heading + beta), jnp.sin(heading + beta)])
    new_position = position + v * DT * direction
    new_heading = heading + v * DT * jnp.sin(beta) / (0.5 * WHEELBASE)
    new_heading = jnp.mod(new_heading + jnp.pi, 2 * jnp.pi) - jnp.pi
    old_velocity = speed * jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    new_velocity = new_speed * jnp.stack([jnp.cos(new_heading), jnp.sin(new_heading)])
    return new_position, new_heading, new_speed, (new_velocity - old_velocity) / DT
