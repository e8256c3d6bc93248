"""The model: output shapes per variant, attention weights, masked-gather heads, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive import commands as commands_lib
from jaxdrive import models
from jaxdrive.models import driving_model

ALL_COMMANDS = jnp.array([2, 3, 4, 5, 0, 2])


def _model(config, variant="attention", **model_fields):
    config.model.variant = variant
    for k, v in model_fields.items():
        config.model[k] = v
    return models.create(config, jax.random.PRNGKey(0))


def _images(n, hw=(88, 200), seed=0):
    return jax.random.uniform(jax.random.PRNGKey(seed), (n, *hw, 3))


def _frames(n, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n, 88, 200, 3), dtype=np.uint8)


@pytest.mark.parametrize("variant", models.VARIANTS)
def test_output_shapes_per_variant(smoke_config, variant):
    predictor, params = _model(smoke_config, variant)
    out = predictor(params, _frames(6), ALL_COMMANDS)
    assert out["steer"].shape == (6,)
    assert out["steer_all"].shape == (6, commands_lib.NUM_HEADS)
    if variant == "no_attention":
        assert out["attention"] is None
    else:
        assert out["attention"].shape == (6, 48)


def test_paper_resolution_shapes(smoke_config):
    predictor, params = _model(smoke_config, image_hw=(264, 600))
    out = jax.eval_shape(
        predictor.predict,
        params,
        jax.ShapeDtypeStruct((2, 88, 200, 3), jnp.uint8),  # upsampled 3x inside
        jax.ShapeDtypeStruct((2,), jnp.int32),
    )
    assert out["steer"].shape == (2,) and out["attention"].shape == (2, 48)
    r_features = params["attention"]["w"].shape
    assert r_features == (4, 48 * 1024, 48)  # r = concat of 48 x (4 x 4 x 64)


@pytest.mark.parametrize("variant", ["attention", "independent_rois"])
def test_attention_weights_are_a_distribution(smoke_config, variant):
    predictor, params = _model(smoke_config, variant)
    out = predictor(params, _frames(6), ALL_COMMANDS)
    alpha = np.asarray(out["attention_all"])
    assert (alpha >= 0).all()
    np.testing.assert_allclose(alpha.sum(-1), 1.0, rtol=1e-5)
    heads = np.asarray(commands_lib.command_to_head(ALL_COMMANDS))
    np.testing.assert_array_equal(out["attention"], alpha[np.arange(6), heads])


def test_command_selects_its_head(smoke_config):
    predictor, params = _model(smoke_config)
    out = predictor(params, _frames(6), ALL_COMMANDS)
    heads = np.asarray(commands_lib.command_to_head(ALL_COMMANDS))
    np.testing.assert_array_equal(out["steer"], np.asarray(out["steer_all"])[np.arange(6), heads])
    assert heads.tolist() == [0, 1, 2, 3, 0, 0]


def _loss(predictor, params, images, commands):
    return jnp.sum(predictor.apply(params, images, commands)["steer"] ** 2)


@pytest.mark.parametrize("variant", models.VARIANTS)
def test_gradient_only_reaches_selected_heads(smoke_config, variant):
    predictor, params = _model(smoke_config, variant)
    commands = jnp.array([2, 0, 4, 2])  # no left (head 1), no straight (head 3)
    grads = jax.grad(_loss, argnums=1)(predictor, params, _images(4), commands)
    stacked = {"heads": grads["heads"]}
    if "attention" in grads:
        stacked["attention"] = grads["attention"]
    for leaf in jax.tree.leaves(stacked):
        leaf = np.asarray(leaf)
        assert (leaf[1] == 0).all() and (leaf[3] == 0).all()
        assert np.abs(leaf[0]).sum() > 0 and np.abs(leaf[2]).sum() > 0


def test_backbone_gets_gradient_from_every_sample(smoke_config):
    predictor, params = _model(smoke_config)
    images = _images(4)
    for i, code in enumerate([2, 3, 4, 5]):

        def per_sample_loss(p, i=i):
            return predictor.apply(p, images, ALL_COMMANDS[:4])["steer"][i]

        grads = jax.grad(per_sample_loss)(params)
        norm = sum(float(jnp.abs(g).sum()) for g in jax.tree.leaves(grads["backbone"]))
        assert norm > 0, f"sample {i} (command {code}) gives the backbone no gradient"


def test_unknown_command_is_a_clear_error(smoke_config):
    predictor, params = _model(smoke_config)
    with pytest.raises(
        commands_lib.UnknownCommandError, match=r"unknown high-level command code\(s\) \[7.0\]"
    ):
        predictor(params, _frames(2), jnp.array([2, 7]))


def test_frames_that_are_not_uint8_rgb_are_a_clear_error(smoke_config):
    predictor, params = _model(smoke_config)
    with pytest.raises(ValueError, match=r"float32 \(2, 88, 200, 3\), expected uint8 \[B, height, width, 3"):
        predictor(params, _images(2), jnp.array([2, 2]))
    with pytest.raises(ValueError, match=r"expected uint8 \[B, height, width, 3\]"):
        predictor(params, _frames(2)[..., 0], jnp.array([2, 2]))


def test_predict_is_the_model_on_the_resized_frames(smoke_config):
    predictor, params = _model(smoke_config, image_hw=(176, 400))
    frames = _frames(3, seed=2)
    images = jax.jit(predictor.images)(frames)
    assert images.shape == (3, 176, 400, 3) and images.dtype == jnp.float32
    want = jax.jit(predictor.apply)(params, images, ALL_COMMANDS[:3])
    got = predictor(params, frames, ALL_COMMANDS[:3])
    for key in ("steer", "steer_all", "attention", "attention_all"):
        np.testing.assert_array_equal(got[key], want[key])
    assert predictor != models.Predictor(predictor.spec)  # one compiled program per model


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("variant", "transformer", "config.model.variant='transformer'"),
        ("box_types", (), "box_types is empty"),
        ("image_hw", (32, 32), "too small for the backbone"),
        ("compute_dtype", "float16", "compute_dtype"),
        ("roi_grad", "fast", "config.model.roi_grad='fast'"),
    ],
)
def test_bad_model_config_is_a_clear_error(smoke_config, field, value, message):
    smoke_config.model[field] = value
    with pytest.raises(ValueError, match=message):
        driving_model.spec_from_config(smoke_config.model)


@pytest.mark.parametrize(
    "variant, expected",
    [("attention", 11_958_464), ("independent_rois", 2_525_188), ("no_attention", 232_159_232)],
)
def test_parameter_counts_at_paper_resolution(smoke_config, variant, expected):
    smoke_config.model.image_hw = (264, 600)
    smoke_config.model.variant = variant
    spec = driving_model.spec_from_config(smoke_config.model)
    shapes = jax.eval_shape(lambda k: driving_model.init(spec, k), jax.random.PRNGKey(0))
    assert models.param_count(shapes) == expected


def test_bfloat16_compute_is_close_to_float32(smoke_config):
    predictor, params = _model(smoke_config)
    smoke_config.model.compute_dtype = "bfloat16"
    predictor_bf16, _ = models.create(smoke_config, jax.random.PRNGKey(0))
    frames = _frames(4)
    ref = predictor(params, frames, ALL_COMMANDS[:4])
    low = predictor_bf16(params, frames, ALL_COMMANDS[:4])
    assert low["steer"].dtype == jnp.float32
    np.testing.assert_allclose(low["attention"], ref["attention"], atol=0.05)


@pytest.mark.parametrize("image_hw", [(264, 600), (176, 400), (264, 400), (100, 230)])
def test_frames_to_images_equals_bilinear_resize(image_hw):
    from jaxdrive.models import preprocess

    frames = np.random.default_rng(0).integers(0, 256, (2, 88, 200, 3), dtype=np.uint8)
    got = preprocess.frames_to_images(jnp.asarray(frames), image_hw)
    want = jax.image.resize(jnp.asarray(frames, jnp.float32) / 255.0, (2, *image_hw, 3), "bilinear")
    assert got.shape == want.shape
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=2e-5)
