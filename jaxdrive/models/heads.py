"""The regressor of each head (paper §3.6): Dense 512-128-50-10 (ReLU), then its outputs.

The paper's head has one output, the steer; a braking model's has three
(steer, and throttle and brake before their sigmoid). `init_mlp` and
`apply_mlp` are the unstacked layers of the braking model's measured-speed
input and speed branch.
"""

import jax

from jaxdrive.models import layers


def init(key, num_heads, in_features, hidden_sizes, outputs=1):
    sizes = (in_features, *hidden_sizes, outputs)
    keys = jax.random.split(key, len(sizes) - 1)
    return [
        layers.init_stacked_dense(k, num_heads, n_in, n_out, scale="he" if i < len(keys) - 1 else "lecun")
        for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:], strict=False))
    ]


def apply_all(params, x):
    """x [B, heads, F] -> [B, heads, outputs], every head on its own input row."""
    for p in params[:-1]:
        x = jax.nn.relu(layers.stacked_dense(p, x))
    return layers.stacked_dense(params[-1], x)


def init_mlp(key, in_features, sizes, final_relu=False):
    """Dense layers in_features -> sizes..., ReLU between them (and after the last, with final_relu)."""
    dims = (in_features, *sizes)
    keys = jax.random.split(key, len(sizes))
    last = len(sizes) - 1
    return [
        {
            k: v[0]
            for k, v in layers.init_stacked_dense(
                k, 1, n_in, n_out, scale="he" if i < last or final_relu else "lecun"
            ).items()
        }
        for i, (k, n_in, n_out) in enumerate(zip(keys, dims[:-1], dims[1:], strict=False))
    ]


def apply_mlp(params, x, final_relu=False):
    """x [B, F] -> [B, sizes[-1]]."""
    for i, p in enumerate(params):
        x = x @ p["w"].astype(x.dtype) + p["b"].astype(x.dtype)
        if i < len(params) - 1 or final_relu:
            x = jax.nn.relu(x)
    return x
