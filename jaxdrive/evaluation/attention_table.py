"""The attention lever table: one row per run, from each run's eval/attention.json and metrics.jsonl.

    python -m jaxdrive.evaluation.attention_table --out=table.md \
        "base=workdirs/probes/base:the default, 400 steps" ...

Each argument is NAME=WORKDIR:DESCRIPTION. The development set's successes
(WORKDIR/dev/results.json, where the run was driven on it). Per head (follow, left, right,
straight, on the frames of its own command): entropy, input dependence and
top share on held-out frames; the pointing game on the expert's drives (the
follow head's road ahead beside the best constant box, and the route agent
over all heads' frames); the claims that pass on the model's own drives (the
expert's where there are none).
"""

import json
from pathlib import Path

import numpy as np

from jaxdrive import commands as commands_lib

CLAIMS = ("a_sides", "b_junctions", "c_search", "d_straight")


def training(workdir):
    """(images seen, training wall seconds, mean steering loss of the last 5 logs) from metrics.jsonl."""
    images, seconds, last, losses = 0, 0.0, 0, []
    for line in (Path(workdir) / "metrics.jsonl").read_text().splitlines():
        record = json.loads(line)
        if record.get("kind") != "train":
            continue
        rate = max(record["steps_per_s"], 1e-9)
        seconds += (record["step"] - last) / rate
        images += (record["step"] - last) * record["images_per_s"] / rate
        last = record["step"]
        losses.append(record["loss"])
    return int(round(images)), seconds, float(np.mean(losses[-5:])) if losses else float("nan")


def _per_head(heads, key, digits=2):
    values = [heads[h].get(key) if heads[h].get("frames") else None for h in commands_lib.HEAD_NAMES]
    values = [v["mean"] if isinstance(v, dict) else v for v in values]
    return " / ".join("-" if v is None else f"{v:.{digits}f}" for v in values)


def _rate(entry):
    return "-" if not entry or entry.get("mean") is None else f"{entry['mean']:.2f}"


def summary_cells(report):
    """The measures of one `attention_game.evaluate` report, as table cells (see SUMMARY_HEADER)."""
    held = report["held_out"]["heads"]
    drives = report.get("own_drives") or report["expert_drives"]
    follow = report["expert_drives"]["heads"]["follow"]["pointing_road_ahead"]
    agent = [report["expert_drives"]["heads"][h]["pointing_route_agent"] for h in commands_lib.HEAD_NAMES]
    hit = sum(a["attention"]["mean"] * a["frames"] for a in agent if a.get("frames"))
    chance = sum(a["chance"]["mean"] * a["frames"] for a in agent if a.get("frames"))
    frames = sum(a["frames"] for a in agent if a.get("frames"))
    passed = "".join(c[0] for c in CLAIMS if drives["claims"][c]["passes"]) or "none"
    return [
        _per_head(held, "entropy"),
        _per_head(held, "input_dependence"),
        _per_head(held, "top_share"),
        f"{_rate(follow.get('attention'))} ({_rate(follow.get('best_constant'))})",
        f"{hit / frames:.2f} ({chance / frames:.2f}, {frames} fr.)" if frames else "-",
        passed,
    ]


SUMMARY_HEADER = [
    "entropy, nats (F / L / R / S)",
    "input dependence",
    "top share",
    "road ahead, follow (best constant box)",
    "route agent (chance)",
    "claims passed",
]


def development(workdir):
    """'successes / episodes' of the run's development-set drive (WORKDIR/dev/results.json), or '-'."""
    path = Path(workdir) / "dev" / "results.json"
    if not path.exists():
        return "-"
    tasks = json.loads(path.read_text())["conditions"].values()
    cells = [c for task in tasks for c in task.values()]
    wins = sum(round(c["success"] * c["episodes"] / 100) for c in cells)
    return f"{wins} / {sum(c['episodes'] for c in cells)}"


def row(name, description, report, images, seconds, loss, dev="-"):
    """One markdown row of the table for a run's attention.json dict."""
    cells = [name, description, dev, f"{images / 1000:.0f}k", f"{seconds / 60:.0f} min", f"{loss:.4f}"]
    cells += summary_cells(report)
    return "| " + " | ".join(cells) + " |"


_COLUMNS = ["run", "lever", "development set", "images seen", "train wall", "steer loss (last 50 steps)"]
_COLUMNS += SUMMARY_HEADER
HEADER = "| " + " | ".join(_COLUMNS) + " |\n|" + " --- |" * len(_COLUMNS)


def table(runs):
    """runs: [(name, workdir, description)] -> the markdown table."""
    rows = []
    for name, workdir, description in runs:
        report = json.loads((Path(workdir) / "eval" / "attention.json").read_text())
        rows.append(row(name, description, report, *training(workdir), development(workdir)))
    return "\n".join([HEADER, *rows]) + "\n"


PARTS = {
    "held_out": "held-out validation frames",
    "expert_drives": "the expert's closed-loop drives",
    "own_drives": "the model's own closed-loop drives",
}


def _ci(entry, digits=2):
    if not entry or entry.get("mean") is None:
        return "-"
    ci = entry.get("ci95")
    return f"{entry['mean']:.{digits}f}" + (f" ± {ci:.{digits}f}" if ci is not None and ci == ci else "")


def _pointing_cell(entry):
    if not entry or not entry.get("frames"):
        return "-"
    where = entry.get("attention_where_constant_misses")
    misses = f"; {_ci(where)} on its {entry['constant_misses']} misses" if where else ""
    return (
        f"{_ci(entry['attention'])} (chance {_rate(entry['chance'])}, box {entry['best_constant_box']} "
        f"{_rate(entry['best_constant'])}{misses}; {entry['frames']} fr.)"
    )


def _mass_cell(entry):
    if not entry or not entry.get("frames"):
        return "-"
    return (
        f"{_ci(entry['mass'], 3)} ({entry['times_chance']:.1f}x chance {entry['chance']['mean']:.3f}, "
        f"box {entry['best_constant_box']} {entry['best_constant']['mean']:.3f}; {entry['frames']} fr.; "
        f"{'passes' if entry['passes'] else 'fails'})"
    )


def _head_rows(heads):
    rows = []
    for name in commands_lib.HEAD_NAMES:
        e = heads[name]
        if not e.get("frames"):
            rows.append(f"| {name} | 0 | - | - | - | - | - | - | - | - |")
            continue
        rows.append(
            f"| {name} | {e['frames']} | {_ci(e['entropy'])} | {e['input_dependence']:.2f} | "
            f"{e['top_share']:.2f} (box {e['most_common_top_box']}) | "
            f"{_ci(e['centroid_x'])}, {_ci(e['centroid_y'])} | {_ci(e['spread'], 3)} | "
            f"{_pointing_cell(e.get('pointing_road_ahead'))} | "
            f"{_pointing_cell(e.get('pointing_route_agent'))} | {_mass_cell(e.get('route_agent_mass'))} |"
        )
    return rows


def _claim_rows(claims):
    a, b, c, d = (claims[k] for k in CLAIMS)
    corr = b["centroid_x_vs_junction_x"]
    r = "-" if corr["r"] is None else f"{corr['r']:.2f}"
    return [
        "| claim | measured | passes |",
        "| --- | --- | --- |",
        f"| (a) sides | left head's centroid x {_ci(a['left']['centroid_x'])} ({a['left']['frames']} fr.), "
        f"right head's {_ci(a['right']['centroid_x'])} ({a['right']['frames']} fr.) | {a['passes']} |",
        f"| (b) junctions | centroid x vs the junction's x: r = {r}, slope {b['slope_x']:.2f} "
        f"({b['frames']} approach fr.) | {b['passes']} |",
        f"| (c) search | road mass above chance: left {_ci(c['left']['road_mass_minus_chance'])}, right "
        f"{_ci(c['right']['road_mass_minus_chance'])}; spread minus approach: left "
        f"{_ci(c['left']['spread_minus_approach'], 3)}, right {_ci(c['right']['spread_minus_approach'], 3)} "
        f"({c['frames']} fr.) | {c['passes']} |",
        f"| (d) straight | right-sidewalk mass above chance {_ci(d['right_sidewalk_mass_minus_chance'])}, "
        f"marking mass above chance {_ci(d['marking_mass_minus_chance'])} ({d['frames']} fr.) | "
        f"{d['passes']} |",
    ]


def markdown(report):
    """Lines of Markdown for one `attention_game.evaluate` report (faithfulness.md's attention section)."""
    lines = [
        "## What the attention shows",
        "",
        'Each head on the frames of its own command (docs/design.md, "What the attention shows"): entropy '
        "(nats; uniform is 3.87), input dependence H(mean alpha) - mean H(alpha), the share of frames on "
        "the most common top box, the centroid (x, y in frame widths and heights) and spread, and the "
        "pointing game beside chance and the best constant box; the route agent's mass is the attention's "
        "share on its pixels, each box's weight spread evenly over the box, beside chance and the best "
        "constant box.",
        "",
    ]
    header = (
        "| head | frames | entropy | input dependence | top share | centroid x, y | spread | road ahead | "
        "route agent | route agent mass |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    )
    for part, title in PARTS.items():
        if part not in report:
            continue
        lines += [
            f"### On {title} ({report[part]['frames']} frames)",
            "",
            header,
            *_head_rows(report[part]["heads"]),
            "",
        ]
        if "claims" in report[part]:
            lines += ["The paper's claims:", "", *_claim_rows(report[part]["claims"]), ""]
        if "braking" in report[part]:
            lines += [*_braking_rows(report[part]["braking"]), ""]
    return lines


def _braking_rows(b):
    """The braking model's attention on the road user it slows for (`attention_game.braking_report`)."""
    rows = [
        f"When the model slows down ({b['slowing_frames']} frames; the road user on the route is in view "
        f"in {b['route_agent_frames']}), the share of its head's attention on that road user's pixels "
        f"(pass: at least {b['pass_times_chance']:g}x chance and above the best constant box; "
        f"passes: {b['passes']}):",
        "",
        "| road user in view, and | frames | attention mass | chance | best constant box | x chance |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, title in (("slowing", "the model slows"), ("not_slowing", "it does not")):
        e = b[name]
        if not e.get("frames"):
            rows.append(f"| {title} | 0 | - | - | - | - |")
            continue
        rows.append(
            f"| {title} | {e['frames']} | {_ci(e['mass'], 3)} | {_ci(e['chance'], 3)} | "
            f"box {e['best_constant_box']} {_ci(e['best_constant'], 3)} | {e['times_chance']:.1f} |"
        )
    return rows


def main(argv):
    from absl import flags

    runs = []
    for arg in argv[1:]:
        name, sep, rest = arg.partition("=")
        workdir, sep2, description = rest.partition(":")
        if not (sep and sep2):
            raise ValueError(f"{arg!r}: expected NAME=WORKDIR:DESCRIPTION")
        runs.append((name, workdir, description))
    text = table(runs)
    if flags.FLAGS.out:
        Path(flags.FLAGS.out).write_text(text)
    print(text)


if __name__ == "__main__":
    from absl import flags

    from jaxdrive import errors

    flags.DEFINE_string("out", None, "Markdown file to write (default: print only).")
    errors.run(main)
