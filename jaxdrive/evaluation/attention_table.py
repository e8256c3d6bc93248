"""The attention lever table: one row per run, from each run's eval/attention.json and metrics.jsonl.

    python -m jaxdrive.evaluation.attention_table --out=table.md \
        "base=workdirs/probes/base:the default, 400 steps" ...

Each argument is NAME=WORKDIR:DESCRIPTION. Per head (follow, left, right,
straight, on the frames of its own command): entropy, input dependence and
top share on held-out frames; the pointing game on the expert's drives (the
follow head's road ahead beside the best constant box, and the route agent
over all heads' frames); the claims that pass.
"""

import json
from pathlib import Path

from jaxdrive import commands as commands_lib

CLAIMS = ("a_sides", "b_junctions", "c_search", "d_straight")


def training(workdir):
    """(images seen, training wall seconds) from a run's metrics.jsonl train records."""
    steps, seconds, batch = 0, 0.0, None
    last = 0
    for line in (Path(workdir) / "metrics.jsonl").read_text().splitlines():
        record = json.loads(line)
        if record.get("kind") != "train":
            continue
        step = record["step"]
        seconds += (step - last) / max(record["steps_per_s"], 1e-9)
        batch = record["images_per_s"] / max(record["steps_per_s"], 1e-9)
        steps, last = step, step
    return int(round(steps * (batch or 0))), seconds


def _per_head(heads, key, digits=2):
    values = [heads[h].get(key) if heads[h].get("frames") else None for h in commands_lib.HEAD_NAMES]
    values = [v["mean"] if isinstance(v, dict) else v for v in values]
    return " / ".join("-" if v is None else f"{v:.{digits}f}" for v in values)


def _rate(entry):
    return "-" if not entry or entry.get("mean") is None else f"{entry['mean']:.2f}"


def row(name, description, report, images, seconds):
    """One markdown row of the table for a run's attention.json dict."""
    held = report["held_out"]["heads"]
    drives = report["expert_drives"]
    follow = drives["heads"]["follow"]["pointing_road_ahead"]
    agent = [drives["heads"][h]["pointing_route_agent"] for h in commands_lib.HEAD_NAMES]
    hit = sum(a["attention"]["mean"] * a["frames"] for a in agent if a.get("frames"))
    chance = sum(a["chance"]["mean"] * a["frames"] for a in agent if a.get("frames"))
    frames = sum(a["frames"] for a in agent if a.get("frames"))
    claims = drives["claims"]
    passed = "".join(c[0] for c in CLAIMS if claims[c]["passes"]) or "none"
    cells = [
        name,
        description,
        f"{images / 1000:.0f}k",
        f"{seconds / 60:.0f} min",
        _per_head(held, "entropy"),
        _per_head(held, "input_dependence"),
        _per_head(held, "top_share"),
        f"{_rate(follow.get('attention'))} ({_rate(follow.get('best_constant'))})",
        f"{hit / frames:.2f} ({chance / frames:.2f}, {frames} fr.)" if frames else "-",
        passed,
    ]
    return "| " + " | ".join(cells) + " |"


HEADER = (
    "| run | lever | images seen | train wall | entropy, nats (F / L / R / S) | input dependence | "
    "top share | road ahead, follow (best constant box) | route agent (chance) | claims passed |\n"
    "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
)


def table(runs):
    """runs: [(name, workdir, description)] -> the markdown table."""
    rows = []
    for name, workdir, description in runs:
        report = json.loads((Path(workdir) / "eval" / "attention.json").read_text())
        rows.append(row(name, description, report, *training(workdir)))
    return "\n".join([HEADER, *rows]) + "\n"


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
