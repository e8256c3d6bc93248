"""Collects CoRL2017-layout training files with the expert, CIL-style noise included.

    python -m jaxdrive.sim.collect --out=DIR --episodes=N [--town=town1] [--weathers=1,3,6,8]

Episode i drives a random route with traffic under weather weathers[i % len]
and writes files i * F .. i * F + F - 1 (F = --files_per_episode) of
--frames_per_file frames each, through `corl2017.write_file` (atomic). File
contents are a deterministic function of (seed, episode), so an interrupted
run continues where it stopped: episodes whose files all exist are skipped,
and a half-written episode is driven again and only its missing files written.

Noise (Codevilla et al.'s CIL recipe): now and then, for 1 to 2.5 s, a smooth
steering perturbation (a half sine of amplitude 0.15-0.35) is added to the
expert's steering before it is applied; the label stays the expert's steering
(column 'steer'), the perturbation goes to 'steer_noise' and the flag to 'noise'.
"""

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxdrive.data import corl2017
from jaxdrive.sim import dynamics, env, expert, scenarios
from jaxdrive.sim import town as town_lib
from jaxdrive.sim import weather as weather_lib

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
    duration = jnp.where(
        start, jax.random.randint(k_len, (), _PULSE_MIN, _PULSE_MAX + 1), noise.duration
    )
    sign = jnp.where(jax.random.uniform(k_sign) < 0.5, -1.0, 1.0)
    amplitude = jnp.where(
        start, sign * jax.random.uniform(k_amp, minval=0.15, maxval=0.35), noise.amplitude
    )
    remaining = jnp.where(start, duration, noise.remaining)
    active = remaining > 0
    phase = (duration - remaining + 0.5) / duration
    perturbation = jnp.where(active, amplitude * jnp.sin(jnp.pi * phase), 0.0)
    nxt = Noise(key, jnp.maximum(remaining - 1, 0), duration, amplitude)
    return nxt, perturbation, active


def targets_row(state, label, perturbation, active, throttle, brake):
    """The 28 CoRL2017 target columns float32 [28] for the frame of `state`."""
    c = corl2017.COLUMN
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
    row = jnp.zeros(corl2017.NUM_TARGETS, jnp.float32)
    for name, value in values.items():
        row = row.at[c[name]].set(jnp.asarray(value, jnp.float32))
    return row


def _control(s, n, noise_share):
    """One step's expert label, noise and controls: (s', n', targets row [28])."""
    label, target = expert.policy(s)
    n, perturbation, active = noise_step(n, noise_share)
    applied = jnp.clip(label + perturbation, -1.0, 1.0)
    throttle, brake = dynamics.speed_control(s.speed, target)
    row = targets_row(s, label, perturbation, active, throttle, brake)
    return env.step(s, applied, target), n, row


@functools.partial(jax.jit, static_argnames=("num_frames", "noise_share", "supersample"))
def batch_chunk(states, noises, num_frames, noise_share=NOISE_SHARE, supersample=1):
    """num_frames expert steps with noise for a batch of episodes.

    Returns (states, noises, rgb [B, T, 88, 200, 3], targets [B, T, 28]); the
    frames are rendered by `env.observe_batch` (faster on CPU than a vmap).
    """

    def body(carry, _):
        s, n = carry
        frame = env.observe_batch(s, supersample)
        s, n, row = jax.vmap(lambda s, n: _control(s, n, noise_share))(s, n)
        return (s, n), (frame, row)

    (states, noises), (rgb, targets) = jax.lax.scan(body, (states, noises), None, length=num_frames)
    return states, noises, jnp.swapaxes(rgb, 0, 1), jnp.swapaxes(targets, 0, 1)


def episode_scenario(town, seed, episode, weathers, frames):
    """Episode `episode`'s scenario: a random route long enough for `frames` steps, with traffic."""
    weather = weathers[episode % len(weathers)]
    min_length = frames * dynamics.CRUISE_SPEED * dynamics.DT * 1.3 + 30.0
    return scenarios.random_scenario(town, seed * 1_000_003 + episode, weather, min_length)


def collect(
    out,
    episodes,
    town="town1",
    weathers=weather_lib.TRAIN_WEATHERS,
    seed=0,
    frames_per_file=200,
    files_per_episode=2,
    batch_size=8,
    noise_share=NOISE_SHARE,
    supersample=1,
    progress=True,
):
    """Writes episodes * files_per_episode files to `out`; returns the paths written this run."""
    town_lib.town_id(town)
    weathers = tuple(int(w) for w in weathers)
    for w in weathers:
        weather_lib.index(w)
    if not 1 <= frames_per_file <= corl2017.FRAMES_PER_FILE:
        raise ValueError(
            f"frames_per_file={frames_per_file}; expected 1..{corl2017.FRAMES_PER_FILE}"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    def path(episode, f):
        return out / corl2017.file_name(episode * files_per_episode + f)

    todo = [
        i for i in range(episodes) if not all(path(i, f).exists() for f in range(files_per_episode))
    ]
    written = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=len(todo) * files_per_episode * frames_per_file, unit="frame", desc="collect"
        )
    for b in range(0, len(todo), batch_size):
        ids = todo[b : b + batch_size]
        padded = ids + [ids[-1]] * (batch_size - len(ids))  # fixed batch shape: one compilation
        frames = frames_per_file * files_per_episode
        batch = scenarios.stack([episode_scenario(town, seed, i, weathers, frames) for i in padded])
        keys = jnp.stack([jax.random.fold_in(jax.random.key(seed), i) for i in padded])
        states = jax.vmap(env.reset)(keys, jax.tree.map(jnp.asarray, batch))
        noises = jax.vmap(noise_init)(jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys))
        for f in range(files_per_episode):
            states, noises, rgb, targets = batch_chunk(
                states, noises, frames_per_file, noise_share, supersample
            )
            rgb, targets = np.asarray(rgb), np.asarray(targets)
            for j, i in enumerate(ids):
                p = path(i, f)
                if not p.exists():
                    corl2017.write_file(p, rgb[j], targets[j])
                    written.append(p)
            if bar is not None:
                bar.update(len(ids) * frames_per_file)
    if bar is not None:
        bar.close()
    return written


def main(argv):
    del argv
    from absl import flags

    f = flags.FLAGS
    collect(
        f.out,
        f.episodes,
        town=f.town,
        weathers=[int(w) for w in f.weathers],
        seed=f.seed,
        frames_per_file=f.frames_per_file,
        files_per_episode=f.files_per_episode,
        batch_size=f.batch,
        noise_share=f.noise_share,
        supersample=f.supersample,
    )


def _define_flags():
    from absl import flags

    flags.DEFINE_string("out", None, "Folder for the data_NNNNN.h5 files.", required=True)
    flags.DEFINE_integer("episodes", 10, "Episodes to collect (each files_per_episode files).")
    flags.DEFINE_string("town", "town1", f"One of {list(town_lib.TOWN_NAMES)}.")
    flags.DEFINE_list(
        "weathers", [str(w) for w in weather_lib.TRAIN_WEATHERS], "CARLA weather numbers."
    )
    flags.DEFINE_integer("seed", 0, "File k is a deterministic function of (seed, k).")
    flags.DEFINE_integer(
        "frames_per_file", corl2017.FRAMES_PER_FILE, "Frames per file (200 in CoRL2017)."
    )
    flags.DEFINE_integer("files_per_episode", 2, "Files per episode.")
    flags.DEFINE_integer("batch", 8, "Episodes simulated together.")
    flags.DEFINE_float("noise_share", NOISE_SHARE, "Share of the time with steering noise.")
    flags.DEFINE_integer("supersample", 1, "Rays per pixel side (anti-aliasing).")


if __name__ == "__main__":
    from absl import app

    _define_flags()
    app.run(main)
