"""CIL-style photometric augmentation: jit, range, determinism, effect."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive import augment as augment_lib
from jaxdrive.data import synthetic


@pytest.fixture(scope="module")
def frames():
    rgb, _ = synthetic.make_frames_and_targets(np.random.default_rng(0), 8)
    return rgb


@pytest.fixture(scope="module")
def augment():
    return jax.jit(augment_lib.augment)


def test_jit_shape_dtype_and_range(frames, augment):
    out = augment(jax.random.key(0), frames)
    assert out.shape == frames.shape and out.dtype == jnp.uint8
    as_float = augment(jax.random.key(0), frames / 255.0)
    assert as_float.shape == frames.shape and as_float.dtype == jnp.float32
    assert float(as_float.min()) >= 0.0 and float(as_float.max()) <= 1.0
    # The uint8 result is the float one, rounded.
    np.testing.assert_allclose(np.asarray(out), np.asarray(as_float) * 255, atol=0.51)


def test_deterministic_per_key(frames, augment):
    a = augment(jax.random.key(1), frames)
    b = augment(jax.random.key(1), frames)
    c = augment(jax.random.key(2), frames)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.array_equal(np.asarray(a), np.asarray(c))


def test_changes_images_with_per_sample_parameters(frames, augment):
    x = frames.astype(np.float32) / 255
    out = np.asarray(augment(jax.random.key(3), frames)) / 255
    diff = np.abs(out - x).mean(axis=(1, 2, 3))
    assert diff.max() > 0.01
    # Samples get different parameters: their changes are not all alike.
    assert np.ptp(diff) > 1e-3
    # The same frame repeated gets different augmentations per sample.
    same = np.repeat(frames[:1], 4, axis=0)
    out = np.asarray(augment(jax.random.key(4), same))
    assert not all(np.array_equal(out[0], out[i]) for i in range(1, 4))


def test_zero_probabilities_give_the_input(frames):
    off = augment_lib.Strengths(brightness_p=0, contrast_p=0, colour_p=0, blur_p=0, noise_p=0, dropout_p=0)
    out = augment_lib.augment(jax.random.key(0), frames, off)
    np.testing.assert_array_equal(np.asarray(out), frames)


def test_each_op_alone_changes_the_image(frames):
    zero = dict(brightness_p=0, contrast_p=0, colour_p=0, blur_p=0, noise_p=0, dropout_p=0)
    x = frames[:2] / 255
    for op in zero:
        only = augment_lib.Strengths(**{**zero, op: 1.0})
        out = np.asarray(augment_lib.augment(jax.random.key(5), x, only))
        assert np.abs(out - x).mean() > 1e-3, op
        assert out.min() >= 0 and out.max() <= 1, op
