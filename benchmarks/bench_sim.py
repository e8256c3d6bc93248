"""Simulator speed: rendered frames/s and environment steps/s, for 1 and 64 episodes.

Times, on whatever device JAX has (all jitted, compilation excluded):
- render: `env.observe_batch` alone (88 x 200 frames), as the closed loop and the
  collector render; render_vmap: `env.observe` vmapped over the batch;
  render_every_box: as render, with every ray traced against every box (no
  culling; the same frames), for the culling's gain in the same run;
- env: `env.step` driven by the expert, with traffic (navigation_dynamic, town1), no rendering;
- collect: what the collector does per frame (expert + noise + observe + step);
and estimates the time to collect 100,000 frames at the batch-64 collect rate.
Prints the results as JSON (`make bench` files them with the others).

    python -m benchmarks.bench_sim
"""

import json
import os
import platform
import time

STEPS = 50  # steps per timed scan


def _scenarios(batch):
    import jax
    import jax.numpy as jnp

    from jaxdrive.sim import scenarios

    b = scenarios.benchmark("navigation_dynamic", "town1", 1)
    reps = -(-batch // b.town.shape[0])
    return jax.tree.map(lambda x: jnp.concatenate([x] * reps)[:batch], b)


def _timed(fn, *args, repeats=3):
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best, compile_s


def _bench(batch):
    import jax
    import jax.numpy as jnp

    from jaxdrive.sim import collect, env, expert

    scen = _scenarios(batch)
    keys = jax.random.split(jax.random.key(0), batch)
    states = jax.jit(jax.vmap(env.reset))(keys, scen)
    # Drive a little first, so the frames and the traffic are typical.
    states, _ = jax.jit(jax.vmap(lambda s: env.rollout(expert.policy, s, 30)))(states)

    def every_box(s):  # the full trace, no culling: the same frames
        return env.observe_batch(s, cull=False)

    def render_scan(s, observe):
        # observe: env.observe (vmapped over the batch outside) or env.observe_batch (the
        # batch at once, as the closed loop and the collector render it).
        def body(s, _):
            frame = observe(s)
            # The camera moves (or XLA would hoist the frame out of the loop) and a
            # checksum of every pixel is kept (or it would skip unused pixels).
            ahead = jnp.stack([jnp.cos(s.heading), jnp.sin(s.heading)], -1)
            s = s.replace(position=s.position + 0.3 * ahead, step=s.step + 1)
            return s, frame.astype(jnp.int32).sum()

        return jax.lax.scan(body, s, None, length=STEPS)[1]

    def env_scan(s):
        return env.rollout(expert.policy, s, STEPS)[0].position

    def collect_scan(s, n):
        _, _, rgb, targets = collect.batch_chunk(s, n, STEPS)
        return rgb, targets

    noises = jax.vmap(collect.noise_init)(keys)
    out = {}
    for name, fn, args in (
        ("render_vmap", jax.jit(jax.vmap(lambda s: render_scan(s, env.observe))), (states,)),
        ("render", jax.jit(lambda s: render_scan(s, env.observe_batch)), (states,)),
        ("render_every_box", jax.jit(lambda s: render_scan(s, every_box)), (states,)),
        ("env", jax.jit(jax.vmap(env_scan)), (states,)),
        ("collect", jax.jit(collect_scan), (states, noises)),
    ):
        dt, compile_s = _timed(fn, *args)
        rate = batch * STEPS / dt
        key = "frames_per_s" if name != "env" else "steps_per_s"
        out[name] = {key: rate, "seconds_per_scan": dt, "compile_s": compile_s}
    return out


def run():
    """Returns the measurements as a dict (see the module docstring)."""
    import jax

    results = {
        "device": str(jax.devices()[0]),
        "platform": platform.platform(),
        "frame": [88, 200, 3],
        "steps_per_scan": STEPS,
        # Other jobs share the CPU: the load average says how much they slowed these numbers.
        "load_average_1min": os.getloadavg()[0],
    }
    for batch in (1, 64):
        results[f"batch_{batch}"] = _bench(batch)
    rate = results["batch_64"]["collect"]["frames_per_s"]
    results["collect_100k_frames_estimate_s"] = 100_000 / rate
    results["target_frames_per_s_batch"] = 100.0
    results["meets_target"] = results["batch_64"]["render"]["frames_per_s"] >= 100.0
    return results


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
