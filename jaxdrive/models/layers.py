"""Parameter initialisers and the heads' stacked dense layer, as pure functions over dicts.

The convolutions themselves are `jaxdrive.ops.conv`'s.
"""

import jax
import jax.numpy as jnp


def init_conv(key, kernel, in_channels, out_channels):
    """{'w': [k, k, in, out] (HWIO), 'b': [out]}, He-normal for the ReLU that follows."""
    w = jax.nn.initializers.he_normal()(key, (kernel, kernel, in_channels, out_channels))
    return {"w": w, "b": jnp.zeros((out_channels,))}


def init_stacked_dense(key, num_stacks, in_features, out_features, scale="lecun"):
    """Dense layers stacked on a leading axis, one per head: w [S, in, out], b [S, out]."""
    init = jax.nn.initializers.he_normal if scale == "he" else jax.nn.initializers.lecun_normal
    w = init(in_axis=-2, out_axis=-1, batch_axis=0)(key, (num_stacks, in_features, out_features))
    return {"w": w, "b": jnp.zeros((num_stacks, out_features))}


def stacked_dense(params, x):
    """x [B, S, in] -> [B, S, out], each stack s with its own weights."""
    return jnp.einsum("bsi,sio->bso", x, params["w"].astype(x.dtype)) + params["b"].astype(x.dtype)
