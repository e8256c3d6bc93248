"""Stored frames -> model input, on the device inside the jitted step (docs/design.md, "Image size")."""

import jax
import jax.numpy as jnp
import numpy as np


def frames_to_images(frames, image_hw):
    """uint8 [B, 88, 200, 3] -> float32 [B, H, W, 3] in [0, 1], bilinear resize (3x by default).

    Integer upscaling factors (the paper's 3x) take `upsample_bilinear`, the
    same values as `jax.image.resize(..., "bilinear")` (to float rounding) in
    a few elementwise passes, about 10x faster on CPU; any other size uses
    `jax.image.resize`.
    """
    images = frames.astype(jnp.float32) / 255.0
    in_hw, image_hw = tuple(images.shape[1:3]), tuple(image_hw)
    if in_hw == image_hw:
        return images
    if all(o % i == 0 and o > i for i, o in zip(in_hw, image_hw, strict=True)):
        # Width first: measured 57 ms against 87 ms height first (batch 64, 3x).
        images = upsample_bilinear(images, image_hw[1] // in_hw[1], axis=2)
        return upsample_bilinear(images, image_hw[0] // in_hw[0], axis=1)
    return jax.image.resize(images, (images.shape[0], *image_hw, images.shape[-1]), "bilinear")


def upsample_bilinear(x, factor, axis):
    """Bilinear upsampling by an integer `factor` along `axis`, half-pixel centres, edges clamped.

    Output sample factor * k + r sits at input coordinate k + o_r with
    o_r = (r + 0.5) / factor - 0.5 in (-0.5, 0.5): it mixes x[k] with its
    neighbour on the side of o_r (the edge sample itself at the borders), as
    `jax.image.resize` does.
    """
    n = x.shape[axis]

    def take(lo, hi):
        return jax.lax.slice_in_dim(x, lo, hi, axis=axis)

    prev = jnp.concatenate([take(0, 1), take(0, n - 1)], axis=axis)
    nxt = jnp.concatenate([take(1, n), take(n - 1, n)], axis=axis)
    outs = []
    for r in range(factor):
        o = np.float32((r + 0.5) / factor - 0.5)
        if o < 0:
            outs.append((1 + o) * x - o * prev)
        elif o > 0:
            outs.append((1 - o) * x + o * nxt)
        else:
            outs.append(x)
    out = jnp.stack(outs, axis=axis + 1)  # [..., n, factor, ...]
    shape = list(x.shape)
    shape[axis] = n * factor
    return out.reshape(shape)
