"""Parameter initialisers and the two layer types, as pure functions over dicts."""

import functools

import jax
import jax.numpy as jnp
from jax import lax


def init_conv(key, kernel, in_channels, out_channels):
    """{'w': [k, k, in, out] (HWIO), 'b': [out]}, He-normal for the ReLU that follows."""
    w = jax.nn.initializers.he_normal()(key, (kernel, kernel, in_channels, out_channels))
    return {"w": w, "b": jnp.zeros((out_channels,))}


# Strided convs on at least this many input channels take their gradients
# through the space-to-depth formulation (`_conv_space_to_depth`); below it
# (the RGB layer, whose input gradient nobody needs) the direct conv's own
# gradient is faster. Measured on XLA CPU, see benchmarks/README.md.
SPACE_TO_DEPTH_MIN_CHANNELS = 8


def conv(params, x, stride):
    """VALID convolution of NHWC `x` with HWIO weights, plus bias."""
    w = params["w"].astype(x.dtype)
    if stride > 1 and x.shape[-1] >= SPACE_TO_DEPTH_MIN_CHANNELS:
        y = _conv_strided(x, w, stride)
    else:
        y = _conv_direct(x, w, stride)
    return y + params["b"].astype(x.dtype)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _conv_strided(x, w, stride):
    """A strided conv: forward as XLA's direct conv, gradients as space-to-depth.

    Same mathematics both ways. XLA CPU runs the direct strided conv's forward
    faster, but its input gradient (a conv over a dilated map) several times
    slower than the stride-1 convs of the space-to-depth form.
    """
    return _conv_direct(x, w, stride)


def _conv_strided_fwd(x, w, stride):
    return _conv_direct(x, w, stride), (x, w)


def _conv_strided_bwd(stride, residuals, g):
    x, w = residuals
    _, vjp = jax.vjp(lambda x, w: _conv_space_to_depth(x, w, stride), x, w)
    return vjp(g)


_conv_strided.defvjp(_conv_strided_fwd, _conv_strided_bwd)


def _conv_direct(x, w, stride):
    return lax.conv_general_dilated(
        x, w, (stride, stride), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC")
    )


def _conv_space_to_depth(x, w, stride, inner=None):
    """The same VALID strided conv as a stride-1 conv on s x s blocks of the input.

    x is cut into s x s blocks stacked on channels ([B, H/s, W/s, s*s*C]), the
    k x k kernel is zero-padded to a multiple of s and cut the same way
    (ceil(k/s) x ceil(k/s) taps of s*s*C channels). Same sums (the padded taps
    are zeros), but no strided windows, whose gradients XLA CPU runs slowly.
    inner(x, w, 1) runs that stride-1 conv; XLA's direct conv unless given
    (`conv.py` passes Winograd).
    """
    s, k = stride, w.shape[0]
    b, h, wd, c = x.shape
    out_h, out_w = (h - k) // s + 1, (wd - k) // s + 1
    hp, wp = -(-h // s) * s, -(-wd // s) * s
    if (hp, wp) != (h, wd):
        x = jnp.pad(x, ((0, 0), (0, hp - h), (0, wp - wd), (0, 0)))
    x = x.reshape(b, hp // s, s, wp // s, s, c).transpose(0, 1, 3, 2, 4, 5)
    x = x.reshape(b, hp // s, wp // s, s * s * c)
    kb = -(-k // s)
    w = jnp.pad(w, ((0, kb * s - k), (0, kb * s - k), (0, 0), (0, 0)))
    w = w.reshape(kb, s, kb, s, c, -1).transpose(0, 2, 1, 3, 4, 5).reshape(kb, kb, s * s * c, -1)
    return (inner or _conv_direct)(x, w, 1)[:, :out_h, :out_w]


def init_stacked_dense(key, num_stacks, in_features, out_features, scale="lecun"):
    """Dense layers stacked on a leading axis, one per head: w [S, in, out], b [S, out]."""
    init = jax.nn.initializers.he_normal if scale == "he" else jax.nn.initializers.lecun_normal
    w = init(in_axis=-2, out_axis=-1, batch_axis=0)(key, (num_stacks, in_features, out_features))
    return {"w": w, "b": jnp.zeros((num_stacks, out_features))}


def stacked_dense(params, x):
    """x [B, S, in] -> [B, S, out], each stack s with its own weights."""
    return jnp.einsum("bsi,sio->bso", x, params["w"].astype(x.dtype)) + params["b"].astype(x.dtype)
