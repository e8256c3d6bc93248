"""oneDNN convolutions as XLA FFI custom calls: conv_impl 'onednn' and 'onednn_bf16' (issue 18).

`conv_ffi.cc` holds four FFI handlers (forward with bias and an optional fused
ReLU, backward data, backward weights + bias, and the same behind ReLU's
backward) for the backbone's VALID NHWC/HWIO convs; `build.py`
compiles it into `_conv_ffi.so` beside this file on `make install`. This module
loads that library (or $JAXDRIVE_ONEDNN_LIB), registers the handlers as XLA
CPU custom-call targets, and wraps them in one `jax.custom_vjp` (`conv`).

`status()` says whether the library loads and why not; `available()` is that
and a CPU default backend (the targets are CPU-only). When it is not available
`conv.applies` is False for both names and the model uses XLA's convs.
`bf16_available()` says whether oneDNN has bf16 convolutions on this CPU
(AVX-512 or AMX; not AVX2 alone); where it has not, `conv.resolve` gives the
layers that would run bf16 operands to XLA.

The calls take their shapes from the arrays, so any batch size works, under jit
or not; under vmap they run one example at a time (vmap_method='sequential').
"""

import ctypes
import functools
import os
import threading
import typing
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

LIBRARY_ENV = "JAXDRIVE_ONEDNN_LIB"  # the .so to load instead of _conv_ffi.so beside this file
DEFAULT_LIBRARY = Path(__file__).resolve().parent / "_conv_ffi.so"
TARGETS = {
    "fwd": "jaxdrive_onednn_conv_fwd",
    "bwd_data": "jaxdrive_onednn_conv_bwd_data",
    "bwd_weights": "jaxdrive_onednn_conv_bwd_weights",
    "relu_bwd_weights": "jaxdrive_onednn_conv_relu_bwd_weights",
}

_lock = threading.Lock()
_registered = {}  # target name -> path of the library whose handler it is


class Status(typing.NamedTuple):
    available: bool
    reason: str  # why not, else ''
    version: str  # oneDNN's version, else ''
    path: Path


def library_path():
    env = os.environ.get(LIBRARY_ENV)
    return Path(env) if env else DEFAULT_LIBRARY


def status(path=None):
    """Load the library at `path` (default `library_path()`) and register its FFI targets, once.

    The first library that loads in a process provides the targets; later paths
    are only checked for loading. Cached per path.
    """
    return _status(Path(path) if path is not None else library_path())


@functools.cache
def _status(path):
    if not path.exists():
        return Status(False, f"{path} does not exist (built by `make install`)", "", path)
    try:
        lib = ctypes.CDLL(str(path))
        handlers = {name: getattr(lib, symbol) for name, symbol in TARGETS.items()}
        version_fn, check_fn = lib.jaxdrive_onednn_version, lib.jaxdrive_onednn_check
    except (OSError, AttributeError) as e:
        return Status(False, f"{path} does not load: {e}", "", path)
    version_fn.restype = check_fn.restype = ctypes.c_char_p
    version = version_fn().decode()
    problem = check_fn().decode()
    if problem:
        return Status(False, f"{path} (oneDNN {version}): {problem}", version, path)
    with _lock:
        if not _registered:
            for name, handler in handlers.items():
                jax.ffi.register_ffi_target(TARGETS[name], jax.ffi.pycapsule(handler), platform="cpu")
                _registered[TARGETS[name]] = path
    return Status(True, "", version, path)


def available():
    """Whether the 'onednn' algorithms can run here: the library loads and the backend is the CPU."""
    if jax.default_backend() != "cpu":
        return False
    return status().available


def reason():
    """Why `available()` is False ('' when it is True)."""
    if jax.default_backend() != "cpu":
        return f"the default backend is {jax.default_backend()!r}, the oneDNN targets are CPU-only"
    return status().reason


@functools.cache
def bf16_status():
    """(supported, reason): whether oneDNN creates bf16 convolutions on this CPU.

    oneDNN's bf16 convolution kernels need AVX-512 (or AMX); on a CPU with AVX2 only it cannot
    create the primitive. Probed once, eagerly, with one tiny forward and backward conv.
    """
    if not available():
        return False, reason()
    with jax.ensure_compile_time_eval():
        x, w = jnp.ones((1, 5, 5, 2), jnp.bfloat16), jnp.ones((3, 3, 2, 2), jnp.bfloat16)
        try:
            y = forward(x, w, jnp.zeros(2), 1, jnp.float32)
            g = jnp.ones(y.shape, jnp.bfloat16)
            dx = backward_data(g, w, (5, 5), 1, jnp.float32)
            jax.block_until_ready((y, dx, backward_weights(x, g, (3, 3), 1)))
        except jax.errors.JaxRuntimeError as e:
            first = str(e).splitlines()[0]
            return False, f"oneDNN {status().version} has no bf16 convolution for this CPU ({first})"
    return True, ""


def bf16_available():
    """Whether bf16 operands ('onednn_bf16', or 'onednn' in a bf16 model) can run here."""
    return bf16_status()[0]


def _require():
    if not available():
        raise RuntimeError(f"the oneDNN conv library is not available: {reason()}")


def _out_hw(in_hw, kernel_hw, stride):
    return tuple((i - k) // stride + 1 for i, k in zip(in_hw, kernel_hw, strict=True))


def forward(x, w, b, stride, out_dtype, relu=False):
    """VALID conv of NHWC x with HWIO w, stride `stride`, plus f32 bias b; y in out_dtype.

    relu: max(y, 0) as oneDNN's post-op, on the f32 sums (no pass of its own).
    """
    _require()  # registers the targets
    n, h, wd, _ = x.shape
    oh, ow = _out_hw((h, wd), w.shape[:2], stride)
    y = jax.ShapeDtypeStruct((n, oh, ow, w.shape[3]), out_dtype)
    call = jax.ffi.ffi_call(TARGETS["fwd"], y, vmap_method="sequential")
    return call(x, w, b.astype(jnp.float32), stride=np.int64(stride), relu=np.int64(bool(relu)))


def backward_data(g, w, in_hw, stride, out_dtype):
    """The input gradient [N, H, W, C] of the conv, from the output gradient g, in out_dtype."""
    _require()  # registers the targets
    dx = jax.ShapeDtypeStruct((g.shape[0], *in_hw, w.shape[2]), out_dtype)
    call = jax.ffi.ffi_call(TARGETS["bwd_data"], dx, vmap_method="sequential")
    return call(g, w, stride=np.int64(stride))


def backward_weights(x, g, kernel_hw, stride):
    """(weight gradient [KH, KW, C, O], bias gradient [O]), both f32."""
    _require()  # registers the targets
    o = g.shape[3]
    shapes = (
        jax.ShapeDtypeStruct((*kernel_hw, x.shape[3], o), jnp.float32),
        jax.ShapeDtypeStruct((o,), jnp.float32),
    )
    if x.shape[0] == 0:  # an empty batch: nothing to sum (oneDNN is not asked)
        return tuple(jnp.zeros(s.shape, s.dtype) for s in shapes)
    call = jax.ffi.ffi_call(TARGETS["bwd_weights"], shapes, vmap_method="sequential")
    return call(x, g, stride=np.int64(stride))


def relu_backward_weights(x, g, y, kernel_hw, stride):
    """The backward of y = relu(conv(x) + b) up to the conv's input: (dw f32, db f32, gz).

    gz = g where y > 0, else 0 (ReLU's gradient, computed by oneDNN under the
    same lock as the conv), the output gradient for `backward_data`. g and y in
    one dtype.
    """
    _require()  # registers the targets
    o = g.shape[3]
    shapes = (
        jax.ShapeDtypeStruct((*kernel_hw, x.shape[3], o), jnp.float32),
        jax.ShapeDtypeStruct((o,), jnp.float32),
        jax.ShapeDtypeStruct(g.shape, g.dtype),
    )
    if x.shape[0] == 0:
        return tuple(jnp.zeros(s.shape, s.dtype) for s in shapes)
    call = jax.ffi.ffi_call(TARGETS["relu_bwd_weights"], shapes, vmap_method="sequential")
    return call(x, g, y.astype(g.dtype), stride=np.int64(stride))


def conv(x, w, b, stride, compute_dtype=None, relu=False):
    """VALID conv of NHWC x with HWIO w plus bias b, by oneDNN; differentiable (custom_vjp).

    compute_dtype: the operands' dtype inside oneDNN (None: x's). bfloat16 with
    f32 x is 'onednn_bf16': x, w and the output gradient rounded to bf16, sums
    in f32, outputs and gradients in x's / w's / b's dtypes.
    relu: return relu(conv + b), the ReLU fused into the forward primitive; its
    gradient is `jax.nn.relu`'s (the output gradient where the output is > 0).
    """
    _require()
    compute_dtype = jnp.dtype(compute_dtype or x.dtype)
    return _conv(x, w, b, int(stride), compute_dtype, bool(relu))


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5))
def _conv(x, w, b, stride, compute_dtype, relu):
    return forward(x.astype(compute_dtype), w.astype(compute_dtype), b, stride, x.dtype, relu)


def _conv_fwd(x, w, b, stride, compute_dtype, relu):
    xc = x.astype(compute_dtype)
    y = forward(xc, w.astype(compute_dtype), b, stride, x.dtype, relu)
    return y, (xc, w, b, y if relu else None)


def _conv_bwd(stride, compute_dtype, relu, residuals, g):
    xc, w, b, y = residuals
    # relu(v) > 0 exactly where v > 0: the mask jax.nn.relu's gradient uses.
    if relu and g.dtype == compute_dtype:  # the mask inside oneDNN's call, beside the weight gradient
        dw, db, gc = relu_backward_weights(xc, g, y, w.shape[:2], stride)
    else:
        if relu:  # onednn_bf16 on an f32 model: mask in g's dtype, then round
            g = jnp.where(y > 0, g, jnp.zeros_like(g))
        gc = g.astype(compute_dtype)
        dw, db = backward_weights(xc, gc, w.shape[:2], stride)
    dx = backward_data(gc, w.astype(compute_dtype), xc.shape[1:3], stride, g.dtype)  # g: x's dtype
    return dx, dw.astype(w.dtype), db.astype(b.dtype)


_conv.defvjp(_conv_fwd, _conv_bwd)
