"""The closed loop: policy + simulator, jit-compiled, vmapped over episodes, scanned over time.

Episodes of every task, weather and town run together in one batch. The scan
runs in chunks of `chunk` steps and stops when every episode is done (goal
reached or timed out): Python runs once per chunk, never per step.
"""

import functools
import time
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import parallel
from jaxdrive.models import preprocess
from jaxdrive.sim import dynamics, env, expert
from jaxdrive.sim import scenarios as sim_scenarios


def model_policy(apply_raw, image_hw):
    """The learned driver: frame -> 3x upsampling -> model -> the command's steer.

    Throttle and brake come from the simulator's speed controller at 10 km/h
    (SPEC §2: throttle is not learned). Returns policy(params, states) ->
    (steer [B], target_speed [B], attention [B, R] or None).
    """

    def policy(params, states):
        frames = env.observe_batch(states)
        images = preprocess.frames_to_images(frames, image_hw)
        out = apply_raw(params, images, states.command)
        target = jnp.full(out["steer"].shape, dynamics.CRUISE_SPEED)
        return out["steer"], target, out["attention"], frames

    return policy


def expert_policy():
    """The simulator's expert as a policy with the same signature (params unused)."""

    def policy(params, states):
        del params
        steer, target = jax.vmap(expert.policy)(states)
        return steer, target, None, None

    return policy


@functools.partial(jax.jit, static_argnames=("policy", "length", "record"))
def _drive_chunk(policy, params, states, length, record=False):
    def body(s, _):
        steer, target, attention, frames = policy(params, s)
        new = jax.vmap(env.step)(s, steer, target)
        out = None
        if record:
            out = {
                "frame": frames,
                "steer": steer,
                "command": s.command,
                "attention": attention,
                "done": s.done,
            }
        return new, out

    return jax.lax.scan(body, states, None, length=length)


def drive(policy, params, scenarios, keys, chunk=50, record=False, shard=True, max_steps=None):
    """Drives a batch of episodes to the end (or for at most `max_steps` steps, for timing).

    scenarios: stacked Scenario [B]; keys: [B] PRNG keys.
    Returns (final states [B], records or None, stats dict with steps and wall time).
    With record=True, per-step frames, steer, command and attention are returned
    stacked [T, B, ...] (use for a few episodes only). With several devices and
    shard=True the episodes are split across them (the batch axis on the mesh;
    padded to a multiple of the device count, the padding dropped after).
    """
    start = time.perf_counter()
    num = int(keys.shape[0])
    mesh = parallel.data_mesh()
    if shard and mesh.devices.size > 1:
        pad = -num % mesh.devices.size
        take = np.concatenate([np.arange(num), np.full(pad, num - 1)]).astype(np.int32)
        scenarios, keys = jax.tree.map(lambda x: jnp.asarray(x)[take], (scenarios, keys))
        scenarios, keys = jax.device_put((scenarios, keys), parallel.batch_sharding(mesh))
    states = jax.jit(jax.vmap(env.reset))(keys, scenarios)
    longest = int(np.max(np.asarray(scenarios.timeout_steps)))
    max_steps = longest if max_steps is None else min(int(max_steps), longest)
    records, steps, first_chunk_end = [], 0, None
    while steps < max_steps and not bool(jnp.all(states.done)):
        length = min(chunk, max_steps - steps)
        states, rec = _drive_chunk(policy, params, states, length, record)
        steps += length
        if record:
            records.append(rec)
        if first_chunk_end is None:  # the first chunk carries the compilation
            jax.block_until_ready(states)
            first_chunk_end, first_steps = time.perf_counter(), steps
    states = jax.tree.map(lambda x: np.asarray(x)[:num], jax.device_get(states))
    end = time.perf_counter()
    stats = {"steps": steps, "episodes": num, "frames": steps * num, "wall_s": end - start}
    if first_chunk_end is not None and steps > first_steps:
        # Frames/s after the first chunk: the loop's speed without compile time.
        stats["steady_frames_per_s"] = (steps - first_steps) * num / (end - first_chunk_end)
    if record and records:
        records = jax.tree.map(lambda *xs: np.concatenate(xs)[:, :num], *records)
    return states, (records if record else None), stats


def episode_results(states, ids):
    """Per-episode result dicts (metrics.py) from final states [B] and ids (task, town, weather, index)."""
    s = jax.device_get(states)
    progress = np.asarray(s.route_progress)  # the simulator's own measure, in [0, 1]
    results = []
    for b, (task, town, weather, index) in enumerate(ids):
        results.append(
            {
                "task": task,
                "town": town,
                "weather": int(weather),
                "index": int(index),
                "success": bool(s.reached_goal[b]),
                "completion": float(progress[b]),
                "route_length_m": float(s.scenario.route_length[b]),
                "distance_m": float(s.distance[b]),
                "steps": int(s.step[b]),
                "collision_pedestrian": int(s.collisions_pedestrian[b]),
                "collision_vehicle": int(s.collisions_vehicle[b]),
                "collision_other": int(s.collisions_other[b]),
                "offroad": int(s.offroad_events[b]),
                "opposite_lane": int(s.opposite_events[b]),
            }
        )
    return results


def build_scenarios(groups):
    """(stacked scenarios [N], ids [(task, town, weather, index)]) for suite groups."""
    batches, ids = [], []
    for g in groups:
        group = sim_scenarios.benchmark(g.task, g.town, g.weather, num=max(g.indices) + 1)
        take = np.asarray(g.indices)
        batches.append(jax.tree.map(lambda x, take=take: x[take], group))
        ids += [(g.task, g.town, g.weather, i) for i in g.indices]
    return sim_scenarios.concatenate(batches), ids


def episode_keys(ids, seed=0):
    """A PRNG key per episode, a function of the episode's identity only (resumable, shardable)."""
    base = jax.random.PRNGKey(seed)
    keys = [
        jax.random.fold_in(jax.random.fold_in(base, zlib.crc32(f"{t}/{town}".encode()) % 2**31), w * 1000 + i)
        for t, town, w, i in ids
    ]
    return jnp.stack(keys)
