"""Where the train step's time goes: a per-op profile from `jax.profiler` (`make bench` part `profile`).

Traces a few compiled train steps (the paper's model, the bench batch) with
`jax.profiler.trace(create_perfetto_trace=True)` and reads the Perfetto JSON
it writes. XLA CPU records each thunk as an event `op` and a matching
`end: op`; ops run concurrently on the thread pool, so each instant of the
step's wall time is shared equally among the ops running then. The shares add
up to the time at least one op was running, and rank what to optimise.

Ops are grouped by kind (the HLO name without its number): `convolution` and
`conv_general_dilated` are convolutions (forward and the gradients XLA derived),
`transpose_copy_fusion`/`copy` are layout changes, mostly the transposes XLA
puts around the convolutions' weight gradients.
"""

import collections
import glob
import gzip
import json
import re
import tempfile

# Kinds of op, from the HLO name (without its ".N" suffix).
CATEGORIES = (
    ("convolution", re.compile(r"^(convolution|conv_general_dilated)")),
    ("transpose / copy", re.compile(r"transpose|^copy")),
    ("dot (attention, heads)", re.compile(r"^dot|dot_general")),
    ("gather / RoI pool", re.compile(r"gather|scatter|slice_maximum|maximum_transpose")),
    ("elementwise / other fusions", re.compile(r"fusion|^wrapped_|^ynn")),
)


def category(name):
    kind = name.split(".")[0]
    for label, pattern in CATEGORIES:
        if pattern.search(kind):
            return label
    return "other"


def op_spans(trace_events):
    """[(name, start_us, end_us)] of XLA ops, pairing each `op` event with its `end: op` event."""
    starts, ends = collections.defaultdict(list), collections.defaultdict(list)
    for e in trace_events:
        if e.get("ph") != "X" or e["name"].startswith("$"):
            continue
        if e["name"].startswith("end: "):
            ends[e["name"][5:]].append(e["ts"] + e["dur"])
        else:
            starts[e["name"]].append(e["ts"])
    spans = []
    for name, end_ts in ends.items():
        for s, t in zip(sorted(starts[name]), sorted(end_ts), strict=False):
            spans.append((name, s, t))
    return spans


def apportion(spans):
    """{name: microseconds}: each instant split equally among the ops running then."""
    points = sorted({t for _, s, e in spans for t in (s, e)})
    share = collections.defaultdict(float)
    if not points:
        return share
    boundaries = collections.defaultdict(lambda: ([], []))
    for i, (_, s, e) in enumerate(spans):
        boundaries[s][0].append(i)
        boundaries[e][1].append(i)
    active = set()
    for a, b in zip(points[:-1], points[1:], strict=True):
        opened, closed = boundaries[a]
        active.difference_update(closed)
        active.update(opened)
        if active:
            for i in active:
                share[spans[i][0]] += (b - a) / len(active)
    return share


def profile(step_fn, steps=2, top=25):
    """Per-op profile of `steps` calls of step_fn() (compiled and warmed up, blocking)."""
    import time

    import jax

    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            t0 = time.perf_counter()
            for _ in range(steps):
                step_fn()
            wall = (time.perf_counter() - t0) / steps  # traced steps run a little slower
        files = glob.glob(f"{d}/**/*.trace.json.gz", recursive=True)
        if not files:
            return {"error": "jax.profiler wrote no Perfetto trace"}
        with gzip.open(files[0]) as f:
            events = json.load(f)["traceEvents"]
    share = apportion(op_spans(events))
    busy = sum(share.values())
    if not busy:
        return {"error": "no XLA op events in the trace (op tracing not available on this backend)"}
    by_cat = collections.defaultdict(float)
    for name, us in share.items():
        by_cat[category(name)] += us
    ms = 1e-3 / steps
    return {
        "step_wall_ms": wall * 1e3,
        "ops_busy_ms": busy * ms,
        "by_category": {k: {"ms": v * ms, "percent": 100 * v / busy}
                        for k, v in sorted(by_cat.items(), key=lambda kv: -kv[1])},
        "top_ops": [{"op": n, "category": category(n), "ms": v * ms, "percent": 100 * v / busy}
                    for n, v in sorted(share.items(), key=lambda kv: -kv[1])[:top]],
    }


def run(config, batch_size=64, steps=2):
    from benchmarks import bench_model

    model = bench_model.JaxModel(config, bench_model.make_batch(bench_model._spec(config), batch_size))
    for _ in range(2):
        model.run_train()
    return {"batch_size": batch_size, "train": profile(model.run_train, steps)}
