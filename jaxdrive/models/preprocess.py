"""Stored frames -> model input, on the device inside the jitted step (SPEC §3)."""

import jax
import jax.numpy as jnp


def frames_to_images(frames, image_hw):
    """uint8 [B, 88, 200, 3] -> float32 [B, H, W, 3] in [0, 1], bilinear resize (3x by default)."""
    images = frames.astype(jnp.float32) / 255.0
    if images.shape[1:3] == tuple(image_hw):
        return images
    return jax.image.resize(images, (images.shape[0], *image_hw, images.shape[-1]), "bilinear")
