"""Faithfulness of the attention: planted truth, uniform attention, saliency against NumPy."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxdrive import commands as commands_lib
from jaxdrive import models
from jaxdrive.evaluation import faithfulness, faithfulness_report, frame_stats, saliency
from jaxdrive.models import backbone, driving_model

PLANTED_BOX = 17
COMMANDS = np.asarray([2, 3, 4, 5, 0, 2, 3, 5])


def _model(config, variant="attention", head_sizes=(16, 8)):
    config.model.variant = variant
    config.model.head_sizes = head_sizes
    return models.create(config, jax.random.PRNGKey(0))


def _frames(n, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n, 88, 200, 3), dtype=np.uint8)


def _images(n, seed=0):
    return jnp.asarray(_frames(n, seed), jnp.float32) / 255.0


def _fixed_attention(params, logit_bias):
    """Params whose alpha ignores the regions: logits = logit_bias [R] for every head."""
    att = params["attention"]
    params = dict(params)
    params["attention"] = {
        "w": jnp.zeros_like(att["w"]),
        "b": jnp.broadcast_to(jnp.asarray(logit_bias, jnp.float32), att["b"].shape),
    }
    return params


@pytest.mark.parametrize("variant", ["attention", "independent_rois"])
def test_apply_with_nothing_changed_is_apply(smoke_config, variant):
    predictor, params = _model(smoke_config, variant)
    spec, images = predictor.spec, _images(3)
    commands = jnp.asarray(COMMANDS[:3])
    plain = jax.jit(functools.partial(driving_model.apply, spec))(params, images, commands)
    apply_with = jax.jit(functools.partial(driving_model.apply_with, spec))
    ones = jnp.ones((3, spec.num_regions))
    for out in (
        apply_with(params, images, commands),
        apply_with(params, images, commands, region_mask=ones),
        apply_with(params, images, commands, attention_override=plain["attention_all"]),
    ):
        for key in ("steer", "steer_all", "attention_all"):
            np.testing.assert_allclose(out[key], plain[key], rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("variant", ["attention", "independent_rois"])
def test_region_terms_match_apply_with(smoke_config, variant):
    """The linear shortcut gives the model's own steer for per-head masks and attention overrides."""
    predictor, params = _model(smoke_config, variant)
    spec, images = predictor.spec, _images(2, seed=1)
    n, r = commands_lib.NUM_HEADS, spec.num_regions
    rng = np.random.default_rng(0)
    masks = (rng.random((2, 3, n, r)) > 0.4).astype(np.float32)
    override = rng.dirichlet(np.ones(r), size=(2, 3, n)).astype(np.float32)
    terms = jax.jit(functools.partial(driving_model.region_terms, spec))(params, images)
    from_terms = jax.jit(functools.partial(driving_model.steer_from_region_terms, spec))
    by_mask, _ = from_terms(params, terms, region_mask=jnp.asarray(masks))
    by_override, _ = from_terms(params, terms, attention_override=override)
    apply_with = jax.jit(functools.partial(driving_model.apply_with, spec))
    commands = jnp.full((2,), 2)
    for k in range(3):
        for h in range(n):
            out = driving_model.apply_with(
                spec, params, images, commands, region_mask=jnp.asarray(masks[:, k, h])
            )
            np.testing.assert_allclose(by_mask[:, k, h], out["steer_all"][:, h], rtol=1e-4, atol=1e-5)
        out = apply_with(params, images, commands, attention_override=override[:, k])
        np.testing.assert_allclose(by_override[:, k], out["steer_all"], rtol=1e-4, atol=1e-5)


def test_without_box_zeroes_one_weight_and_renormalises():
    alpha = jnp.asarray(np.random.default_rng(0).dirichlet(np.ones(6), size=(2, 4)), jnp.float32)
    out = np.asarray(faithfulness.without_box(alpha))  # [B, k, heads, R]
    np.testing.assert_allclose(out.sum(-1), 1.0, rtol=1e-6)
    for k in range(6):
        assert (out[:, k, :, k] == 0).all()
        rest = np.delete(np.asarray(alpha), k, axis=-1)
        np.testing.assert_allclose(
            np.delete(out[:, k], k, axis=-1), rest / rest.sum(-1, keepdims=True), rtol=1e-5
        )
    one_hot = jnp.zeros((1, 1, 6)).at[..., 2].set(1.0)
    np.testing.assert_allclose(faithfulness.without_box(one_hot)[0, 2, 0], [0.2, 0.2, 0, 0.2, 0.2, 0.2])


def test_spearman_rows_is_scipys_and_undefined_for_constant_rows():
    rng = np.random.default_rng(3)
    a, b = rng.random((5, 48)), rng.random((5, 48))
    a[1, :10] = a[1, 0]  # ties
    rho = frame_stats.spearman_rows(a, b)
    for i in range(5):
        assert rho[i] == pytest.approx(stats.spearmanr(a[i], b[i]).statistic, rel=1e-9)
    assert np.isnan(frame_stats.spearman_rows(np.ones((1, 48)), b[:1])).all()


def test_planted_box_is_found(smoke_config, tmp_path):
    """Steer read from one box only: it comes first under both causal effects and attention beats random."""
    predictor, params = _model(smoke_config)
    spec = predictor.spec
    params = _fixed_attention(params, 20.0 * (np.arange(spec.num_regions) == PLANTED_BOX))
    frames = _frames(8)
    results = faithfulness.run_frames(predictor, params, frames, chunk=8)
    for variant in ("attention", "feature"):
        effect = results[f"effect_{variant}"]  # [N, heads, R]
        assert (effect.argmax(-1) == PLANTED_BOX).all()
        assert (effect[..., PLANTED_BOX] > 1e-3).all()
        assert np.delete(effect, PLANTED_BOX, axis=-1).max() < 1e-5
    expert = np.zeros(len(frames), np.float32)
    summary, mean_curves = faithfulness.summarise(results, expert, COMMANDS)
    for group in faithfulness.GROUPS:
        g = summary[group]
        assert g["causal"]["feature"]["top_attended_is_most_causal"] == 1.0
        assert g["most_attended_box"] == {"box": PLANTED_BOX, "share_of_frames": 1.0}
        att, rand = g["orders"]["attention"], g["orders"]["random"]
        assert att["deletion_auc_delta"]["mean"] > 1.5 * rand["deletion_auc_delta"]["mean"]
        assert att["insertion_auc_delta"]["mean"] < 0.5 * rand["insertion_auc_delta"]["mean"]
        assert g["orders"]["causal"]["deletion_auc_delta"]["mean"] == pytest.approx(
            att["deletion_auc_delta"]["mean"]
        )
    report = faithfulness_report.write(tmp_path, spec, frames, results, summary, mean_curves, COMMANDS, 1.0)
    assert report["frames"] == 8
    for name in ("faithfulness.json", "faithfulness.md", "deletion_insertion.png", "attention_heatmaps.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert "| 1.000 (0.021) |" in (tmp_path / "faithfulness.md").read_text()


def test_uniform_attention_scores_as_random(smoke_config):
    predictor, params = _model(smoke_config)
    params = _fixed_attention(params, np.zeros(predictor.spec.num_regions))
    frames = _frames(16, seed=2)
    results = faithfulness.run_frames(predictor, params, frames, chunk=16)
    assert (results["attention"] == results["attention"][..., :1]).all()
    summary, _ = faithfulness.summarise(results, np.zeros(16), np.resize(COMMANDS, 16))
    for group in faithfulness.GROUPS:
        causal = summary[group]["causal"]["feature"]
        assert causal["spearman_undefined_fraction"] == 1.0
        assert causal["spearman"]["mean"] is None
        assert causal["top_attended_is_most_causal"] < 0.25  # chance is 1/48; 16 frames
        diff = summary[group]["orders"]["attention"]["deletion_auc_delta_minus_random"]
        assert abs(diff["mean"]) < 3 * diff["ci95"] + 1e-6
    own = summary["own"]["causal"]["feature"]
    assert own["top_attended_is_most_causal"] < 0.15


def _deconv_ones_reference(x, kernel, stride, out_hw):
    out = np.zeros((x.shape[0], *out_hw))
    for i in range(x.shape[1]):
        for j in range(x.shape[2]):
            out[:, i * stride : i * stride + kernel, j * stride : j * stride + kernel] += x[
                :, i, j, None, None
            ]
    return out


def test_visual_backprop_matches_numpy():
    layer_specs = ((3, 2, 4), (3, 1, 5), (2, 1, 3))
    image_hw = (12, 15)
    sizes, (h, w) = [], image_hw
    for k, s, _ in layer_specs:
        h, w = (h - k) // s + 1, (w - k) // s + 1
        sizes.append((h, w))
    rng = np.random.default_rng(0)
    acts = [
        rng.random((2, hh, ww, c)).astype(np.float32)
        for (hh, ww), (_, _, c) in zip(sizes, layer_specs, strict=True)
    ]
    got = saliency.visual_backprop_maps([jnp.asarray(a) for a in acts], image_hw, layer_specs)
    averaged = [a.mean(-1).astype(np.float64) for a in acts]
    mask = averaged[-1]
    all_sizes = [image_hw, *sizes]
    for level in range(len(layer_specs) - 1, -1, -1):
        k, s, _ = layer_specs[level]
        mask = _deconv_ones_reference(mask, k, s, all_sizes[level])
        if level:
            mask = mask * averaged[level - 1]
    lo, hi = mask.min(axis=(1, 2), keepdims=True), mask.max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(got, (mask - lo) / (hi - lo), rtol=1e-5, atol=1e-6)


def test_grad_cam_matches_numpy():
    """steer_h = sum(V_h * A^2): d steer_h / dA = 2 V_h A, known in closed form."""
    rng = np.random.default_rng(1)
    features = rng.standard_normal((2, 3, 5, 4)).astype(np.float32)
    v = rng.standard_normal((4, 3, 5, 4)).astype(np.float32)

    def steer_all(a):
        return jnp.einsum("hyxc,byxc->bh", v, a**2)

    grads = saliency._per_head_vjp(steer_all, jnp.asarray(features))
    got = saliency.grad_cam_maps(jnp.asarray(features), grads)
    g = 2 * v[None] * features[:, None]  # [B, heads, y, x, c]
    weights = g.mean(axis=(2, 3))
    want = np.maximum(np.einsum("bhc,byxc->bhyx", weights, features), 0)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("tail_padding", ["valid", "same"])
def test_model_saliency_maps(smoke_config, tail_padding):
    smoke_config.model.tail_padding = tail_padding
    predictor, params = _model(smoke_config)
    spec, images = predictor.spec, _images(2, seed=4)
    pads = spec.backbone_pads
    acts = saliency.conv_activations(params["backbone"], images, pads)
    assert [a.shape[1:3] for a in acts] == backbone.layer_output_hw(spec.image_hw, pads)
    np.testing.assert_allclose(acts[-1], backbone.apply(params["backbone"], images, pads=pads), rtol=1e-6)
    grad = jax.jit(functools.partial(saliency.gradient_saliency, spec))(params, images)
    commands = jnp.full((2,), 4)
    want = jax.jit(jax.grad(lambda x: driving_model.apply(spec, params, x, commands)["steer"].sum()))(images)
    np.testing.assert_allclose(grad[:, 2], jnp.abs(want).sum(-1), rtol=1e-4, atol=1e-7)
    for fn in saliency.BASELINES.values():
        maps = jax.jit(functools.partial(fn, spec))(params, images)
        assert maps.shape == (2, commands_lib.NUM_HEADS, *spec.image_hw)
        assert np.isfinite(maps).all() and (maps >= 0).all()
    means = saliency.box_means(spec.boxes_image, spec.image_hw)
    np.testing.assert_allclose(
        saliency.pool_to_boxes(jnp.ones((1, 4, *spec.image_hw)), means), 1.0, rtol=1e-5
    )
