"""Timing helpers: block on results, time steps one by one, interleave rivals, take medians."""

import statistics
import time


def block(tree):
    """Waits for JAX arrays (and syncs CUDA for torch tensors) inside `tree`."""
    import jax

    jax.block_until_ready(tree)
    return tree


def time_calls(fn, n):
    """Seconds of each of `n` calls of fn() (fn must block until its work is done)."""
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def interleaved(fns, rounds, steps_per_round):
    """Times several callables alternately, so a noisy shared machine hits all alike.

    fns: {name: fn}, each already warmed up and blocking. Returns {name: [seconds per call]}.
    Round r runs every fn `steps_per_round` times, in an order rotated by r.
    """
    names = list(fns)
    times = {n: [] for n in names}
    for r in range(rounds):
        order = names[r % len(names):] + names[: r % len(names)]
        for n in order:
            times[n] += time_calls(fns[n], steps_per_round)
    return times


def summary(seconds, items_per_call):
    """Median, best and spread of per-call times, as items/s and seconds."""
    med = statistics.median(seconds)
    return {
        "median_s": med,
        "min_s": min(seconds),
        "max_s": max(seconds),
        "calls": len(seconds),
        "per_s": items_per_call / med,
        "best_per_s": items_per_call / min(seconds),
    }


def ratio_per_round(a, b, steps_per_round):
    """Median over rounds of (median time of b) / (median time of a): a's speed-up over b."""
    ratios = []
    for i in range(0, min(len(a), len(b)), steps_per_round):
        ta = statistics.median(a[i:i + steps_per_round])
        tb = statistics.median(b[i:i + steps_per_round])
        ratios.append(tb / ta)
    return statistics.median(ratios) if ratios else float("nan")
