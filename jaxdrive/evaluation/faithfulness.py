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

`frame_stats` holds the statistics; `explain_eval` runs the analysis on a
work directory's frames and `faithfulness_report` writes it.
"""

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive.evaluation import frame_stats, saliency
from jaxdrive.models import driving_model

ORDERS = ("attention", "inverse", "random", *saliency.BASELINES, "causal")
KEEP_TOP_K = (1, 2, 4, 8, 16)
GROUPS = (*commands_lib.HEAD_NAMES, "own")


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


def chunk_fn(predictor):
    """A jitted fn(params, frames uint8 [B, h, w, 3], random_scores, tie_noise [B, heads, R]) -> dict."""
    spec = predictor.spec
    means = saliency.box_means(spec.boxes_image, spec.image_hw)
    r, n = spec.num_regions, commands_lib.NUM_HEADS

    def run(params, frames, random_scores, tie_noise):
        images = predictor.images(frames)
        speed = driving_model.explain_speed(spec, len(frames))
        terms = driving_model.region_terms(spec, params, images, speed)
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
        for name, score in saliency.box_scores(spec, params, images, means).items():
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
    return frame_stats.in_chunks(fn, params, (frames, random_scores, tie_noise), chunk)


def _auc(curve):
    """Area under [M, R + 1] curves over the removed fraction 0..1 (trapezoids): [M]."""
    return 0.5 * (curve[:, 1:] + curve[:, :-1]).mean(axis=1)


def causal_summary(alpha, effect, rng):
    """Attention weight against causal effect, alpha and effect [M, R]."""
    rho = frame_stats.spearman_rows(alpha, effect)
    top = frame_stats.argmax_random_ties(alpha, rng)
    rows = np.arange(len(alpha))
    top_effect, random_effect = effect[rows, top], effect.mean(-1)
    return {
        "spearman": frame_stats.mean_ci(rho),
        "spearman_undefined_fraction": float(np.isnan(rho).mean()),
        "top_attended_is_most_causal": float((top == frame_stats.argmax_random_ties(effect, rng)).mean()),
        "chance": 1.0 / alpha.shape[-1],
        "effect_top_attended": frame_stats.mean_ci(top_effect),
        "effect_random_box": frame_stats.mean_ci(random_effect),
        "effect_top_minus_random": frame_stats.mean_ci(top_effect - random_effect),
        "effect_most_causal": frame_stats.mean_ci(effect.max(-1)),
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
            "entropy_nats": frame_stats.mean_ci(-(alpha * np.log(np.maximum(alpha, 1e-30))).sum(-1)),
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
                    entry[key] = {str(k): frame_stats.mean_ci(v) for k, v in value.items()}
                else:
                    entry[key] = frame_stats.mean_ci(value)
                    if name != "random":
                        entry[f"{key}_minus_random"] = frame_stats.mean_ci(value - per_order["random"][key])
            g["orders"][name] = entry
        summary[group] = g
    return summary, mean_curves
