"""The convolution algorithms: exact against XLA's conv, the default bit for bit today's, 'auto'."""

import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from experiments import paper
from jaxdrive import augment, config_checks, losses, train
from jaxdrive.data import corl2017
from jaxdrive.models import backbone, driving_model
from jaxdrive.ops import conv
from jaxdrive.train_state import create_train_state

RESOLUTIONS = ((88, 200), (264, 600))
CASES = [
    (hw, i, name)
    for hw in RESOLUTIONS
    for i, shape in enumerate(backbone.layer_shapes(hw))
    for name in conv.candidates(shape)
]


def _relative(a, b):
    """max |a - b| / max |b|."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _reference(params, x, stride):
    y = lax.conv_general_dilated(
        x, params["w"], (stride, stride), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC")
    )
    return y + params["b"]


def _value_and_vjp(fn, params, x, g):
    y, vjp = jax.vjp(fn, params, x)
    return y, *vjp(g)


@pytest.mark.parametrize(
    ("hw", "layer", "name"), CASES, ids=[f"{h}x{w}-conv{i + 1}-{n}" for (h, w), i, n in CASES]
)
def test_forward_and_gradients_match_xla_conv(hw, layer, name):
    shape = backbone.layer_shapes(hw)[layer]
    params, x, g = conv.example_inputs(shape, jnp.float32, batch=2, seed=layer)
    got = jax.jit(functools.partial(_value_and_vjp, lambda p, x: conv.conv(p, x, shape.stride, name)))
    want = jax.jit(functools.partial(_value_and_vjp, lambda p, x: _reference(p, x, shape.stride)))
    (y, dp, dx), (y0, dp0, dx0) = got(params, x, g), want(params, x, g)
    assert y.shape == y0.shape == (2, *shape.out_hw(), shape.out_channels)
    errors = {
        "forward": _relative(y, y0),
        "input grad": _relative(dx, dx0),
        "weight grad": _relative(dp["w"], dp0["w"]),
        "bias grad": _relative(dp["b"], dp0["b"]),
    }
    assert max(errors.values()) < 1e-5, errors


# Today's xla_conv.conv, frozen: the default must stay this, bit for bit.
def _todays_direct(x, w, stride):
    return lax.conv_general_dilated(
        x, w, (stride, stride), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC")
    )


def _todays_space_to_depth(x, w, s):
    k = w.shape[0]
    b, h, wd, c = x.shape
    out_h, out_w = (h - k) // s + 1, (wd - k) // s + 1
    hp, wp = -(-h // s) * s, -(-wd // s) * s
    if (hp, wp) != (h, wd):
        x = jnp.pad(x, ((0, 0), (0, hp - h), (0, wp - wd), (0, 0)))
    x = x.reshape(b, hp // s, s, wp // s, s, c).transpose(0, 1, 3, 2, 4, 5).reshape(b, hp // s, wp // s, -1)
    kb = -(-k // s)
    w = jnp.pad(w, ((0, kb * s - k), (0, kb * s - k), (0, 0), (0, 0)))
    w = w.reshape(kb, s, kb, s, c, -1).transpose(0, 2, 1, 3, 4, 5).reshape(kb, kb, s * s * c, -1)
    return _todays_direct(x, w, 1)[:, :out_h, :out_w]


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _todays_strided(x, w, stride):
    return _todays_direct(x, w, stride)


_todays_strided.defvjp(
    lambda x, w, s: (_todays_direct(x, w, s), (x, w)),
    lambda s, res, g: jax.vjp(lambda x, w: _todays_space_to_depth(x, w, s), *res)[1](g),
)


def _todays_backbone(params, x):
    for p, (_, stride, _) in zip(params, backbone.LAYERS, strict=True):
        w = p["w"].astype(x.dtype)
        y = _todays_strided(x, w, stride) if stride > 1 and x.shape[-1] >= 8 else _todays_direct(x, w, stride)
        x = jax.nn.relu(y + p["b"].astype(x.dtype))
    return x


def test_default_is_todays_conv_bit_for_bit():
    spec = driving_model.spec_from_config(paper.get_config().model)
    assert spec.conv_impl == ("xla",) * len(backbone.LAYERS)
    params = backbone.init(jax.random.PRNGKey(0))
    images = jax.random.uniform(jax.random.PRNGKey(1), (2, 88, 200, 3))

    def loss(apply, p, x):
        return jnp.sum(apply(p, x) ** 2)

    results = [
        jax.jit(jax.value_and_grad(functools.partial(loss, apply), argnums=(0, 1)))(params, images)
        for apply in (
            _todays_backbone,
            backbone.apply,
            functools.partial(backbone.apply, conv_impl=spec.conv_impl),
        )
    ]
    for result in results[1:]:
        jax.tree.map(np.testing.assert_array_equal, result, results[0])


def test_conv_impl_names_and_clear_errors():
    specs = [(k, s) for k, s, _ in backbone.LAYERS]
    assert conv.parse("xla", specs) == ("xla",) * 5
    assert conv.parse("winograd", specs) == ("xla", "xla", "xla", "winograd", "winograd")
    assert conv.parse("space_to_depth", specs) == ("space_to_depth",) * 3 + ("xla",) * 2
    assert conv.parse("xla, auto,im2col,winograd,auto", specs) == (
        "xla",
        "auto",
        "im2col",
        "winograd",
        "auto",
    )
    for bad, reason in (
        ("fft", "unknown name 'fft'"),
        ("xla,xla", "2 names for 5 layers"),
        ("winograd,xla,xla,xla,xla", "layer 1 (5x5, stride 2) cannot use 'winograd'"),
        (3, "not a string"),
    ):
        with pytest.raises(ValueError, match="config.model.conv_impl") as e:
            conv.parse(bad, specs)
        assert (
            reason in str(e.value) and "'auto'" in str(e.value) and "layer 4 (3x3, stride 1)" in str(e.value)
        )


def test_config_checks_name_the_field_and_do_not_measure(monkeypatch):
    config = paper.get_config()
    config.model.conv_impl = "winograd,nope"
    with pytest.raises(ValueError, match=r"config.model.conv_impl='winograd,nope'"):
        config_checks.check_config(config)
    monkeypatch.setattr(conv, "measure", lambda *a, **k: pytest.fail("check_config measured"))
    config.model.conv_impl = "auto"
    config_checks.check_config(config)


@pytest.mark.parametrize("value", (*conv.ALGORITHMS, "auto"))
def test_paper_config_valid_under_every_choice(value):
    config = paper.get_config()
    config.model.conv_impl = value
    spec = driving_model.spec_from_config(config.model, measure_conv=False)
    assert len(spec.conv_impl) == len(backbone.LAYERS)


def test_configs_without_the_field_are_xla():
    config = paper.get_config()
    del config.model["conv_impl"]  # e.g. a checkpoint's config saved before the field
    assert driving_model.spec_from_config(config.model).conv_impl == ("xla",) * 5


def test_auto_measures_once_per_shape_and_dtype_then_reads_the_cache(tmp_path):
    path = tmp_path / "conv.json"
    shape = backbone.layer_shapes((88, 200))[3]  # 3x3 stride 1
    calls = []

    def timer(name, shape, dtype, batch):
        calls.append((name, jnp.dtype(dtype).name, batch))
        return {"winograd": 1.0, "im2col": 3.0}.get(name, 2.0)

    assert conv.choose(shape, jnp.float32, 64, timer, path) == "winograd"
    assert sorted(n for n, _, _ in calls) == sorted(conv.candidates(shape))
    assert conv.choose(shape, jnp.float32, 64, timer, path) == "winograd"
    assert len(calls) == len(conv.candidates(shape))  # from the cache
    entry = json.loads(path.read_text())[conv.cache_key(shape, jnp.float32, 64)]
    assert entry["choice"] == "winograd" and entry["seconds"]["im2col"] == 3.0
    conv.choose(shape, jnp.bfloat16, 64, timer, path)
    bf16 = conv.candidates(shape, jnp.bfloat16)  # without oneDNN where it has no bf16 convs here
    assert len(calls) == len(conv.candidates(shape)) + len(bf16)  # another dtype: measured again
    assert len(json.loads(path.read_text())) == 2


def test_auto_reads_a_prewritten_cache_from_the_env_path(tmp_path, monkeypatch):
    path = tmp_path / "sub" / "cache.json"
    monkeypatch.setenv(conv.CACHE_ENV, str(path))
    assert conv.cache_path() == path
    shapes = backbone.layer_shapes((88, 200))
    want = ("space_to_depth_winograd", "space_to_depth", "chunked_wgrad", "winograd", "im2col")
    _write_cache(path, shapes, want)
    monkeypatch.setattr(conv, "measure", lambda *a, **k: pytest.fail("measured despite the cache"))
    config = paper.get_config()
    config.model.image_hw = (88, 200)
    config.model.conv_impl = "auto"
    assert driving_model.spec_from_config(config.model).conv_impl == want
    path.write_text("{not json")  # unreadable: measured again and rewritten
    monkeypatch.setattr(conv, "measure", lambda name, *a: 0.0 if name == "im2col" else 1.0)
    assert driving_model.spec_from_config(config.model).conv_impl == ("im2col",) * 5


def _write_cache(path, shapes, names):
    entries = {
        conv.cache_key(s, jnp.float32): {"choice": n, "seconds": {n: 1.0}}
        for s, n in zip(shapes, names, strict=True)
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(entries))


def _train(config, batch, steps):
    """(loss per step, all parameters' total update, flattened; the first step's gradients)."""
    state = create_train_state(config, jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    frames = batch["frames"]
    if config.data.augment:
        frames = augment.augment(jax.random.fold_in(key, 0), frames)
    first_grads = jax.jit(
        jax.grad(
            lambda p: losses.steer_loss(state.predictor.predict(p, frames, batch["command"]), batch["steer"])
        )
    )(state.params)
    start = jax.tree.map(np.asarray, state.params)
    step = jax.jit(functools.partial(train.train_step, config), donate_argnums=0)
    step_losses = []
    for _ in range(steps):
        state, metrics = step(state, batch, key)
        step_losses.append(float(metrics["loss"]))
    update = jax.tree.map(lambda a, b: np.asarray(a) - b, state.params, start)
    return np.asarray(step_losses), np.concatenate([u.ravel() for u in jax.tree.leaves(update)]), first_grads


def test_train_steps_under_other_algorithms_match_xla(smoke_config, corl2017_folder, tmp_path, monkeypatch):
    rgb, targets = corl2017.read_file(sorted(Path(corl2017_folder).glob("*.h5"))[0])
    batch = {
        "frames": jnp.asarray(rgb[:8]),
        "steer": jnp.asarray(targets[:8, corl2017.COLUMN["steer"]]),
        "command": jnp.asarray(targets[:8, corl2017.COLUMN["command"]].astype(np.int32)),
    }
    want_losses, want_update, want_grads = _train(smoke_config, batch, 20)
    # 'auto' from a pre-written cache that picks a different algorithm for every layer.
    path = tmp_path / "conv.json"
    monkeypatch.setenv(conv.CACHE_ENV, str(path))
    mixed = ("space_to_depth_winograd", "space_to_depth", "chunked_wgrad", "winograd", "im2col")
    _write_cache(path, backbone.layer_shapes(smoke_config.model.image_hw), mixed)
    smoke_config.model.conv_impl = "auto"
    step_losses, update, grads = _train(smoke_config, batch, 20)
    # One step from the same state: the whole model's gradients, as exact as each conv.
    for g, g0 in zip(jax.tree.leaves(grads), jax.tree.leaves(want_grads), strict=True):
        assert _relative(g, g0) < 1e-5
    # 20 Adam steps: float noise can flip a ReLU unit at its boundary, and Adam then moves
    # its parameters by ~lr per step differently (seen with 'winograd': 6e-3 of the total
    # update, 3e-4 relative in the losses; without a flip 2e-5 and 3e-6).
    np.testing.assert_allclose(step_losses, want_losses, rtol=1e-3)
    assert np.linalg.norm(update - want_update) < 2e-2 * np.linalg.norm(want_update)
