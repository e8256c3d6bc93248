"""The oneDNN conv algorithms (FFI custom calls): exact in fp32, bf16 within its tolerance, the fallback.

Skipped, with the reason, where the library is not built or does not load
(`make install` builds it; `python -m jaxdrive.ops.onednn.build --strict` says why not).
"""

import functools
import logging
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from jaxdrive.data import corl2017
from jaxdrive.models import backbone
from jaxdrive.ops import conv, onednn
from tests import test_conv

needs_library = pytest.mark.skipif(
    not onednn.available(), reason=f"oneDNN conv library unavailable: {onednn.reason()}"
)

needs_bf16 = pytest.mark.skipif(
    not onednn.bf16_available(), reason=f"no oneDNN bf16 convolutions here: {onednn.bf16_status()[1]}"
)

RESOLUTIONS = ((88, 200), (264, 600))
LAYERS = [(hw, i) for hw in RESOLUTIONS for i in range(len(backbone.LAYERS))]
IDS = [f"{h}x{w}-conv{i + 1}" for (h, w), i in LAYERS]


def _relative(a, b):
    """max |a - b| / max |b| (as tests/test_conv.py)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _reference(params, x, stride):
    y = lax.conv_general_dilated(
        x, params["w"].astype(x.dtype), (stride, stride), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC")
    )
    return y + params["b"].astype(x.dtype)


def _value_and_vjp(fn, params, x, g):
    y, vjp = jax.vjp(fn, params, x)
    return y, *vjp(g)


def _errors(name, shape, dtype=jnp.float32, batch=2, seed=0):
    params, x, g = conv.example_inputs(shape, dtype, batch=batch, seed=seed)
    got = jax.jit(functools.partial(_value_and_vjp, lambda p, x: conv.conv(p, x, shape.stride, name)))
    want = jax.jit(functools.partial(_value_and_vjp, lambda p, x: _reference(p, x, shape.stride)))
    (y, dp, dx), (y0, dp0, dx0) = got(params, x, g), want(params, x, g)
    assert y.shape == y0.shape == (batch, *shape.out_hw(), shape.out_channels)
    assert y.dtype == x.dtype and dx.dtype == x.dtype
    assert dp["w"].dtype == dp0["w"].dtype == jnp.float32 and dp["b"].dtype == jnp.float32
    return {
        "forward": _relative(y, y0),
        "input grad": _relative(dx, dx0),
        "weight grad": _relative(dp["w"], dp0["w"]),
        "bias grad": _relative(dp["b"], dp0["b"]),
    }


@needs_library
@pytest.mark.parametrize(("hw", "layer"), LAYERS, ids=IDS)
def test_fp32_matches_xla_conv(hw, layer):
    errors = _errors("onednn", backbone.layer_shapes(hw)[layer], seed=layer)
    assert max(errors.values()) < 1e-5, errors


def _fused_and_apart(name, shape, params, x, g):
    """(value, param grads, input grad) of conv_relu under `name`, and of jax.nn.relu after its conv."""
    fused = functools.partial(_value_and_vjp, lambda p, x: conv.conv_relu(p, x, shape.stride, name))
    apart = functools.partial(_value_and_vjp, lambda p, x: jax.nn.relu(conv.conv(p, x, shape.stride, name)))
    return jax.jit(fused)(params, x, g), jax.jit(apart)(params, x, g)


@needs_library
@pytest.mark.parametrize(("hw", "layer"), LAYERS, ids=IDS)
def test_fused_relu_is_relu_of_the_conv(hw, layer):
    """conv_relu under onednn (the ReLU as a post-op) against jax.nn.relu of the same oneDNN conv."""
    shape = backbone.layer_shapes(hw)[layer]
    params, x, g = conv.example_inputs(shape, jnp.float32, batch=2, seed=layer)
    (y, dp, dx), (y0, dp0, dx0) = _fused_and_apart("onednn", shape, params, x, g)
    assert float(jnp.mean(y0 > 0)) > 0.2 and float(jnp.mean(y0 == 0)) > 0.2  # the ReLU does cut
    np.testing.assert_array_equal(y, y0)  # the same sums, clipped in the primitive
    for got, want in ((dx, dx0), (dp["w"], dp0["w"]), (dp["b"], dp0["b"])):
        assert _relative(got, want) < 1e-6


@needs_bf16
@needs_library
@pytest.mark.parametrize(("name", "dtype"), [("onednn", jnp.bfloat16), ("onednn_bf16", jnp.float32)])
def test_fused_relu_in_bf16(name, dtype):
    """The bf16 model (mask inside oneDNN, in bf16) and onednn_bf16 on f32 (mask by XLA, then rounded)."""
    shape = backbone.layer_shapes((88, 200))[1]
    params, x, g = conv.example_inputs(shape, dtype, batch=2, seed=1)
    (y, dp, dx), (y0, dp0, dx0) = _fused_and_apart(name, shape, params, x, g)
    assert y.dtype == dx.dtype == dtype and dp["w"].dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(y, np.float32), np.asarray(y0, np.float32))
    assert _relative(dx, dx0) < 1e-6 and _relative(dp["w"], dp0["w"]) < 1e-6


@needs_bf16
@needs_library
@pytest.mark.parametrize(("hw", "layer"), LAYERS, ids=IDS)
def test_bf16_within_its_tolerance(hw, layer):
    errors = _errors("onednn_bf16", backbone.layer_shapes(hw)[layer], seed=layer)
    assert max(errors.values()) < conv.BF16_TOLERANCE, errors
    assert max(errors.values()) > 1e-5, errors  # it did round to bf16 (the switch works)


@needs_bf16
@needs_library
@pytest.mark.parametrize("layer", range(len(backbone.LAYERS)))
def test_bf16_model_dtype(layer):
    """A bfloat16 model (x in bf16): 'onednn' against fp32 sums of the same bf16 numbers.

    Outputs and the input gradient are rounded to bf16 once; weight and bias
    gradients come back in fp32 (XLA's bf16 path rounds those to bf16 too).
    """
    shape = backbone.layer_shapes((88, 200))[layer]
    params, x, g = conv.example_inputs(shape, jnp.bfloat16, batch=2, seed=layer)
    y, dp, dx = jax.jit(
        functools.partial(_value_and_vjp, lambda p, x: conv.conv(p, x, shape.stride, "onednn"))
    )(params, x, g)
    assert y.dtype == dx.dtype == jnp.bfloat16
    w, x32, g32 = (a.astype(jnp.bfloat16).astype(jnp.float32) for a in (params["w"], x, g))  # bf16 values
    reference = jax.jit(functools.partial(_value_and_vjp, lambda p, x: _reference(p, x, shape.stride)))
    y0, dp0, dx0 = reference({"w": w, "b": params["b"]}, x32, g32)
    errors = {
        "forward": _relative(y, y0),
        "input grad": _relative(dx, dx0),
        "weight grad": _relative(dp["w"], dp0["w"]),
        "bias grad": _relative(dp["b"], dp0["b"]),
    }
    assert max(errors.values()) < conv.BF16_TOLERANCE, errors


@needs_library
def test_any_batch_size_jit_eager_and_vmap():
    shape = backbone.layer_shapes((88, 200))[3]
    params, x, _ = conv.example_inputs(shape, jnp.float32, batch=3)
    fn = jax.jit(lambda p, x: conv.conv(p, x, shape.stride, "onednn"))
    for batch in (1, 3):  # one jitted function, batch sizes it was not traced for
        want = _reference(params, x[:batch], 1)
        np.testing.assert_allclose(fn(params, x[:batch]), want, rtol=1e-5, atol=1e-5)
    eager = conv.conv(params, x, shape.stride, "onednn")
    np.testing.assert_allclose(eager, _reference(params, x, 1), rtol=1e-5, atol=1e-5)
    mapped = jax.vmap(lambda x: conv.conv(params, x, shape.stride, "onednn"))(x[:, None])
    np.testing.assert_allclose(mapped[:, 0], eager, rtol=1e-5, atol=1e-5)  # sequential under vmap
    _, x0, g0 = conv.example_inputs(shape, jnp.float32, batch=0)
    dp, dx = conv.step_fn("onednn", shape)(params, x0, g0)  # an empty batch: zero gradients
    assert dx.shape == x0.shape and not np.any(dp["w"]) and not np.any(dp["b"])


@needs_library
def test_auto_considers_onednn_but_never_bf16(tmp_path):
    shape = backbone.layer_shapes((88, 200))[0]
    assert "onednn" in conv.candidates(shape) and "onednn_bf16" not in conv.candidates(shape)
    timed = []

    def timer(name, shape, dtype, batch):
        timed.append(name)
        return 0.5 if name == "onednn" else 1.0

    assert conv.choose(shape, jnp.float32, 64, timer, tmp_path / "c.json") == "onednn"
    assert "onednn_bf16" not in timed
    assert "onednn" in conv.cache_key(shape, jnp.float32)  # choices made without it are not reused
    specs = [(k, s) for k, s, _ in backbone.LAYERS]
    assert conv.parse("onednn_bf16", specs) == ("onednn_bf16",) * 5
    assert conv.parse("onednn,xla,auto,onednn_bf16,winograd", specs)[3] == "onednn_bf16"


def test_missing_library_falls_back_to_xla(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv(onednn.LIBRARY_ENV, str(tmp_path / "missing.so"))
    assert not onednn.available() and "does not exist" in onednn.reason()
    for name in conv.ONEDNN:
        assert not conv.applies(name, 5, 2) and not conv.applies(name, 3, 1)
    shape = backbone.layer_shapes((88, 200))[3]
    assert "onednn" not in conv.candidates(shape)
    specs = [(k, s) for k, s, _ in backbone.LAYERS]
    with caplog.at_level(logging.WARNING, logger=conv.__name__):
        assert conv.parse("onednn", specs) == ("xla",) * 5
        assert conv.parse("onednn_bf16,xla,auto,onednn,winograd", specs) == (
            "xla",
            "xla",
            "auto",
            "xla",
            "winograd",
        )
    assert "not available" in caplog.text and "missing.so" in caplog.text
    params, x, _ = conv.example_inputs(shape, jnp.float32, batch=1)
    with pytest.raises(RuntimeError, match="oneDNN conv library is not available"):
        conv.conv(params, x, 1, "onednn")


def test_the_default_runs_onednn_where_built_and_the_paper_xla(tmp_path, monkeypatch):
    from experiments import default, paper
    from jaxdrive.models import driving_model

    assert driving_model.spec_from_config(paper.get_config().model).conv_impl == ("xla",) * 5
    want = ("onednn",) * 5 if onednn.available() else ("xla",) * 5
    assert driving_model.spec_from_config(default.get_config().model).conv_impl == want
    monkeypatch.setenv(onednn.LIBRARY_ENV, str(tmp_path / "missing.so"))  # a machine without the build
    assert driving_model.spec_from_config(default.get_config().model).conv_impl == ("xla",) * 5


def test_a_file_that_is_not_the_library_does_not_load(tmp_path):
    bad = tmp_path / "bad.so"
    bad.write_text("not a shared object")
    status = onednn.status(bad)
    assert not status.available and "does not load" in status.reason


@needs_library
def test_train_steps_under_onednn_match_xla(smoke_config, corl2017_folder):
    rgb, targets = corl2017.read_file(sorted(Path(corl2017_folder).glob("*.h5"))[0])
    batch = {
        "frames": jnp.asarray(rgb[:8]),
        "steer": jnp.asarray(targets[:8, corl2017.COLUMN["steer"]]),
        "command": jnp.asarray(targets[:8, corl2017.COLUMN["command"]].astype(np.int32)),
    }
    steps = 10
    want_losses, want_update, want_grads = test_conv._train(smoke_config, batch, steps)
    smoke_config.model.conv_impl = "onednn"
    step_losses, update, grads = test_conv._train(smoke_config, batch, steps)
    # One step from the same state: the whole model's gradients, as exact as each conv.
    for g, g0 in zip(jax.tree.leaves(grads), jax.tree.leaves(want_grads), strict=True):
        assert _relative(g, g0) < 1e-5
    # Adam steps: float noise can flip a ReLU unit (see tests/test_conv.py), hence the looser bounds.
    np.testing.assert_allclose(step_losses, want_losses, rtol=1e-3)
    assert np.linalg.norm(update - want_update) < 2e-2 * np.linalg.norm(want_update)


@needs_library
def test_without_bf16_kernels_the_bf16_layers_use_xla(monkeypatch, caplog):
    """Where oneDNN has no bf16 convolutions (AVX2 only), a config that asks for them still runs."""
    shapes = backbone.layer_shapes((88, 200))
    fp32 = conv.resolve("onednn", shapes, "float32")
    monkeypatch.setattr(onednn, "bf16_status", lambda: (False, "no bf16 kernels for this CPU"))
    with caplog.at_level(logging.WARNING, logger=conv.__name__):
        assert conv.resolve("onednn_bf16", shapes, "float32") == ("xla",) * len(shapes)
        assert conv.resolve("onednn", shapes, "bfloat16") == ("xla",) * len(shapes)
    assert "no bf16 kernels for this CPU" in caplog.text and "those layers use 'xla'" in caplog.text
    assert conv.resolve("onednn", shapes, "float32") == fp32 == ("onednn",) * len(shapes)  # fp32 keeps oneDNN
    assert "onednn" not in conv.candidates(shapes[0], jnp.bfloat16)
    assert "onednn" in conv.candidates(shapes[0], jnp.float32)


@needs_library
def test_the_bf16_probe_tells_the_truth():
    shape = backbone.layer_shapes((88, 200))[1]
    params, x, _ = conv.example_inputs(shape, jnp.bfloat16, batch=1)
    run = jax.jit(lambda p, x: conv.conv(p, x, shape.stride, "onednn"))
    if onednn.bf16_available():
        assert run(params, x).dtype == jnp.bfloat16
    else:
        with pytest.raises(jax.errors.JaxRuntimeError, match="could not create a primitive"):
            jax.block_until_ready(run(params, x))


@needs_bf16
def test_the_closed_loops_bf16_precision_runs_every_conv_on_onednn_bf16_and_steers_alike(smoke_config):
    from jaxdrive import models
    from jaxdrive.evaluation import evaluate
    from jaxdrive.models import driving_model

    predictor = models.Predictor(driving_model.spec_from_config(smoke_config.model))
    assert evaluate.with_precision(predictor, "float32") is predictor
    bf16 = evaluate.with_precision(predictor, "bfloat16")
    assert bf16.spec.conv_impl == ("onednn_bf16",) * len(backbone.LAYERS)
    params = driving_model.init(predictor.spec, jax.random.PRNGKey(0))
    frames = jax.random.randint(jax.random.PRNGKey(1), (4, 88, 200, 3), 0, 256).astype(jnp.uint8)
    commands = jnp.asarray([2, 3, 4, 5])
    want, got = predictor(params, frames, commands), bf16(params, frames, commands)
    assert _relative(got["steer"], want["steer"]) < 5e-2
    assert not np.array_equal(np.asarray(got["steer"]), np.asarray(want["steer"]))  # it did run bf16
    with pytest.raises(ValueError, match="expected one of float32, bfloat16"):
        evaluate.with_precision(predictor, "float16")


@needs_library
def test_bf16_precision_where_onednn_has_no_bf16_kernels_is_an_error_naming_why(smoke_config, monkeypatch):
    from jaxdrive import models
    from jaxdrive.evaluation import evaluate
    from jaxdrive.models import driving_model

    monkeypatch.setattr(onednn, "bf16_status", lambda: (False, "no bf16 kernels for this CPU"))
    predictor = models.Predictor(driving_model.spec_from_config(smoke_config.model))
    with pytest.raises(ValueError, match="no bf16 kernels for this CPU"):
        evaluate.with_precision(predictor, "bfloat16")
