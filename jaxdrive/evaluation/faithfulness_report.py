"""faithfulness.{json,md}: the sections of `faithfulness` and of the pointing game, the PNG plots."""

import json
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from jaxdrive import commands as commands_lib
from jaxdrive.evaluation import attention_table, explain, faithfulness

ATTENDED_COLOUR, CAUSAL_COLOUR = (255, 220, 0), (255, 0, 255)


def _fmt(entry, digits=3):
    if entry is None or entry.get("mean") is None:
        return "undefined"
    ci = entry.get("ci95")
    return f"{entry['mean']:.{digits}f}" + (
        f" ± {ci:.{digits}f}" if ci is not None and np.isfinite(ci) else ""
    )


def markdown(report):
    """The report as Markdown: causal effects, curve areas, keep-top-k, entropy."""
    groups, orders = report["groups"], report["orders"]
    lines = [
        "# Faithfulness of the attention",
        "",
        f"{report['frames']} {report.get('source', 'validation')} frames, {report['seconds']:.0f} s. "
        "Every head is applied to every "
        "frame (columns follow/left/right/straight); `own` is each frame's dataset command. "
        "± is 1.96 standard errors over frames (frames of one drive are correlated, so these are "
        "optimistic).",
        "",
        *_causal_section(groups),
        *_curve_section(groups, orders),
        *_keep_top_k_section(groups["own"]["orders"], orders),
        *_entropy_section(groups),
        "Plots: deletion_insertion.png, attention_heatmaps.png, causal_vs_attended.png.",
        "",
    ]
    if "pointing_game" in report:
        lines += pointing_markdown(report["pointing_game"])
    if "attention" in report:
        lines += attention_table.markdown(report["attention"])
    return "\n".join(lines)


def _causal_section(groups):
    lines = [
        "## Causal effect per box (|Δsteer| when one box is removed)",
        "",
        "| group | variant | Spearman(alpha, effect) | undefined | top-attended = most causal (chance) "
        "| effect of top-attended box | of a random box | top − random |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for group, g in groups.items():
        for variant, c in g["causal"].items():
            lines.append(
                f"| {group} | {variant} | {_fmt(c['spearman'])} | {c['spearman_undefined_fraction']:.2f} "
                f"| {c['top_attended_is_most_causal']:.3f} ({c['chance']:.3f}) "
                f"| {_fmt(c['effect_top_attended'], 4)} | {_fmt(c['effect_random_box'], 4)} "
                f"| {_fmt(c['effect_top_minus_random'], 4)} |"
            )
    return lines + [
        "",
        "`attention`: alpha_i zeroed, the rest renormalised. `feature`: the pooled region r_i zeroed and the "
        "attention recomputed.",
        "",
    ]


def _curve_section(groups, orders):
    lines = [
        "## Deletion and insertion curves (regions zeroed in feature space)",
        "",
        "Areas over the removed (inserted) fraction 0..1. Deletion |Δsteer|: higher means the order finds "
        "the boxes the steer depends on sooner. Insertion |Δsteer|: lower is better.",
        "",
    ]
    keys = [
        ("deletion_auc_delta", "deletion |Δsteer|"),
        ("insertion_auc_delta", "insertion |Δsteer|"),
        ("deletion_auc_error", "deletion |steer − expert|"),
        ("insertion_auc_error", "insertion |steer − expert|"),
    ]
    for key, title in keys:
        shown = [grp for grp in groups if key in groups[grp]["orders"]["attention"]]
        lines += [
            f"### {title}",
            "",
            "| order | " + " | ".join(shown) + " |",
            "|---" * (len(shown) + 1) + "|",
        ]
        for name in orders:
            cells = []
            for grp in shown:
                o = groups[grp]["orders"][name]
                diff = o.get(f"{key}_minus_random")
                cells.append(_fmt(o[key], 4) + (f" (vs random {_fmt(diff, 4)})" if diff else ""))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _keep_top_k_section(own, orders):
    ks = list(own["attention"]["keep_top_k_delta"])
    lines = [
        "## Keep-top-k sufficiency (own command: only the k first boxes kept)",
        "",
        "| order | "
        + " | ".join(f"k={k} |Δsteer|" for k in ks)
        + " | "
        + " | ".join(f"k={k} error" for k in ks)
        + " |",
        "|---" * (2 * len(ks) + 1) + "|",
    ]
    for name in orders:
        d = [_fmt(own[name]["keep_top_k_delta"][k], 4) for k in ks]
        e = [_fmt(own[name]["keep_top_k_error"][k], 4) for k in ks]
        lines.append(f"| {name} | " + " | ".join(d + e) + " |")
    return lines + [""]


def _entropy_section(groups):
    lines = [
        "## Attention entropy per command (nats; uniform over 48 boxes is 3.871)",
        "",
        "| group | entropy | most often top-attended box | share of frames |",
        "| --- | --- | --- | --- |",
    ]
    lines += [
        f"| {grp} | {_fmt(g['entropy_nats'])} | {g['most_attended_box']['box']} "
        f"| {g['most_attended_box']['share_of_frames']:.3f} |"
        for grp, g in groups.items()
    ]
    return lines + [""]


def write_pointing_only(out_dir, game):
    """faithfulness.{json,md} of a model without attention: the saliency baselines' pointing game."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {"variant": "no_attention", **({"pointing_game": game} if game is not None else {})}
    lines = [
        "# Explanations of a model without attention",
        "",
        "No attention, so no box-level causal effects or deletion curves; the saliency baselines, "
        "pooled into the same 48 boxes as the attention models', play the pointing game.",
        "",
    ]
    lines += pointing_markdown(game) if game is not None else ["Pointing game skipped (0 frames)."]
    (out_dir / "faithfulness.json").write_text(json.dumps(report, indent=1))
    (out_dir / "faithfulness.md").write_text("\n".join(lines) + "\n")
    return report


def pointing_markdown(game):
    """The pointing game's section: per target, a table method x command of hit rates."""
    r = game["rules"]
    lines = [
        "## Pointing game (simulator ground truth)",
        "",
        f"{game['frames']} frames of the expert's drives ({len(game['episodes'])} episodes, one frame every "
        f"{game['every_steps']} steps), {game['seconds']:.0f} s. The share of frames whose top box (under "
        "the frame's own command) hits the target; `random` is the chance level (the share of the boxes "
        "that hit). road_ahead: road or lane-marking pixels whose ground lies at most "
        f"{r['ahead_distance_m']:g} m ahead and {r['ahead_half_width_m']:g} m either side of the car's axis; "
        f"a box hits when at least {r['road_box_share']:.0%} of its pixels are road ahead. route_agent: the "
        f"nearest vehicle or pedestrian within {r['on_route_m']:g} m of the next {r['route_ahead_m']:g} m of "
        f"the route; a box hits when it holds at least {r['agent_target_share']:.0%} of the agent's pixels "
        f"or at least {r['agent_box_share']:.0%} of its pixels are the agent. A frame counts for a target "
        f"with at least {r['min_target_pixels']} target pixels (frames per column in the header).",
        "",
    ]
    for target, t in game["targets"].items():
        groups = list(t["frames"])
        lines += [
            f"### {target}",
            "",
            "| method | " + " | ".join(f"{g} ({t['frames'][g]})" for g in groups) + " |",
            "|---" * (len(groups) + 1) + "|",
        ]
        for method, per_group in t["methods"].items():
            lines.append(f"| {method} | " + " | ".join(_fmt(per_group[g], 2) for g in groups) + " |")
        lines.append("")
    return lines


def plot_curves(path, mean_curves, orders):
    """Mean deletion / insertion curves of the own command, one line per order."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        k
        for k in ("deletion_delta", "insertion_delta", "deletion_error", "insertion_error")
        if k in mean_curves
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6), squeeze=False)
    for ax, key in zip(axes[0], panels, strict=True):
        for name in orders:
            y = np.asarray(mean_curves[key][name])
            ax.plot(np.arange(len(y)), y, label=name, lw=2.2 if name == "attention" else 1.2)
        ax.set_title(key.replace("_", " ") + " (own command)", fontsize=9)
        ax.set_xlabel("boxes removed" if key.startswith("deletion") else "boxes kept")
        ax.set_ylabel("|Δsteer|" if key.endswith("delta") else "|steer − expert|")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def heatmaps(frames, mean_alpha, entropy, boxes_image, image_hw, scale=1.0):
    """One panel per command: the per-pixel sum over boxes of the mean alpha, over the mean frame."""
    base = frames.mean(axis=0).astype(np.uint8)
    maps = explain.attention_map(mean_alpha, boxes_image, image_hw)  # [heads, H, W]
    ph, pw = int(image_hw[0] * scale), int(image_hw[1] * scale)
    canvas = Image.new("RGB", (pw * len(maps), ph + 18), "white")
    draw = ImageDraw.Draw(canvas)
    for h, (name, colour) in enumerate(zip(commands_lib.HEAD_NAMES, commands_lib.HEAD_COLOURS, strict=True)):
        panel = Image.fromarray(explain.overlay(base, maps[h], colour)).resize((pw, ph), Image.BILINEAR)
        canvas.paste(panel, (h * pw, 18))
        draw.text(
            (h * pw + 4, 3), f"{name}  H={entropy[h]:.2f} nats  max={maps[h].max():.2f}", fill=(0, 0, 0)
        )
    return canvas


def examples(frames, results, own_heads, boxes_image, image_hw, count=6):
    """Example frames (own command): most attended box in yellow, most causal (feature) box in magenta."""
    rows = np.arange(len(frames))
    alpha = results["attention"][rows, own_heads]
    effect = results["effect_feature"][rows, own_heads]
    steer = results["steer"][rows, own_heads]
    # Frames where the most attended box is not the most causal one first, then the largest effects.
    disagree = alpha.argmax(-1) != effect.argmax(-1)
    picks = np.lexsort((-effect.max(-1), ~disagree))[:count]
    scale = 176 / image_hw[0]  # panels 176 px high whatever the model's input size
    ph, pw = round(image_hw[0] * scale), round(image_hw[1] * scale)
    canvas = Image.new("RGB", (pw * 2, ph * ((len(picks) + 1) // 2)), "white")
    for n, i in enumerate(picks):
        img = Image.fromarray(frames[i]).resize((pw, ph), Image.BILINEAR)
        draw = ImageDraw.Draw(img)
        top_a, top_c = int(alpha[i].argmax()), int(effect[i].argmax())
        for box, colour, width in ((top_c, CAUSAL_COLOUR, 4), (top_a, ATTENDED_COLOUR, 2)):
            x0, y0, x1, y1 = (np.asarray(boxes_image[box]) * scale).tolist()
            draw.rectangle([x0, y0, x1 - 1, y1 - 1], outline=colour, width=width)
        draw.text(
            (4, 3),
            f"{commands_lib.HEAD_NAMES[own_heads[i]]} steer {steer[i]:+.2f}  attended #{top_a} "
            f"a={alpha[i, top_a]:.2f} d={effect[i, top_a]:.3f}  causal #{top_c} a={alpha[i, top_c]:.2f} "
            f"d={effect[i, top_c]:.3f}",
            fill="white",
        )
        canvas.paste(img, ((n % 2) * pw, (n // 2) * ph))
    return canvas


def write(
    out_dir, spec, frames, results, summary, mean_curves, commands, seconds, pointing_game=None,
    source="validation", attention=None,
):  # fmt: skip
    """Writes faithfulness.json, faithfulness.md and the three PNGs into out_dir; returns the JSON dict.

    pointing_game: `pointing.pointing_game`'s result, the JSON's "pointing_game" section, if given;
    attention: `attention_game.evaluate`'s, its "attention" section.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    own_heads = np.asarray([commands_lib.COMMAND_TO_HEAD[int(c)] for c in commands])
    mean_alpha = results["attention"].mean(axis=0)  # [heads, R]
    alpha = results["attention"]
    entropy = -(alpha * np.log(np.maximum(alpha, 1e-30))).sum(-1).mean(0)
    report = {
        "frames": int(len(frames)),
        "source": source,
        "seconds": float(seconds),
        "orders": list(faithfulness.ORDERS),
        "groups": summary,
        "mean_attention_per_head": {n: mean_alpha[h].tolist() for h, n in enumerate(commands_lib.HEAD_NAMES)},
        "mean_attention_per_own_command": {
            n: alpha[own_heads == h, h].mean(0).tolist()
            for h, n in enumerate(commands_lib.HEAD_NAMES)
            if (own_heads == h).any()
        },
        "mean_curves": mean_curves,
        "boxes_image": np.asarray(spec.boxes_image).tolist(),
    }
    if pointing_game is not None:
        report["pointing_game"] = pointing_game
    if attention is not None:
        report["attention"] = attention
    (out_dir / "faithfulness.json").write_text(json.dumps(report, indent=1))
    (out_dir / "faithfulness.md").write_text(markdown(report))
    plot_curves(out_dir / "deletion_insertion.png", mean_curves["own"], faithfulness.ORDERS)
    heatmaps(frames, mean_alpha, entropy, spec.boxes_image, spec.image_hw).save(
        out_dir / "attention_heatmaps.png"
    )
    examples(frames, results, own_heads, spec.boxes_image, spec.image_hw).save(
        out_dir / "causal_vs_attended.png"
    )
    return report
