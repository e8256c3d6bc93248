"""`make report`: every finished run of a sweep -> report.md with tables and pictures.

  python -m jaxdrive.report --sweep=paper_tables [--root=workdirs/sweeps] [--suite=corl2017]

Writes ROOT/<sweep>/report/report.md beside curves.png (training and
validation loss), success.png (success by task and condition) and one
attention figure per model (its Figure 5 grid).
"""

import json
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxdrive.evaluation import metrics  # noqa: E402
from jaxdrive.evaluation import paper_results as paper  # noqa: E402


def finished_runs(sweep_dir, suite):
    """[(name, run record, results dict)] of runs with closed-loop results, in sweep order."""
    runs = []
    for record_path in sorted(Path(sweep_dir).glob("*/run.json")):
        record = json.loads(record_path.read_text())
        results = record_path.parent / "eval" / suite / "results.json"
        if results.exists():
            runs.append((record["name"], record, json.loads(results.read_text())))
    return runs


def _curves(sweep_dir, runs, path):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, _, _ in runs:
        lines = (Path(sweep_dir) / name / "metrics.jsonl").read_text().splitlines()
        rows = [json.loads(x) for x in lines]
        for ax, kind in zip(axes, ("train", "validation"), strict=False):
            pts = [(r["step"], r["loss"]) for r in rows if r["kind"] == kind and "loss" in r]
            if pts:
                ax.plot(*zip(*pts, strict=False), marker="." if kind == "validation" else None, label=name)
    for ax, title in zip(axes, ("training loss (MSE)", "validation loss (MSE)"), strict=False):
        ax.set_title(title)
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _success_bars(runs, path):
    cells = [
        (c, t)
        for c in paper.CONDITIONS
        for t in paper.TASKS
        if any(t in r["conditions"].get(c, {}) for _, _, r in runs)
    ]
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(cells) + 2), 4))
    width = 0.8 / max(len(runs), 1)
    for i, (name, _, results) in enumerate(runs):
        values = [results["conditions"].get(c, {}).get(t, {}).get("success", 0.0) for c, t in cells]
        ax.bar(np.arange(len(cells)) + i * width, values, width, label=name)
    ax.set_xticks(np.arange(len(cells)) + 0.4 - width / 2)
    ax.set_xticklabels([f"{paper.TASK_TITLES[t]}\n{c.replace('_', ' ')}" for c, t in cells], fontsize=7)
    ax.set_ylabel("success %")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _comparison_table(runs):
    lines = [
        "| Condition | Task | "
        + " | ".join(n for n, _, _ in runs)
        + " | paper Ours (CARLA) | paper no Att. (CARLA) |",
        "| --- | --- |" + " --- |" * (len(runs) + 2),
    ]
    for c in paper.CONDITIONS:
        for t in paper.TASKS:
            vals = [r["conditions"].get(c, {}).get(t, {}).get("success") for _, _, r in runs]
            if all(v is None for v in vals):
                continue
            cells = ["-" if v is None else f"{v:.0f}" for v in vals]
            lines.append(
                f"| {paper.CONDITION_TITLES[c]} | {paper.TASK_TITLES[t]} | "
                + " | ".join(cells)
                + f" | {paper.TABLE_4['attention'][c][t]} | {paper.TABLE_4['no_attention'][c][t]} |"
            )
    avg = ["-" if r["average_success"] is None else f"{r['average_success']:.0f}" for _, _, r in runs]
    lines.append(
        "| **Average** | all | "
        + " | ".join(avg)
        + f" | {paper.TABLE_3_AVERAGE['attention']} | {paper.TABLE_3_AVERAGE['no_attention']} |"
    )
    return "\n".join(lines)


def write_report(sweep, root="workdirs/sweeps", suite="corl2017"):
    """Writes ROOT/<sweep>/report/report.md (and its pictures); returns its path."""
    sweep_dir = Path(root) / sweep
    out = sweep_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    runs = finished_runs(sweep_dir, suite)
    lines = [f"# Sweep `{sweep}`: {len(runs)} finished run(s), suite `{suite}`", ""]
    if not runs:
        lines.append(f"No run has closed-loop results yet: run `make sweep SWEEP={sweep}` first.")
        (out / "report.md").write_text("\n".join(lines) + "\n")
        return out / "report.md"
    lines += [
        "Success rates (%) in jaxdrive towns; the paper's columns are its CARLA numbers "
        "(Cultrera et al. 2020), for reference only.",
        "",
        "| Run | experiment | trained steps | average success % | device |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, record, results in runs:
        avg = results["average_success"]
        lines.append(
            f"| {name} | {record['experiment']} | {record.get('trained_step')} | "
            f"{'-' if avg is None else f'{avg:.0f}'} | {results.get('device', '-')} |"
        )
    lines += ["", "## Success by task and condition (paper Table 4 layout)", "", _comparison_table(runs), ""]
    if sweep == "ablation":
        summaries = {name: results for name, _, results in runs}
        lines += ["## Ablation (paper layout)", "", metrics.ablation_markdown(summaries), ""]
    _curves(sweep_dir, runs, out / "curves.png")
    _success_bars(runs, out / "success.png")
    lines += [
        "## Training curves",
        "",
        "![curves](curves.png)",
        "",
        "## Success by task and condition",
        "",
        "![success](success.png)",
        "",
        "## Attention (paper Figure 5 style: follow, left, right, straight)",
        "",
    ]
    for name, _, _ in runs:
        figure = sweep_dir / name / "eval" / suite / "explanations" / "figure5.png"
        if figure.exists():
            shutil.copyfile(figure, out / f"attention_{name}.png")
            lines += [f"### {name}", "", f"![attention {name}](attention_{name}.png)", ""]
        else:
            lines += [f"### {name}", "", "No attention figure (the model has no attention).", ""]
    (out / "report.md").write_text("\n".join(lines))
    return out / "report.md"


def main(argv):
    del argv
    from absl import flags

    f = flags.FLAGS
    print(f"Report: {write_report(f.sweep, f.root, f.suite)}")


if __name__ == "__main__":
    from absl import flags

    from jaxdrive import errors

    flags.DEFINE_string("sweep", None, "Sweep name.", required=True)
    flags.DEFINE_string("root", "workdirs/sweeps", "Where the sweep's runs are.")
    flags.DEFINE_string("suite", "corl2017", "Which suite's results to report.")
    errors.run(main)
