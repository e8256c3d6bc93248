"""`make bench`: speed of the paper's model and its surroundings, as JSON and a table.

    python -m benchmarks.run [--only=model,conv,roi,matmul,input,sim,eval] [--rounds=N]
                             [--no-torch] [--no-bf16] [--plain-xla]

Writes benchmarks/results/<machine>_<UTC time>/<part>.json and summary.json
there, and prints one table. JAX runs with the XLA flags the library sets on import
(`jaxdrive.runtime`) unless --plain-xla. The PyTorch reference
(benchmarks/torch_reference.py, the optional `bench` dependency group) is
timed in the same process, alternating with JAX, so its ratio holds on a
shared machine; without torch its column is skipped with a note.
"""

import argparse
import importlib
import importlib.util
import json
import os
import re
import time
import traceback
from pathlib import Path

RESULTS = Path(__file__).parent / "results"
PARTS = ("matmul", "model", "profile", "conv", "roi", "input", "sim", "eval")


def _parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", default=",".join(PARTS), help=f"comma list of {PARTS}")
    p.add_argument("--experiment", default="paper", help="experiments/<name>.py to benchmark")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds (JAX vs PyTorch)")
    p.add_argument("--steps-per-round", type=int, default=2)
    p.add_argument("--no-torch", action="store_true", help="skip the PyTorch reference")
    p.add_argument("--no-bf16", action="store_true", help="skip the bfloat16 JAX model")
    p.add_argument("--plain-xla", action="store_true", help="XLA defaults, no configure_cpu()")
    args = p.parse_args(argv)
    args.only = [s for s in args.only.split(",") if s]
    unknown = set(args.only) - set(PARTS)
    if unknown:
        p.error(f"--only: unknown parts {sorted(unknown)}; expected some of {PARTS}")
    return args


def _have_torch():
    return importlib.util.find_spec("torch") is not None


def _device_info():
    import jax

    from jaxdrive.ops import conv

    d = jax.devices()[0]
    return {
        "backend": jax.default_backend(),
        "device_kind": d.device_kind,
        "device_count": jax.device_count(),
        "cpu": conv.cpu_name(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        # glibc's 2 MiB pages for large buffers (the Makefile's HUGETLB), for JAX and PyTorch alike.
        "glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""),
        "load_average_at_start": os.getloadavg(),
    }


def _part(name, run, notes):
    """run() of one part; None and a note if it fails (the other parts still run)."""
    try:
        return run()
    except Exception as e:
        notes.append(f"{name}: failed ({type(e).__name__}: {e}), skipped")
        traceback.print_exc()
        return None


def run_folder(device, started):
    """benchmarks/results/<machine>_<UTC time>/: where this run's files go.

    The machine is the accelerator's kind, or the CPU's model and core count,
    e.g. 'intel-xeon-2cpu_2026-12-13T2312Z'.
    """
    if device["backend"] == "cpu":
        words = re.sub(r"\(r\)|\(tm\)|@.*|\b(processor|cpu)\b", " ", device["cpu"].lower()).split()
        machine = "-".join(words + [f"{device['cpu_count']}cpu"])
    else:
        machine = f"{device['device_count']}x-{device['device_kind'].lower()}"
    machine = re.sub(r"[^a-z0-9.-]+", "-", machine).strip("-")
    stamp = started.replace(":", "")[: len("2026-12-13T2312")] + "Z"
    return RESULTS / f"{machine}_{stamp}"


def _find(d, *keys, default=None):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def table(summary):
    """The printed table: one row per measurement."""
    rows = []
    peak = _find(summary, "matmul", "peak_fp32_gflop_per_s")
    peak16 = _find(summary, "matmul", "peak_bf16_gflop_per_s")
    model = summary.get("model") or {}
    for name, t in (model.get("timings") or {}).items():
        ratio = _find(model, "ratio_vs_torch", name)
        gfs = t["gflop_per_s"]
        p = peak16 if "bf16" in name or "bfloat16" in name else peak
        rows.append((
            f"model {name} (batch {model['batch_size']})",
            f"{t['images_per_s']:.1f} img/s (best {t['best_images_per_s']:.1f})",
            f"{gfs:.0f} GFLOP/s" + (f" = {100 * gfs / p:.0f}% of matmul" if p else ""),
            f"x{ratio:.2f} vs torch" if ratio else "",
        ))  # fmt: skip
    for dtype, c in (model.get("compile_s") or {}).items():
        rows.append((f"compile {dtype}", ", ".join(f"{k} {v:.1f} s" for k, v in c.items()), "", ""))
    if "bf16_effect" in model:
        e = model["bf16_effect"]
        rows.append((
            "bf16 vs fp32 outputs",
            f"max |d steer| {e['steer_max_abs_diff']:.2e} (rms steer {e['steer_rms_fp32']:.2e})",
            f"grad cosine {e['grad_cosine']:.4f}",
            f"max |d alpha| {e['attention_max_abs_diff']:.1e}",
        ))  # fmt: skip
    if "torch" in model:
        rows.append(("torch reference", f"torch {model['torch']['version']}, "
                     f"{model['torch']['threads']} threads",
                     f"max |steer - jax| {model['torch']['max_abs_steer_diff_vs_jax']:.1e}", ""))
    prof = _find(summary, "profile", "train") or {}
    if "by_category" in prof:
        rows.append((f"train step profile (batch {summary['profile']['batch_size']})",
                     f"wall {prof['step_wall_ms']:.0f} ms", f"ops busy {prof['ops_busy_ms']:.0f} ms", ""))
        for cat, v in prof["by_category"].items():
            rows.append((f"  {cat}", f"{v['ms']:.0f} ms", f"{v['percent']:.1f}%", ""))
    elif "error" in prof:
        rows.append(("train step profile", prof["error"], "", ""))
    if summary.get("conv"):
        from benchmarks import bench_conv

        rows += bench_conv.rows(summary["conv"])
    r = summary.get("roi")
    if r:
        rows.append((f"roi pool (batch {summary.get('batch')})", f"fwd {r['forward_ms']:.2f} ms",
                     f"fwd+bwd {r['forward_backward_ms']:.2f} ms",
                     f"argmax grad: fwd+bwd {r['forward_backward_argmax_ms']:.2f} ms"))
    mm = summary.get("matmul") or {}
    for k, v in mm.items():
        if isinstance(v, dict):
            rows.append((f"matmul {k} {v['n']}^3", f"{v['gflop_per_s']:.0f} GFLOP/s",
                         f"best {v['best_gflop_per_s']:.0f}", ""))
    inp = summary.get("input")
    if inp:
        for w, r in (inp.get("pipeline") or {}).items():
            rows.append((f"input pipeline {w}", f"{r['no_augment']['images_per_s']:.0f} img/s",
                         f"with augment {r['with_augment']['images_per_s']:.0f} img/s", ""))
    sim = summary.get("sim")
    if sim:
        for k, v in sim.items():
            if k.startswith("batch_") and isinstance(v, dict):
                rate = {n: r.get("frames_per_s", r.get("steps_per_s")) for n, r in v.items()
                        if isinstance(r, dict)}
                rows.append((f"sim {k.replace('_', ' ')}",
                             ", ".join(f"{n} {r:.0f}/s" for n, r in rate.items() if r), "", ""))
    ev = summary.get("eval")
    if ev:
        for k, v in ev.items():
            if isinstance(v, (int, float)):
                rows.append((f"closed-loop eval {k}", f"{v:.2f}", "", ""))
    widths = [max(len(r[i]) for r in rows) if rows else 0 for i in range(4)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    dev = summary["device"]
    head = (f"device: {dev['device_kind']} ({dev['backend']}, {dev['cpu']}, "
            f"{dev['cpu_count']} CPUs)"
            f", load at start {tuple(round(x, 1) for x in dev['load_average_at_start'])}\n"
            f"XLA_FLAGS: {dev['xla_flags'] or '(none)'}")
    return "\n".join([head, *lines, *(f"note: {n}" for n in summary["notes"])])


def main(argv=None):
    args = _parse(argv)
    notes = []
    if args.plain_xla:  # jaxdrive.runtime.OPT_OUT, set before jaxdrive's import sets the flags
        os.environ["JAXDRIVE_CPU_FLAGS"] = "0"
    config = importlib.import_module(f"experiments.{args.experiment}").get_config()
    with_torch = not args.no_torch and _have_torch()
    if not args.no_torch and not with_torch:
        notes.append("torch not installed: PyTorch column skipped (pip install the 'bench' group)")
    summary = {"device": _device_info(), "batch": args.batch, "notes": notes,
               "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    from benchmarks import bench_model, matmul_peak

    parts = {
        "matmul": lambda: matmul_peak.run(with_torch=with_torch),
        "model": lambda: bench_model.run(
            config, args.batch, args.rounds, args.steps_per_round, with_torch, not args.no_bf16
        ),
        "profile": lambda: importlib.import_module("benchmarks.profile_step").run(config, args.batch),
        "conv": lambda: importlib.import_module("benchmarks.bench_conv").run(
            config, args.batch, args.rounds, args.steps_per_round, with_torch=with_torch
        ),
        "roi": lambda: bench_model.roi_pool_op(bench_model._spec(config), args.batch),
        "input": lambda: importlib.import_module("benchmarks.bench_input").run(),
        "sim": lambda: importlib.import_module("benchmarks.bench_sim").run(),
        "eval": lambda: importlib.import_module("benchmarks.bench_eval").run(config),
    }
    for name in PARTS:
        if name in args.only:
            summary[name] = _part(name, parts[name], notes)
    if "matmul" in args.only and "model" in args.only and summary["matmul"]:
        # The peak again after the model: how much the machine's load moved meanwhile.
        summary["matmul"] = {**summary["matmul"], **{
            f"after_{k}": v for k, v in matmul_peak.run(with_torch=with_torch).items()
            if k.startswith("peak")}}  # fmt: skip
    folder = run_folder(summary["device"], summary["started"])
    folder.mkdir(parents=True, exist_ok=True)
    for name in PARTS:
        if summary.get(name) is not None:
            (folder / f"{name}.json").write_text(json.dumps(summary[name], indent=2, default=float))
    text = table(summary)
    summary["table"] = text.splitlines()
    (folder / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    print(text)
    print(f"results: {folder}")


if __name__ == "__main__":
    main()
