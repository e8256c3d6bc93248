"""Recording driving data in the simulator: the expert labels every frame.

`batch_chunk` drives a batch of episodes for a number of steps, the expert
(with CIL noise) or a model mixed with the expert (DAgger) at the wheel, and
returns the frames with what a CoRL2017 targets row records of each, by
name. Writing files is `jaxdrive.sim_data`'s job, above both this package and
the dataset format.

Noise (Codevilla et al.'s CIL recipe): now and then, for 1 to 2.5 s, a smooth
steering perturbation (a half sine of amplitude 0.15-0.35) is added to the
expert's steering before it is applied; the label stays the expert's steering
(column 'steer'), the perturbation goes to 'steer_noise' and the flag to 'noise'.
"""

import functools

import jax
import jax.numpy as jnp
from flax import struct

from jaxdrive.sim import dynamics, env, expert, look

NOISE_SHARE = 0.2  # of the time, on average
_PULSE_MIN, _PULSE_MAX = 10, 25  # steps


@struct.dataclass
class Noise:
    """The steering perturbation process of one episode.

    key:       PRNG key
    remaining: int32 []   steps left in the current pulse (0: none)
    duration:  int32 []   length of the current pulse (steps)
    amplitude: float32 [] signed peak perturbation (steer units)
    """

    key: jax.Array
    remaining: jax.Array
    duration: jax.Array
    amplitude: jax.Array


def noise_init(key):
    return Noise(key, jnp.int32(0), jnp.int32(1), jnp.float32(0.0))


def noise_step(noise, share=NOISE_SHARE):
    """(next Noise, perturbation float32 [], active bool []) for the current step."""
    key, k_start, k_len, k_amp, k_sign = jax.random.split(noise.key, 5)
    mean_pulse = 0.5 * (_PULSE_MIN + _PULSE_MAX)
    # Pulses start at a rate that keeps them on `share` of the time on average.
    p_start = share / (mean_pulse * (1.0 - share)) if share < 1 else 1.0
    start = (noise.remaining == 0) & (jax.random.uniform(k_start) < p_start)
    duration = jnp.where(start, jax.random.randint(k_len, (), _PULSE_MIN, _PULSE_MAX + 1), noise.duration)
    sign = jnp.where(jax.random.uniform(k_sign) < 0.5, -1.0, 1.0)
    amplitude = jnp.where(start, sign * jax.random.uniform(k_amp, minval=0.15, maxval=0.35), noise.amplitude)
    remaining = jnp.where(start, duration, noise.remaining)
    active = remaining > 0
    phase = (duration - remaining + 0.5) / duration
    perturbation = jnp.where(active, amplitude * jnp.sin(jnp.pi * phase), 0.0)
    nxt = Noise(key, jnp.maximum(remaining - 1, 0), duration, amplitude)
    return nxt, perturbation, active


def frame_measurements(state, label, perturbation, active, throttle, brake):
    """What a CoRL2017 targets row records for the frame of `state`: name -> float32 [].

    Names are the dataset's column names (jaxdrive.data.corl2017.TARGET_COLUMNS);
    columns not listed here (hand brake, reverse, z axes) are 0.
    """
    ms = state.step.astype(jnp.float32) * dynamics.DT * 1000.0
    values = {
        "steer": label,
        "gas": throttle,
        "brake": brake,
        "steer_noise": perturbation,
        "gas_noise": throttle,
        "brake_noise": brake,
        "position_x": state.position[0],
        "position_y": state.position[1],
        "speed": state.speed * 3.6,
        "collision_other": state.collisions_other,
        "collision_pedestrians": state.collisions_pedestrian,
        "collision_cars": state.collisions_vehicle,
        "opposite_lane": state.opposite_share,
        "sidewalk": state.offroad_share,
        "acceleration_x": state.acceleration[0],
        "acceleration_y": state.acceleration[1],
        "platform_time": ms,
        "game_time": ms,
        "orientation_x": jnp.cos(state.heading),
        "orientation_y": jnp.sin(state.heading),
        "command": state.command,
        "noise": active,
        "camera": 1.0,
        "camera_angle": 0.0,
    }
    return {k: jnp.asarray(v, jnp.float32) for k, v in values.items()}


def lane_offset(state):
    """Distance (m) from the car's centre to its route's nearest waypoint: how far off its lane."""
    return jnp.linalg.norm(state.position - state.scenario.route_xy[state.route_index])


@struct.dataclass
class Mixing:
    """Who drives a DAgger step (see `batch_chunk`).

    expert_share:      float32 []  probability that the expert drives a step
    takeover_distance: float32 []  the expert drives while the car is this far off its lane (m)
    """

    expert_share: jax.Array
    takeover_distance: jax.Array


def _step(s, n, key, model_steer, noise_share, mixing, model_pedal=None):
    """One step of one episode: the expert's label (always), who drives, and the measurements.

    model_pedal: a braking model's own throttle and brake (`dynamics.Pedal`),
    or its own target speed (m/s, held by the speed controller), applied
    where the model drives; None: the speed controller holds the expert's
    target speed whoever steers. The row's 'target_speed' (km/h) is always
    the expert's.
    """
    label, target = expert.policy(s)
    n, perturbation, active = noise_step(n, noise_share)
    if model_steer is None:
        applied = jnp.clip(label + perturbation, -1.0, 1.0)
        model_drives = jnp.zeros((), bool)
    else:
        expert_drives = (jax.random.uniform(key) < mixing.expert_share) | (
            lane_offset(s) > mixing.takeover_distance
        )
        applied = jnp.where(expert_drives, label, jnp.clip(model_steer, -1.0, 1.0))
        perturbation = applied - label
        active = jnp.zeros((), bool)
        model_drives = ~expert_drives
    throttle, brake = dynamics.speed_control(s.speed, target)
    row = frame_measurements(s, label, perturbation, active, throttle, brake)
    row["model_drives"] = model_drives.astype(jnp.float32)
    row["target_speed"] = target * 3.6  # km/h: the expert's, whoever drives
    if model_pedal is None:
        return env.step(s, applied, target), n, row
    if not isinstance(model_pedal, dynamics.Pedal):  # a model's own target speed (m/s)
        return env.step(s, applied, jnp.where(model_drives, model_pedal, target)), n, row
    throttle = jnp.where(model_drives, model_pedal.throttle, throttle)
    pedal = dynamics.Pedal(throttle, jnp.where(model_drives, model_pedal.brake, brake))
    return env.step(s, applied, pedal), n, row


@functools.partial(
    jax.jit, static_argnames=("num_frames", "noise_share", "supersample", "driver", "look_ground")
)
def batch_chunk(
    states,
    noises,
    num_frames,
    noise_share=NOISE_SHARE,
    supersample=1,
    driver=None,
    params=None,
    mixing=None,
    look_ground=False,
):
    """num_frames steps of a batch of episodes, each frame labelled by the expert.

    driver=None: the expert drives, with CIL noise (`noise_share`) added to its
    steering. Otherwise (DAgger) driver(params, frames uint8 [B, 88, 200, 3],
    commands [B], speed [B] m/s) -> (steer [B], None, or a braking model's
    `dynamics.Pedal` of [B] or target speed [B] m/s) is the model, and each step the expert drives
    instead with probability mixing.expert_share, or while the car is more
    than mixing.takeover_distance m off its lane; no noise is added, and
    'steer_noise' records how far the applied steering was from the label.

    Returns (states, noises, rgb uint8 [B, T, 88, 200, 3], measurements: name ->
    float32 [B, T], `frame_measurements`' names plus 'model_drives' and
    'target_speed' (the expert's, km/h), and 'look':
    uint8 [B, T, 22, 50], each frame's `look.look_map`, with the ground codes when
    `look_ground`); frames are rendered by
    `env.observe_batch` (faster on CPU than a vmap).
    """

    def body(carry, t):
        s, n = carry
        frame = env.observe_batch(s, supersample)
        look_map = look.look_batch(s, look_ground)
        keys = jax.vmap(lambda k, i: jax.random.fold_in(jax.random.fold_in(k, 7), i))(s.key, s.step)
        if driver is None:
            s, n, row = jax.vmap(lambda s, n, k: _step(s, n, k, None, noise_share, None))(s, n, keys)
        else:
            steer, pedal = driver(params, frame, s.command, s.speed)
            s, n, row = jax.vmap(lambda s, n, k, m, p: _step(s, n, k, m, noise_share, mixing, p))(
                s, n, keys, steer, pedal
            )
        return (s, n), (frame, {**row, "look": look_map})

    (states, noises), (rgb, rows) = jax.lax.scan(body, (states, noises), jnp.arange(num_frames))
    swap = functools.partial(jnp.swapaxes, axis1=0, axis2=1)
    return states, noises, swap(rgb), jax.tree.map(swap, rows)
