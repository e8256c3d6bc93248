"""Per-command visual attention over RoI descriptors (paper §3.5), one block per head.

Heads are stacked on a leading axis so all of them run for every sample; the
command later picks one by a mask (see `driving_model`).
"""

import jax
import jax.numpy as jnp

from jaxdrive.models import layers


def init_joint(key, num_heads, num_regions, region_features):
    """The paper's attention: one linear layer on the concatenated regions, per head."""
    return layers.init_stacked_dense(key, num_heads, num_regions * region_features, num_regions)


def init_independent(key, num_heads, region_features):
    """Ablation: one small linear layer shared by all regions gives each a logit, per head."""
    return layers.init_stacked_dense(key, num_heads, region_features, 1)


def joint_logits(params, regions):
    """regions [B, R, F] -> logits [B, heads, R]: alpha = softmax(r W_a + b_a), r = concat(r_i)."""
    flat = regions.reshape(regions.shape[0], -1)
    w = params["w"].astype(regions.dtype)
    return jnp.einsum("bf,hfr->bhr", flat, w) + params["b"].astype(regions.dtype)


def independent_logits(params, regions):
    """regions [B, R, F] -> logits [B, heads, R], each region scored on its own."""
    w = params["w"].astype(regions.dtype)[..., 0]  # [heads, F]
    return jnp.einsum("brf,hf->bhr", regions, w) + params["b"].astype(regions.dtype)


def weights(logits, temperature=1.0):
    """alpha = softmax(logits / temperature) over regions: [B, heads, R] float32 (the paper: T = 1)."""
    logits = logits.astype(jnp.float32)
    return jax.nn.softmax(logits if temperature == 1.0 else logits / temperature, axis=-1)


def attended(alpha, regions):
    """The weighted sum r_a = sum_i alpha_i r_i: alpha [B, heads, R], regions [B, R, F] -> [B, heads, F]."""
    return jnp.einsum("bhr,brf->bhf", alpha.astype(regions.dtype), regions)


def drop_top_box(key, alpha, rate):
    """Top-box dropout (training only): each head's most attended box removed with chance `rate`.

    alpha [B, heads, R] -> the same weights with, for each (sample, head)
    drawn, the top box's weight set to 0 and the rest renormalised to sum 1,
    so no head can rely on one box alone. The removed box gets no gradient.
    """
    top = jax.nn.one_hot(jnp.argmax(alpha, axis=-1), alpha.shape[-1], dtype=alpha.dtype)
    drop = jax.random.bernoulli(key, rate, alpha.shape[:-1])[..., None] & (top > 0)
    kept = jnp.where(drop, 0.0, alpha)
    return kept / jnp.sum(kept, axis=-1, keepdims=True)
