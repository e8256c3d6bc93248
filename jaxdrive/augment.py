"""CIL-style photometric augmentation, on device inside the jitted train step.

Codevilla et al. (ICRA 2018) trained on CoRL2017 with random changes of
brightness, contrast, colour, Gaussian blur, additive Gaussian noise and
(coarse) pixel dropout, each applied to a random subset of the images with
random strength; the geometry is left alone, since steering depends on it.
`augment` does the same with per-sample parameters drawn from one key:

  augment(key, frames uint8 [B, H, W, 3]) -> uint8 [B, H, W, 3]
  augment(key, frames float [B, H, W, 3] in [0, 1]) -> float32, in [0, 1]

The output has the input's kind, so it slots in before the step's
uint8 -> [0, 1] conversion and 3x upsampling (`models.preprocess`); the
work is done in float32 and rounded back for uint8. It is a pure function of
(key, frames): same key, same output. Strengths are
in `Strengths`; the defaults follow the CIL paper's imgaug settings.
"""

import dataclasses

import jax
import jax.numpy as jnp

# ITU-R BT.601 luma and the YIQ basis, for saturation and hue changes.
_LUMA = jnp.asarray([0.299, 0.587, 0.114])
_RGB_TO_YIQ = jnp.asarray([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
_YIQ_TO_RGB = jnp.linalg.inv(_RGB_TO_YIQ)


@dataclasses.dataclass(frozen=True)
class Strengths:
    """Per op: probability that an image gets it, and its range of strength."""

    brightness_p: float = 0.5
    brightness_add: float = 20 / 255  # added to all channels, uniform in +-
    brightness_mul: tuple = (0.8, 1.2)  # multiplied, uniform in range
    contrast_p: float = 0.5
    contrast: tuple = (0.5, 1.5)  # around the image's mean luma
    colour_p: float = 0.5
    saturation: tuple = (0.7, 1.3)
    hue: float = 0.05  # rotation of the chroma plane, fraction of a turn, +-
    blur_p: float = 0.2
    blur_sigma: tuple = (0.0, 1.5)  # pixels
    noise_p: float = 0.3
    noise_std: tuple = (0.0, 0.05)  # of the [0, 1] range, per pixel and channel
    dropout_p: float = 0.3
    dropout_rate: tuple = (0.0, 0.1)  # share of cells set to black
    dropout_cell: int = 8  # coarse dropout cells are 8 x 8 pixels


_BLUR_RADIUS = 3  # 7-tap kernel: enough for sigma <= 1.5


def _per_sample(key, b, lo, hi):
    return jax.random.uniform(key, (b, 1, 1, 1), minval=lo, maxval=hi)


def _gate(key, b, p):
    return jax.random.bernoulli(key, float(p), (b, 1, 1, 1))


def _gaussian_blur(x, sigma):
    """Separable blur with a per-sample sigma [B]; edges replicated; sigma 0 is identity."""
    taps = jnp.arange(-_BLUR_RADIUS, _BLUR_RADIUS + 1, dtype=x.dtype)
    s = jnp.maximum(sigma, 1e-3)[:, None]
    w = jnp.exp(-0.5 * (taps[None] / s) ** 2)
    w = w / w.sum(axis=1, keepdims=True)  # [B, 7]

    def along(x, axis):
        pad = [(0, 0)] * 4
        pad[axis] = (_BLUR_RADIUS, _BLUR_RADIUS)
        xp = jnp.pad(x, pad, mode="edge")
        n = x.shape[axis]
        out = jnp.zeros_like(x)
        for k in range(2 * _BLUR_RADIUS + 1):
            shifted = jax.lax.slice_in_dim(xp, k, k + n, axis=axis)
            out = out + w[:, k, None, None, None] * shifted
        return out

    return along(along(x, 1), 2)


def _rotate_hue(x, turns):
    """Rotates the YIQ chroma plane by `turns` [B] of a full turn."""
    yiq = jnp.einsum("bhwc,dc->bhwd", x, _RGB_TO_YIQ)
    a = 2 * jnp.pi * turns
    cos, sin = jnp.cos(a)[:, None, None], jnp.sin(a)[:, None, None]
    i, q = yiq[..., 1], yiq[..., 2]
    yiq = jnp.stack([yiq[..., 0], cos * i - sin * q, sin * i + cos * q], axis=-1)
    return jnp.einsum("bhwc,dc->bhwd", yiq, _YIQ_TO_RGB)


def augment(key, frames, strengths=Strengths()):
    """frames uint8 [B, H, W, 3] -> uint8, or float in [0, 1] -> float32 in [0, 1]: augmented.

    Each op is applied to each image independently with its probability and a
    strength drawn uniformly from its range. Jit-able; `strengths` is static.
    """
    s = strengths
    is_uint8 = frames.dtype == jnp.uint8
    x = frames.astype(jnp.float32)
    if is_uint8:
        x = x / 255.0
    b, h, w, _ = x.shape
    keys = iter(jax.random.split(key, 16))

    def maybe(p, y_new, y):
        return jnp.where(_gate(next(keys), b, p), y_new, y)

    # Brightness: additive, then multiplicative.
    on = _gate(next(keys), b, s.brightness_p)
    add = _per_sample(next(keys), b, -s.brightness_add, s.brightness_add)
    mul = _per_sample(next(keys), b, *s.brightness_mul)
    x = jnp.where(on, (x + add) * mul, x)

    # Contrast around the mean luma of each image.
    luma = jnp.einsum("bhwc,c->bhw", x, _LUMA)[..., None]
    mean = luma.mean(axis=(1, 2, 3), keepdims=True)
    c = _per_sample(next(keys), b, *s.contrast)
    x = maybe(s.contrast_p, (x - mean) * c + mean, x)

    # Colour: saturation (blend with grey), then hue rotation.
    on = _gate(next(keys), b, s.colour_p)
    sat = _per_sample(next(keys), b, *s.saturation)
    grey = jnp.einsum("bhwc,c->bhw", x, _LUMA)[..., None]
    turns = jax.random.uniform(next(keys), (b,), minval=-s.hue, maxval=s.hue)
    coloured = _rotate_hue(grey + (x - grey) * sat, turns)
    x = jnp.where(on, coloured, x)

    # Gaussian blur.
    sigma = jax.random.uniform(next(keys), (b,), minval=s.blur_sigma[0], maxval=s.blur_sigma[1])
    x = maybe(s.blur_p, _gaussian_blur(x, sigma), x)

    # Additive Gaussian noise, per pixel and channel.
    std = _per_sample(next(keys), b, *s.noise_std)
    x = maybe(s.noise_p, x + std * jax.random.normal(next(keys), x.shape), x)

    # Coarse dropout: black cells of dropout_cell x dropout_cell pixels.
    cell = s.dropout_cell
    gh, gw = -(-h // cell), -(-w // cell)
    rate = _per_sample(next(keys), b, *s.dropout_rate)
    drop = jax.random.uniform(next(keys), (b, gh, gw, 1)) < rate
    drop = jnp.repeat(jnp.repeat(drop, cell, axis=1), cell, axis=2)[:, :h, :w]
    x = maybe(s.dropout_p, jnp.where(drop, 0.0, x), x)

    x = jnp.clip(x, 0.0, 1.0)
    if is_uint8:
        return jnp.round(x * 255.0).astype(jnp.uint8)
    return x
