"""XLA's convolution, the `xla` algorithm of `conv`: strided convs take their gradients as space-to-depth."""

import functools

import jax
import jax.numpy as jnp
from jax import lax

# Strided convs on at least this many input channels take their gradients
# through the space-to-depth formulation (`space_to_depth`); below it
# (the RGB layer, whose input gradient nobody needs) the direct conv's own
# gradient is faster. Measured on XLA CPU, see benchmarks/README.md.
SPACE_TO_DEPTH_MIN_CHANNELS = 8


def conv(params, x, stride):
    """VALID convolution of NHWC `x` with HWIO weights, plus bias."""
    w = params["w"].astype(x.dtype)
    if stride > 1 and x.shape[-1] >= SPACE_TO_DEPTH_MIN_CHANNELS:
        y = _strided(x, w, stride)
    else:
        y = direct(x, w, stride)
    return y + params["b"].astype(x.dtype)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _strided(x, w, stride):
    """A strided conv: forward as XLA's direct conv, gradients as space-to-depth.

    Same mathematics both ways. XLA CPU runs the direct strided conv's forward
    faster, but its input gradient (a conv over a dilated map) several times
    slower than the stride-1 convs of the space-to-depth form.
    """
    return direct(x, w, stride)


def _strided_fwd(x, w, stride):
    return direct(x, w, stride), (x, w)


def _strided_bwd(stride, residuals, g):
    x, w = residuals
    _, vjp = jax.vjp(lambda x, w: space_to_depth(x, w, stride), x, w)
    return vjp(g)


_strided.defvjp(_strided_fwd, _strided_bwd)


def direct(x, w, stride):
    return lax.conv_general_dilated(
        x, w, (stride, stride), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC")
    )


def space_to_depth(x, w, stride, inner=None):
    """The same VALID strided conv as a stride-1 conv on s x s blocks of the input.

    x is cut into s x s blocks stacked on channels ([B, H/s, W/s, s*s*C]), the
    k x k kernel is zero-padded to a multiple of s and cut the same way
    (ceil(k/s) x ceil(k/s) taps of s*s*C channels). Same sums (the padded taps
    are zeros), but no strided windows, whose gradients XLA CPU runs slowly.
    inner(x, w, 1) runs that stride-1 conv; XLA's direct conv unless given
    (`conv` passes Winograd).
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
    return (inner or direct)(x, w, 1)[:, :out_h, :out_w]
