"""The closed loop: policy + simulator, jit-compiled, vmapped over episodes, scanned over time.

Episodes of every task, weather and town run together in one batch. The scan
runs in chunks of `chunk` steps: Python runs once per chunk, never per step.
`drive_continuous` (the benchmark) keeps a fixed number of slots busy: after
each chunk, the slots whose episode is done (goal reached or timed out) take
the next waiting episodes, so shapes never change (one compilation for every
task, town and weather) and no slot idles for more than one chunk. `drive`
drives one batch to its end (and can record it, for the explanation GIFs).
"""

import functools
import time
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import parallel, sim_data
from jaxdrive.evaluation import suites
from jaxdrive.sim import env, expert
from jaxdrive.sim import scenarios as sim_scenarios

# Steps between refills: a finished slot idles for half a chunk on average,
# 12 steps against the 400-1,800 of a benchmark episode (1-3 %), while the
# host's work per chunk (a small read-back and the refills) stays below 1 %.
CHUNK = 25


def model_drive(predictor, out, cruise_speed):
    """`sim_data.model_drive`, or for the paper's model the speed controller's target: the
    scenarios' cruise speed [B] (m/s; 10 km/h by default: the paper learns the steer only)."""
    drive = sim_data.model_drive(predictor, out)
    return jnp.broadcast_to(cruise_speed, out["steer"].shape) if drive is None else drive


def model_policy(predictor):
    """The learned driver: frame -> `predictor` (3x upsampling, the model) -> the command's controls.

    Returns policy(params, states) -> (steer [B], target_speed [B] or a Pedal
    (`model_drive`), attention [B, R] or None, frames uint8 [B, 88, 200, 3]).
    """

    def policy(params, states):
        frames = env.observe_batch(states)
        inputs = sim_data.model_inputs(predictor, states.speed)
        out = predictor.predict(params, frames, states.command, **inputs)
        drive = model_drive(predictor, out, states.scenario.cruise_speed)
        return out["steer"], drive, out["attention"], frames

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
                # The expert's steer on the same state, for the viewer's timeline.
                "expert_steer": jax.vmap(expert.policy)(s)[0],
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
    With record=True, per-step frames, steer, expert_steer, command and attention are returned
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


@jax.jit
def _outcome(states):
    """What a result reads from states [B]: a few numbers per episode, not the scenarios."""
    return {
        "done": states.done,
        "success": states.reached_goal,
        "completion": states.route_progress,  # the simulator's own measure, in [0, 1]
        "route_length_m": states.scenario.route_length,
        "distance_m": states.distance,
        "steps": states.step,
        "collision_pedestrian": states.collisions_pedestrian,
        "collision_vehicle": states.collisions_vehicle,
        "collision_other": states.collisions_other,
        "offroad": states.offroad_events,
        "opposite_lane": states.opposite_events,
    }


def _result(outcome, b, episode):
    task, town, weather, index = episode
    result = {"task": task, "town": town, "weather": int(weather), "index": int(index)}
    for name, values in outcome.items():
        if name != "done":
            result[name] = values[b].item()
    return result


def episode_results(states, ids):
    """Per-episode result dicts (metrics.py) from final states [B] and ids (task, town, weather, index)."""
    outcome = jax.device_get(_outcome(states))
    return [_result(outcome, b, episode) for b, episode in enumerate(ids)]


def same_shapes(scenarios):
    """Positions of the scenarios grouped by their arrays' shapes, each group in order (NoCrash's
    traffic levels pad to their own counts, so each level is a compiled loop of its own)."""
    parts = {}
    for i, scenario in enumerate(scenarios):
        parts.setdefault(tuple(np.shape(x) for x in jax.tree.leaves(scenario)), []).append(i)
    return list(parts.values()) or [[]]


def build_scenarios(groups, seed=0, cruise_speed=None):
    """(stacked scenarios [N], ids [(task, town, weather, index)]) for suite groups, the expert
    cruising at `cruise_speed` km/h (None: the default, 10)."""
    ids = suites.episode_ids(groups)
    scenarios = [sim_scenarios.with_cruise_speed(suites.episode_scenario(i, seed), cruise_speed) for i in ids]
    return jax.tree.map(jnp.asarray, sim_scenarios.stack(scenarios)), ids


@jax.jit
def _reset_slot(states, slot, key, scenario):
    """states [B] with slot `slot` reset to a new episode (same shapes: no recompilation)."""
    new = env.reset(key, scenario)
    take = jnp.arange(states.step.shape[0]) == slot
    return jax.tree.map(
        lambda old, n: jnp.where(take.reshape(-1, *([1] * n.ndim)), n[None], old), states, new
    )


def drive_continuous(
    policy, params, ids, scenarios, keys, slots=64, chunk=CHUNK, shard=True, on_results=None
):
    """Drives episodes with continuous batching; returns (results in the order of ids, stats).

    scenarios: one Scenario (numpy leaves) per episode; keys [N] PRNG keys.
    `slots` episodes run at once (fewer if there are fewer episodes; with
    several devices and shard=True, a multiple of the device count, split
    across them); episodes start in the order given, so give the longest
    first. An episode's result is the one it has driven alone: the simulator
    is deterministic given its key, and a finished episode's state is frozen
    until its slot is read and refilled. on_results(list of results) is
    called after each chunk in which episodes finished.
    stats: episodes, frames (steps driven by the episodes), slot_frames (steps
    computed, idle slots included), wall_s, steady_frames_per_s (slot frames/s
    after the first, compiling chunk).
    """
    start = time.perf_counter()
    num = len(ids)
    if num == 0:
        return [], {"episodes": 0, "frames": 0, "slot_frames": 0, "wall_s": 0.0, "steady_frames_per_s": None}
    mesh = parallel.data_mesh()
    devices = mesh.devices.size if shard else 1
    slots = -(-min(slots, num) // devices) * devices
    # Spare slots (fewer episodes than slots) start on a copy of the last episode, never read.
    first = [min(i, num - 1) for i in range(slots)]
    batch = jax.tree.map(jnp.asarray, sim_scenarios.stack([scenarios[i] for i in first]))
    batch_keys = keys[np.asarray(first)]
    if devices > 1:
        batch, batch_keys = jax.device_put((batch, batch_keys), parallel.batch_sharding(mesh))
    states = jax.jit(jax.vmap(env.reset))(batch_keys, batch)
    running = [i if i < num else None for i in range(slots)]  # episode of each slot
    waiting = iter(range(slots, num))
    results = [None] * num
    chunks, steady_start = 0, None
    while any(e is not None for e in running):
        states, _ = _drive_chunk(policy, params, states, chunk)
        outcome = jax.device_get(_outcome(states))
        chunks += 1
        if chunks == 1:  # the first chunk carries the compilation
            steady_start = time.perf_counter()
        finished = []
        for slot, episode in enumerate(running):
            if episode is None or not outcome["done"][slot]:
                continue
            results[episode] = _result(outcome, slot, ids[episode])
            finished.append(results[episode])
            running[slot] = next(waiting, None)
            if running[slot] is not None:
                new = jax.tree.map(jnp.asarray, scenarios[running[slot]])
                states = _reset_slot(states, slot, keys[running[slot]], new)
        if finished and on_results is not None:
            on_results(finished)
    end = time.perf_counter()
    slot_frames = chunks * chunk * slots
    stats = {
        "episodes": num,
        "slots": slots,
        "chunk": chunk,
        "frames": int(sum(r["steps"] for r in results)),
        "slot_frames": slot_frames,
        "wall_s": end - start,
        "steady_frames_per_s": ((chunks - 1) * chunk * slots / (end - steady_start) if chunks > 1 else None),
    }
    return results, stats


def episode_keys(ids, seed=0):
    """A PRNG key per episode, a function of the episode's identity only (resumable, shardable)."""
    base = jax.random.PRNGKey(seed)
    keys = [
        jax.random.fold_in(jax.random.fold_in(base, zlib.crc32(f"{t}/{town}".encode()) % 2**31), w * 1000 + i)
        for t, town, w, i in ids
    ]
    return jnp.stack(keys)
