"""Is the attention a faithful explanation? Causal effects and deletion curves per box.

On validation frames, under every head (the four commands applied to each
frame) and under the frame's own command:

- causal effect of box i (Kim and Canny 2017's causal filtering): |delta steer|
  when alpha_i is zeroed and the other weights renormalised ("attention"), and
  when the pooled region r_i is zeroed, the attention recomputed ("feature");
  reported as the Spearman correlation of alpha with the effect and how often
  the most attended box is the most causal one;
- deletion and insertion curves (RISE, Petsiuk et al. 2018) at box level, in
  feature space because the boxes overlap: regions are zeroed (deletion) or
  restored (insertion) one at a time in the order of a score, steer recorded
  after each; areas under |steer - steer of the full frame| and under
  |steer - expert steer|, and keep-top-k sufficiency (insertion at k);
- orders: attention, its inverse, random, the saliency baselines pooled into
  the boxes (`saliency`), and the feature causal effect itself (an oracle for
  single removals, not for sets).

On frames of the simulator's expert drives, with the simulator's class maps
as ground truth, the pointing game (`pointing`): how often the top box of
the attention and of each baseline covers the road ahead or the road user
on the route.

  python -m jaxdrive.evaluation.faithfulness --workdir=DIR [--frames=512] [--pointing_frames=300]

writes DIR/eval/explanations/faithfulness.{json,md} and PNG plots, and the same
analysis on frames of the expert's closed-loop drives in explanations/closed_loop/.
"""

import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive import data_sources, input_pipeline
from jaxdrive.evaluation import saliency
from jaxdrive.models import driving_model

ORDERS = ("attention", "inverse", "random", *saliency.BASELINES, "causal")
KEEP_TOP_K = (1, 2, 4, 8, 16)
GROUPS = (*commands_lib.HEAD_NAMES, "own")
CLOSED_LOOP_SOURCE = "closed-loop (the expert's drives; its steer is the label)"


def without_box(alpha):
    """alpha [B, heads, R] -> [B, R, heads, R]: variant k has alpha_k = 0, the rest renormalised.

    When alpha_k holds all the weight the rest is undefined; it is then uniform.
    """
    r = alpha.shape[-1]
    off = 1.0 - jnp.eye(r, dtype=alpha.dtype)  # [k, i]
    kept = alpha[:, None] * off[None, :, None, :]
    total = kept.sum(-1, keepdims=True)
    uniform = jnp.broadcast_to(off[None, :, None, :] / (r - 1), kept.shape)
    return jnp.where(total > 1e-12, kept / jnp.maximum(total, 1e-12), uniform)


def box_ranks(score, tie_noise):
    """Rank of each box when sorted by descending score, ties by tie_noise: int [..., R], 0 first."""
    order = jnp.lexsort((tie_noise, -score), axis=-1)
    return jnp.argsort(order, axis=-1)


def curves(spec, params, terms, ranks):
    """Deletion and insertion steer for box ranks [B, heads, R]: two [B, R + 1, heads].

    Step t of the deletion has the t first-ranked regions zeroed; step t of
    the insertion has only them kept.
    """
    steps = jnp.arange(spec.num_regions + 1)[None, :, None, None]
    kept = ranks[:, None] >= steps  # [B, R + 1, heads, R]
    deletion, _ = driving_model.steer_from_region_terms(spec, params, terms, region_mask=kept)
    insertion, _ = driving_model.steer_from_region_terms(spec, params, terms, region_mask=~kept)
    return deletion, insertion


def saliency_box_scores(spec, params, images, means):
    """Each saliency baseline's map pooled into the boxes: {name: [B, heads, R]} (saliency.BASELINES).

    means: saliency.box_means(spec.boxes_image, spec.image_hw).
    """
    return {
        name: saliency.pool_to_boxes(fn(spec, params, images), means)
        for name, fn in saliency.BASELINES.items()
    }


def chunk_fn(predictor):
    """A jitted fn(params, frames uint8 [B, h, w, 3], random_scores, tie_noise [B, heads, R]) -> dict."""
    spec = predictor.spec
    means = saliency.box_means(spec.boxes_image, spec.image_hw)
    r, n = spec.num_regions, commands_lib.NUM_HEADS

    def run(params, frames, random_scores, tie_noise):
        images = predictor.images(frames)
        terms = driving_model.region_terms(spec, params, images)
        b = images.shape[0]
        steer, alpha = driving_model.steer_from_region_terms(
            spec, params, terms, region_mask=jnp.ones((b, 1, n, r), bool)
        )
        steer, alpha = steer[:, 0], alpha[:, 0]
        out = {"steer": steer, "attention": alpha}
        s_att, _ = driving_model.steer_from_region_terms(
            spec, params, terms, attention_override=without_box(alpha)
        )
        out["effect_attention"] = jnp.abs(s_att - steer[:, None]).transpose(0, 2, 1)
        drop = jnp.broadcast_to((1.0 - jnp.eye(r))[None, :, None, :], (b, r, n, r))
        s_feat, _ = driving_model.steer_from_region_terms(spec, params, terms, region_mask=drop)
        out["effect_feature"] = jnp.abs(s_feat - steer[:, None]).transpose(0, 2, 1)
        scores = {
            "attention": alpha,
            "inverse": -alpha,
            "random": random_scores,
            "causal": out["effect_feature"],
        }
        for name, score in saliency_box_scores(spec, params, images, means).items():
            scores[name] = score
            out[f"score_{name}"] = score
        for name in ORDERS:
            out[f"deletion_{name}"], out[f"insertion_{name}"] = curves(
                spec, params, terms, box_ranks(scores[name], tie_noise)
            )
        return out

    return jax.jit(run)


def run_frames(predictor, params, frames, seed=0, chunk=32):
    """Every per-frame quantity for uint8 frames [N, h, w, 3], as NumPy arrays with N rows."""
    spec = predictor.spec
    if spec.variant == "no_attention":
        raise ValueError("the 'no_attention' variant has no attention to test")
    fn = chunk_fn(predictor)
    rng = np.random.default_rng(seed)
    shape = (len(frames), commands_lib.NUM_HEADS, spec.num_regions)
    random_scores, tie_noise = rng.random(shape, np.float32), rng.random(shape, np.float32)
    return in_chunks(fn, params, (frames, random_scores, tie_noise), chunk)


def in_chunks(fn, params, arrays, chunk):
    """fn(params, *rows) over `chunk` rows of the arrays at a time -> its dict, concatenated.

    The last chunk is zero-padded to `chunk` rows (one compiled shape) and trimmed after.
    """
    parts = []
    for start in range(0, len(arrays[0]), chunk):
        rows = slice(start, start + chunk)
        take = len(arrays[0][rows])
        args = [np.pad(np.asarray(x[rows]), [(0, chunk - take)] + [(0, 0)] * (x.ndim - 1)) for x in arrays]
        out = fn(params, *args)
        parts.append({k: np.asarray(v)[:take] for k, v in out.items()})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _auc(curve):
    """Area under [M, R + 1] curves over the removed fraction 0..1 (trapezoids): [M]."""
    return 0.5 * (curve[:, 1:] + curve[:, :-1]).mean(axis=1)


def mean_ci(x):
    """{mean, ci95} of x [M] (1.96 standard errors; frames of one drive are not independent)."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return {"mean": None, "ci95": None, "n": 0}
    se = x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else float("nan")
    return {"mean": float(x.mean()), "ci95": float(1.96 * se), "n": int(len(x))}


def argmax_random_ties(x, rng):
    """argmax over the last axis, ties broken uniformly at random: int [M]."""
    ties = x >= x.max(axis=-1, keepdims=True)
    return np.argmax(ties * (1.0 + rng.random(x.shape)), axis=-1)


def _average_ranks(x):
    """Ranks 1..R along the last axis of [M, R], tied values sharing their mean rank."""
    out = np.empty(x.shape, np.float64)
    for i, row in enumerate(np.asarray(x)):
        _, inverse, counts = np.unique(row, return_inverse=True, return_counts=True)
        ends = np.cumsum(counts)
        out[i] = ((ends - counts + 1 + ends) / 2.0)[inverse]
    return out


def spearman_rows(a, b):
    """Spearman correlation of each row pair [M, R] -> [M]; nan where a row is constant."""
    ra, rb = _average_ranks(a), _average_ranks(b)
    ra, rb = ra - ra.mean(-1, keepdims=True), rb - rb.mean(-1, keepdims=True)
    den = np.sqrt((ra**2).sum(-1) * (rb**2).sum(-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (ra * rb).sum(-1) / np.where(den > 0, den, 1.0), np.nan)


def causal_summary(alpha, effect, rng):
    """Attention weight against causal effect, alpha and effect [M, R]."""
    rho = spearman_rows(alpha, effect)
    top = argmax_random_ties(alpha, rng)
    rows = np.arange(len(alpha))
    top_effect, random_effect = effect[rows, top], effect.mean(-1)
    return {
        "spearman": mean_ci(rho),
        "spearman_undefined_fraction": float(np.isnan(rho).mean()),
        "top_attended_is_most_causal": float((top == argmax_random_ties(effect, rng)).mean()),
        "chance": 1.0 / alpha.shape[-1],
        "effect_top_attended": mean_ci(top_effect),
        "effect_random_box": mean_ci(random_effect),
        "effect_top_minus_random": mean_ci(top_effect - random_effect),
        "effect_most_causal": mean_ci(effect.max(-1)),
    }


def curve_summary(deletion, insertion, expert=None):
    """Per order: AUCs of |delta steer| (and of |steer - expert| when given), keep-top-k; [M, R + 1]."""
    del_delta = np.abs(deletion - deletion[:, :1])
    ins_delta = np.abs(insertion - insertion[:, -1:])
    out = {
        "deletion_auc_delta": _auc(del_delta),
        "insertion_auc_delta": _auc(ins_delta),
        "keep_top_k_delta": {k: ins_delta[:, k] for k in KEEP_TOP_K},
        "mean_deletion_delta": del_delta.mean(0),
        "mean_insertion_delta": ins_delta.mean(0),
    }
    if expert is not None:
        del_err, ins_err = np.abs(deletion - expert[:, None]), np.abs(insertion - expert[:, None])
        out.update(
            deletion_auc_error=_auc(del_err),
            insertion_auc_error=_auc(ins_err),
            keep_top_k_error={k: ins_err[:, k] for k in KEEP_TOP_K},
            mean_deletion_error=del_err.mean(0),
            mean_insertion_error=ins_err.mean(0),
        )
    return out


def _select(x, group, own_heads):
    if group == "own":
        return x[np.arange(len(x)), own_heads]
    return x[:, commands_lib.HEAD_NAMES.index(group)]


def summarise(results, expert_steer, commands, seed=0):
    """The JSON summary, and the mean curves per group for the plots."""
    own = np.asarray([commands_lib.COMMAND_TO_HEAD[int(c)] for c in commands])
    rng = np.random.default_rng(seed)
    summary, mean_curves = {}, {}
    for group in GROUPS:
        alpha = _select(results["attention"], group, own)
        top = np.bincount(alpha.argmax(-1), minlength=alpha.shape[-1])
        g = {
            "frames": int(len(alpha)),
            # A head that attends the same box in every frame explains nothing about the scene.
            "most_attended_box": {"box": int(top.argmax()), "share_of_frames": float(top.max() / len(alpha))},
            "entropy_nats": mean_ci(-(alpha * np.log(np.maximum(alpha, 1e-30))).sum(-1)),
            "causal": {
                v: causal_summary(alpha, _select(results[f"effect_{v}"], group, own), rng)
                for v in ("attention", "feature")
            },
            "orders": {},
        }
        expert = np.asarray(expert_steer, np.float64) if group == "own" else None
        per_order = {}
        for name in ORDERS:
            deletion = np.moveaxis(results[f"deletion_{name}"], 2, 1)  # [N, heads, R + 1]
            insertion = np.moveaxis(results[f"insertion_{name}"], 2, 1)
            per_order[name] = curve_summary(
                _select(deletion, group, own), _select(insertion, group, own), expert
            )
        for name, c in per_order.items():
            entry = {}
            for key, value in c.items():
                if key.startswith("mean_"):
                    mean_curves.setdefault(group, {}).setdefault(key[5:], {})[name] = value.tolist()
                elif key.startswith("keep_top_k"):
                    entry[key] = {str(k): mean_ci(v) for k, v in value.items()}
                else:
                    entry[key] = mean_ci(value)
                    if name != "random":
                        entry[f"{key}_minus_random"] = mean_ci(value - per_order["random"][key])
            g["orders"][name] = entry
        summary[group] = g
    return summary, mean_curves


def evaluate_faithfulness(
    predictor, params, frames, expert_steer, commands, out_dir, seed=0, chunk=32, pointing_game=None,
    source="validation",
):  # fmt: skip
    """Runs everything on the frames and writes faithfulness.{json,md} and the PNGs; returns the JSON dict.

    pointing_game: `pointing.pointing_game`'s result, written beside, if given.
    source: where the frames come from, for the report's text.
    """
    from jaxdrive.evaluation import faithfulness_report

    start = time.perf_counter()
    results = run_frames(predictor, params, frames, seed=seed, chunk=chunk)
    summary, mean_curves = summarise(results, expert_steer, commands, seed=seed)
    seconds = time.perf_counter() - start
    return faithfulness_report.write(
        out_dir, predictor.spec, frames, results, summary, mean_curves, commands, seconds, pointing_game,
        source,
    )  # fmt: skip


def validation_frames(config, workdir, count):
    """`count` frames spread evenly over the validation split: (frames, expert steer, commands)."""
    datasets = input_pipeline.create_datasets(config, folders=data_sources.folders(config, workdir))
    if datasets.validation is None:
        raise ValueError(f"{workdir}: the experiment's data has no validation split to explain")
    keep = set(np.linspace(0, datasets.validation_size - 1, min(count, datasets.validation_size)).astype(int))
    frames, steer, commands, seen = [], [], [], 0
    for batch in datasets.validation():
        rows = [i for i in range(len(batch["steer"])) if seen + i in keep]
        seen += len(batch["steer"])
        frames.append(batch["frames"][rows])
        steer.append(batch["steer"][rows])
        commands.append(batch["command"][rows])
    return np.concatenate(frames), np.concatenate(steer), np.concatenate(commands)


def evaluate_workdir(
    config, predictor, params, workdir, frames=512, out_dir=None, seed=0, pointing_frames=None
):
    """The report on `frames` validation frames, written to out_dir (default WORKDIR/eval/explanations).

    pointing_frames: frames of the expert's closed-loop drives (default
    pointing.FRAMES; 0 skips them) for the pointing game, and for the same
    causal and deletion analysis as the validation frames, written to
    out_dir/closed_loop/.
    """
    from jaxdrive.evaluation import faithfulness_report, pointing

    pointing_frames = pointing.FRAMES if pointing_frames is None else pointing_frames
    drives = pointing.game_frames(pointing_frames, seed) if pointing_frames > 0 else None
    game = pointing.pointing_game(predictor, params, seed=seed, frames=drives) if drives else None
    out_dir = Path(out_dir or Path(workdir) / "eval" / "explanations")
    if predictor.spec.variant == "no_attention":  # no boxes to remove: the baselines' pointing game only
        return {**faithfulness_report.write_pointing_only(out_dir, game), "out_dir": str(out_dir)}
    frames, steer, commands = validation_frames(config, workdir, frames)
    report = evaluate_faithfulness(
        predictor, params, frames, steer, commands, out_dir, seed=seed, pointing_game=game
    )
    if drives is not None:
        data, _ = drives
        evaluate_faithfulness(
            predictor, params, data["frame"], data["expert_steer"], data["command"],
            out_dir / "closed_loop", seed=seed, source=CLOSED_LOOP_SOURCE,
        )  # fmt: skip
    return {**report, "out_dir": str(out_dir)}


def main(argv):
    from absl import flags

    from jaxdrive.evaluation import restore

    del argv
    f = flags.FLAGS
    if f.frames < 1:
        raise ValueError(f"--frames={f.frames}: expected at least 1")
    if f.pointing_frames < 0:
        raise ValueError(f"--pointing_frames={f.pointing_frames}: expected 0 (skip) or more")
    config, predictor, params, step = restore.load_model(f.workdir, f.checkpoint)
    report = evaluate_workdir(
        config, predictor, params, f.workdir, f.frames, f.out, f.seed, pointing_frames=f.pointing_frames
    )
    if predictor.spec.variant == "no_attention":
        print(f"step {step}: pointing game of the saliency baselines; wrote {report['out_dir']}")
    else:
        seconds = report["seconds"]
        print(f"step {step}: {report['frames']} frames in {seconds:.0f} s; wrote {report['out_dir']}")


if __name__ == "__main__":
    from absl import flags

    from jaxdrive import errors
    from jaxdrive.evaluation import pointing

    flags.DEFINE_string("workdir", None, "Training work directory.", required=True)
    flags.DEFINE_integer("checkpoint", None, "Step (default: the latest).")
    flags.DEFINE_integer("frames", 512, "Validation frames, spread evenly over the split.")
    flags.DEFINE_integer("seed", 0, "Seed of the random order and of tie-breaking.")
    flags.DEFINE_integer(
        "pointing_frames", pointing.FRAMES, "Simulator frames of the pointing game (0 skips it)."
    )
    flags.DEFINE_string("out", None, "Output folder (default: WORKDIR/eval/explanations).")
    errors.run(main)
