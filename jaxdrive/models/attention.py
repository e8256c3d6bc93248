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


def attend(logits, regions):
    """Softmax over regions, then the weighted sum r_a = sum_i alpha_i r_i.

    Returns (alpha [B, heads, R] float32, r_a [B, heads, F]).
    """
    alpha = jax.nn.softmax(logits.astype(jnp.float32), axis=-1)
    attended = jnp.einsum("bhr,brf->bhf", alpha.astype(regions.dtype), regions)
    return alpha, attended
