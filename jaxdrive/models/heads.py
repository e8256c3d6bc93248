"""The steering regressor of each head (paper §3.6): Dense 512-128-50-10 (ReLU), then 1."""

import jax

from jaxdrive.models import layers


def init(key, num_heads, in_features, hidden_sizes):
    sizes = (in_features, *hidden_sizes, 1)
    keys = jax.random.split(key, len(sizes) - 1)
    return [
        layers.init_stacked_dense(k, num_heads, n_in, n_out, scale="he" if i < len(keys) - 1 else "lecun")
        for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:], strict=False))
    ]


def apply(params, x):
    """x [B, heads, F] -> steer [B, heads], every head on its own input row."""
    for p in params[:-1]:
        x = jax.nn.relu(layers.stacked_dense(p, x))
    return layers.stacked_dense(params[-1], x)[..., 0]
