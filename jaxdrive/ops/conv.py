"""Convolution algorithms for the backbone's VALID NHWC/HWIO convs, one chosen per layer.

Every algorithm of ALGORITHMS computes the same sums as `lax.conv_general_dilated`
(up to float rounding; tests/test_conv.py holds them to 1e-5 relative in fp32),
so the choice among them is one of speed only (INEXACT ones, named only, trade
precision too):

- `xla`: today's path, `xla_conv.conv` as it is (XLA's convolution; strided convs
  on >= 8 channels take their gradients via space-to-depth). The default.
- `winograd`: Winograd F(2,3) for 3x3 stride-1 convs. Input and output
  transforms are elementwise, the core is one batched matmul over the 16
  transform points; autodiff gives a Winograd-shaped backward. (F(4,3) with
  the usual points 0, +-1, +-2 missed by up to 9e-6 relative at batch 2,
  too near the 1e-5 bound to keep.)
- `space_to_depth`: a stride-s conv as a stride-1 conv over s x s blocks
  (`xla_conv.space_to_depth`), forward and backward;
  `space_to_depth_winograd`: the same with the inner 3x3 conv (5x5 stride 2)
  as Winograd F(2,3).
- `chunked_wgrad`: forward and input gradient as `xla`; the weight gradient as
  im2col patches contracted with the output gradient in CHUNKS pieces over the
  batch x spatial axis, summed (a `custom_vjp`).
- `im2col`: explicit patches times the [k*k*C, out] weight matrix, one GEMM.
- `onednn`: oneDNN's convolution primitives (forward with bias, backward data,
  backward weights + bias) as XLA FFI custom calls (`jaxdrive.ops.onednn`,
  a C++ library that `make install` builds). Operands in x's dtype, exact in
  fp32 like the others. Applies to every layer where the library loads and the
  backend is the CPU, to none elsewhere. In the backbone (`conv_relu`) it also
  runs the layer's ReLU: a post-op of the forward primitive, and its gradient
  mask inside the weight-gradient call.
- `onednn_bf16` (in INEXACT, not in ALGORITHMS): the same with x, w and the
  output gradient rounded to bfloat16 (sums, outputs and gradients in fp32 for
  an fp32 model), so oneDNN runs its AMX bf16 kernels. Not exact: within
  BF16_TOLERANCE (1e-2 relative, measured <= 3e-3) of the fp32 conv. Never
  picked by 'auto'; only when named.

`model.conv_impl` picks them (`resolve`): 'xla'; 'auto'; one algorithm name
(where it applies, 'xla' elsewhere); or one name per layer, comma-separated,
each an algorithm or 'auto'. A oneDNN name where the library is not
available (not built, or not loadable; `onednn.reason()` says why) falls back
to 'xla' with a logged warning, in either form, so a config runs everywhere.
'auto' measures every algorithm of ALGORITHMS that applies to a layer,
forward + backward at batch AUTO_BATCH, once per (layer shape, dtype,
backend), and keeps the fastest in a JSON file (`cache_path`), as cuDNN's
benchmark mode does. It measures when the model is built, outside any jit.
"""

import functools
import json
import logging
import os
import platform
import statistics
import time
import typing
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import files
from jaxdrive.ops import onednn, xla_conv

# Exact algorithms (fp32: within 1e-5 of XLA's conv), the ones 'auto' measures.
ALGORITHMS = (
    "xla",
    "winograd",
    "space_to_depth",
    "space_to_depth_winograd",
    "chunked_wgrad",
    "im2col",
    "onednn",
)
# Algorithms that change the numbers (bf16 operands), used only where named.
INEXACT = ("onednn_bf16",)
NAMES = ALGORITHMS + INEXACT
ONEDNN = ("onednn", "onednn_bf16")
BF16_TOLERANCE = 1e-2  # onednn_bf16 vs the fp32 conv: max |a - b| / max |b| (tests/test_conv_onednn.py)
AUTO = "auto"
AUTO_BATCH = 64  # the paper's batch, and every experiment's but smoke's
CHUNKS = 16  # the probe: 16 summed chunks ran a weight-gradient dot 1.8x faster than one
CACHE_ENV = "JAXDRIVE_CONV_CACHE"


log = logging.getLogger(__name__)


def applies(name, kernel, stride):
    """Whether algorithm `name` can compute a kernel x kernel, stride-`stride` conv here."""
    if name in ONEDNN:
        return onednn.available()
    if name == "winograd":
        return kernel == 3 and stride == 1
    if name == "space_to_depth":
        return stride > 1
    if name == "space_to_depth_winograd":
        return stride > 1 and -(-kernel // stride) == 3
    return name in ALGORITHMS


def conv(params, x, stride, algorithm="xla"):
    """VALID convolution of NHWC `x` with HWIO weights, plus bias, by `algorithm`."""
    if algorithm == "xla":
        return xla_conv.conv(params, x, stride)
    if algorithm in ONEDNN:
        return _onednn(params, x, stride, algorithm)
    w = params["w"].astype(x.dtype)
    return _KERNELS[algorithm](x, w, stride) + params["b"].astype(x.dtype)


def conv_relu(params, x, stride, algorithm="xla"):
    """relu(conv(params, x, stride, algorithm)): a backbone layer.

    The oneDNN algorithms fuse the ReLU into the convolution primitive (a
    post-op), saving one pass over the activation forward; the others apply
    `jax.nn.relu` after the conv, which XLA fuses where it can. Same values
    and gradients either way.
    """
    if algorithm in ONEDNN:
        return _onednn(params, x, stride, algorithm, relu=True)
    return jax.nn.relu(conv(params, x, stride, algorithm))


def _onednn(params, x, stride, algorithm, relu=False):
    """`onednn.conv` for the name `algorithm` ('onednn_bf16': bf16 operands)."""
    compute_dtype = jnp.bfloat16 if algorithm == "onednn_bf16" else None
    return onednn.conv(x, params["w"], params["b"], stride, compute_dtype, relu=relu)


# Winograd F(m, 3) (Lavin & Gray 2016): Y = A^T [(G g G^T) * (B^T d B)] A per
# (m+2) x (m+2) input tile d, m x m output tile; F(2, 3) here.
_F23 = {
    "m": 2,
    "BT": ((1, 0, -1, 0), (0, 1, 1, 0), (0, -1, 1, 0), (0, 1, 0, -1)),
    "G": ((1, 0, 0), (0.5, 0.5, 0.5), (0.5, -0.5, 0.5), (0, 0, 1)),
    "AT": ((1, 1, 1, 0), (0, 1, -1, -1)),
}


def _combine(matrix, items):
    """[sum_j matrix[i][j] * items[j] for each row i], as elementwise adds (zeros skipped)."""
    out = []
    for row in matrix:
        acc = None
        for coef, item in zip(row, items, strict=True):
            if coef == 0:
                continue
            term = item if coef == 1 else -item if coef == -1 else item * coef
            acc = term if acc is None else acc + term
        out.append(acc)
    return out


def _winograd(x, w, stride):
    """3x3 stride-1 VALID conv as Winograd F(2, 3); x is zero-padded to whole tiles, then cropped."""
    del stride  # 1, checked by `applies`
    f = _F23
    m, alpha = f["m"], f["m"] + 2
    b, h, wd, c = x.shape
    out_h, out_w = h - 2, wd - 2
    th, tw = -(-out_h // m), -(-out_w // m)
    x = jnp.pad(x, ((0, 0), (0, m * th + 2 - h), (0, m * tw + 2 - wd), (0, 0)))
    # Tiles: d[i][j] = x[:, m*ty + i, m*tx + j] for tile (ty, tx), each [B, th, tw, C].
    rows = [x[:, i : i + m * th : m] for i in range(alpha)]
    rows = _combine(f["BT"], rows)  # B^T along the tile's rows
    v = []
    for r in rows:
        cols = _combine(f["BT"], [r[:, :, j : j + m * tw : m] for j in range(alpha)])
        v.extend(cols)  # ... and along its columns: v[xi * alpha + nu]
    v = jnp.stack(v).reshape(alpha * alpha, b * th * tw, c)
    u = _combine(f["G"], [w[i] for i in range(3)])  # G g: [alpha][3, C, K]
    u = [t for row in u for t in _combine(f["G"], [row[j] for j in range(3)])]  # (G g) G^T
    u = jnp.stack(u)  # [alpha^2, C, K]
    mm = jnp.einsum("tpc,tck->tpk", v, u).reshape(alpha, alpha, b, th, tw, -1)
    y = _combine(f["AT"], [mm[i] for i in range(alpha)])  # A^T along rows: [m][alpha, B, th, tw, K]
    y = [_combine(f["AT"], [r[j] for j in range(alpha)]) for r in y]  # ... along columns: [m][m]
    y = jnp.stack([jnp.stack(r, axis=3) for r in y], axis=2)  # [B, th, m, tw, m, K]
    return y.reshape(b, m * th, m * tw, -1)[:, :out_h, :out_w]


def _space_to_depth(x, w, stride):
    return xla_conv.space_to_depth(x, w, stride)


def _space_to_depth_winograd(x, w, stride):
    return xla_conv.space_to_depth(x, w, stride, inner=_winograd)


def _patches(x, kernel, stride):
    """im2col: [B, OH, OW, k*k*C], taps in HWIO order (row, column, channel)."""
    _, h, wd, _ = x.shape
    out_h, out_w = (h - kernel) // stride + 1, (wd - kernel) // stride + 1
    taps = [
        x[:, i : i + stride * (out_h - 1) + 1 : stride, j : j + stride * (out_w - 1) + 1 : stride]
        for i in range(kernel)
        for j in range(kernel)
    ]
    p = jnp.stack(taps, axis=3)  # [B, OH, OW, k*k, C]
    return p.reshape(*p.shape[:3], -1)


def _im2col(x, w, stride):
    k = w.shape[0]
    p = _patches(x, k, stride)
    return jnp.einsum("bhwp,po->bhwo", p, w.reshape(-1, w.shape[-1]))


def _weight_grad_chunked(x, g, kernel, stride, chunks=CHUNKS):
    """dL/dw [k, k, C, K] = patches^T g, as `chunks` contractions over batch x spatial, summed."""
    p = _patches(x, kernel, stride)
    p = p.reshape(-1, p.shape[-1])  # [L, k*k*C]
    g = g.reshape(-1, g.shape[-1])  # [L, K]
    pad = -p.shape[0] % chunks
    if pad:  # zero rows add nothing
        p = jnp.pad(p, ((0, pad), (0, 0)))
        g = jnp.pad(g, ((0, pad), (0, 0)))
    p = p.reshape(chunks, -1, p.shape[-1])
    g = g.reshape(chunks, -1, g.shape[-1])
    dw = jnp.einsum("zlp,zlk->zpk", p, g).sum(0)
    return dw.reshape(kernel, kernel, x.shape[-1], -1)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _chunked_wgrad(x, w, stride):
    return xla_conv.direct(x, w, stride)


def _chunked_wgrad_fwd(x, w, stride):
    return xla_conv.direct(x, w, stride), (x, w)


def _chunked_wgrad_bwd(stride, residuals, g):
    x, w = residuals
    if stride > 1 and x.shape[-1] >= xla_conv.SPACE_TO_DEPTH_MIN_CHANNELS:  # as `xla`
        input_conv = functools.partial(xla_conv.space_to_depth, w=w, stride=stride)
    else:
        input_conv = functools.partial(xla_conv.direct, w=w, stride=stride)
    _, vjp = jax.vjp(input_conv, x)
    (dx,) = vjp(g)
    return dx, _weight_grad_chunked(x, g, w.shape[0], stride).astype(w.dtype)


_chunked_wgrad.defvjp(_chunked_wgrad_fwd, _chunked_wgrad_bwd)

_KERNELS = {
    "winograd": _winograd,
    "space_to_depth": _space_to_depth,
    "space_to_depth_winograd": _space_to_depth_winograd,
    "chunked_wgrad": _chunked_wgrad,
    "im2col": _im2col,
}


def parse(value, layer_specs):
    """`model.conv_impl` -> one name per layer ('auto' or an algorithm that applies there).

    layer_specs: [(kernel, stride)] per layer. A clear error names the field,
    the bad value and what is valid.
    """

    def error(reason):
        valid = "; ".join(
            f"layer {i + 1} ({k}x{k}, stride {s}): {', '.join(n for n in NAMES if applies(n, k, s))}"
            for i, (k, s) in enumerate(layer_specs)
        )
        return ValueError(
            f"config.model.conv_impl={value!r}: {reason}; expected 'xla', 'auto', one of "
            f"{NAMES} (used where it applies, 'xla' elsewhere), or {len(layer_specs)} "
            f"comma-separated names, one per layer, each 'auto' or one of [{valid}]"
        )

    if not isinstance(value, str):
        raise error("not a string")
    names = [n.strip() for n in value.split(",")]
    missing = [] if onednn.available() else sorted({n for n in names if n in ONEDNN})
    if missing:  # the machine lacks the library: a config that names it still runs, on XLA
        log.warning(
            "config.model.conv_impl=%r: %s not available (%s); those layers use 'xla'",
            value,
            " and ".join(repr(n) for n in missing),
            onednn.reason(),
        )
        names = ["xla" if n in missing else n for n in names]
    if len(names) == 1:
        (name,) = names
        if name != AUTO and name not in NAMES:
            raise error(f"unknown name {name!r}")
        return tuple(name if name == AUTO or applies(name, k, s) else "xla" for k, s in layer_specs)
    if len(names) != len(layer_specs):
        raise error(f"{len(names)} names for {len(layer_specs)} layers")
    for i, (name, (k, s)) in enumerate(zip(names, layer_specs, strict=True)):
        if name != AUTO and not applies(name, k, s):
            raise error(f"layer {i + 1} ({k}x{k}, stride {s}) cannot use {name!r}")
    return tuple(names)


def resolve(value, layer_shapes, dtype, measure=True, batch=AUTO_BATCH, timer=None, path=None):
    """`model.conv_impl` -> one algorithm per layer, 'auto' entries chosen by `choose`.

    layer_shapes: [LayerShape] per layer. With measure=False (checking a
    config) 'auto' entries stay 'auto'.
    """
    names = parse(value, [(s.kernel, s.stride) for s in layer_shapes])
    names = _without_unsupported_bf16(value, names, dtype)
    if not measure:
        return names
    return tuple(
        choose(shape, dtype, batch, timer, path) if name == AUTO else name
        for name, shape in zip(names, layer_shapes, strict=True)
    )


def runs_here_in(name, dtype):
    """False where `name` would run bf16 operands ('onednn_bf16', or 'onednn' in a bf16 model)
    and oneDNN has no bf16 convolutions on this CPU (AVX2 only); True otherwise."""
    bf16_operands = name == "onednn_bf16" or (name in ONEDNN and jnp.dtype(dtype) == jnp.bfloat16)
    return not bf16_operands or onednn.bf16_available()


def _without_unsupported_bf16(value, names, dtype):
    """names, with 'xla' for the oneDNN layers that would run bf16 operands where oneDNN cannot."""
    if all(runs_here_in(n, dtype) for n in names):
        return names
    log.warning(
        "config.model.conv_impl=%r with compute_dtype %s: %s; those layers use 'xla'",
        value,
        jnp.dtype(dtype).name,
        onednn.bf16_status()[1],
    )
    return tuple(n if runs_here_in(n, dtype) else "xla" for n in names)


class LayerShape(typing.NamedTuple):
    """One conv layer: input (H, W) and channels, kernel, stride, output channels.

    input_grad: whether training needs the gradient of the layer's input (not
    for the first layer, whose input is the image).
    """

    in_hw: tuple
    in_channels: int
    kernel: int
    stride: int
    out_channels: int
    input_grad: bool = True

    def out_hw(self):
        (h, w), k, s = self.in_hw, self.kernel, self.stride
        return (h - k) // s + 1, (w - k) // s + 1

    def flops(self, batch):
        """Multiply-adds x 2 of the direct conv's forward (Winograd's savings not counted)."""
        oh, ow = self.out_hw()
        return 2 * batch * oh * ow * self.out_channels * self.kernel**2 * self.in_channels


def candidates(shape, dtype=jnp.float32):
    """The exact algorithms that can run `shape` here ('auto' picks among these; never INEXACT)."""
    return tuple(n for n in ALGORITHMS if applies(n, shape.kernel, shape.stride) and runs_here_in(n, dtype))


def cache_path():
    """$JAXDRIVE_CONV_CACHE, else ~/.cache/jaxdrive/conv_algorithms.json."""
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else Path.home() / ".cache" / "jaxdrive" / "conv_algorithms.json"


def cpu_name():
    """The CPU's model name (/proc/cpuinfo), else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cache_key(shape, dtype, batch=AUTO_BATCH):
    """The cache entry's name: backend (device, CPU, core count, JAX version), dtype, shape.

    With the oneDNN library loaded the backend part names its version too, so
    choices measured without it are not taken for a process that has it.
    """
    device = f"{jax.default_backend()}:{jax.devices()[0].device_kind}:{cpu_name()}"
    machine = f"{device}:{os.cpu_count()}cpu:jax{jax.__version__}"
    if onednn.available():
        machine += f":onednn{onednn.status().version}"
    (h, w), c, k, s, o, dx = shape
    # '+relu': timed as the backbone runs a layer (conv_relu); entries timed without it are not reused.
    grads = "dx,dw" if dx else "dw"
    return f"{machine}|{jnp.dtype(dtype).name}|x{batch}x{h}x{w}x{c}|k{k}s{s}o{o}+relu|{grads}"


def _read_cache(path):
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}  # missing or unreadable: measure again, rewrite it
    return data if isinstance(data, dict) else {}


def _write_cache(path, key, entry):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = _read_cache(path)  # merge: another process may have added entries meanwhile
    data[key] = entry
    files.write_text_atomic(path, json.dumps(data, indent=1, sort_keys=True))


def choose(shape, dtype, batch=AUTO_BATCH, timer=None, path=None):
    """The fastest algorithm for one layer: from the cache, else measured and cached.

    timer(name, shape, dtype, batch) -> seconds of one forward + backward
    (default `measure`).
    """
    path = cache_path() if path is None else Path(path)
    key = cache_key(shape, dtype, batch)
    cached = _read_cache(path).get(key)
    if isinstance(cached, dict) and cached.get("choice") in candidates(shape, dtype):
        return cached["choice"]
    if jax.process_count() > 1:
        raise ValueError(
            f"config.model.conv_impl='auto': no cached choice for {key} in {path}, and with "
            f"{jax.process_count()} processes each would measure on its own and might pick "
            "differently; fill the cache in a one-process run first, or name the algorithms"
        )
    timer = timer or measure
    seconds = {name: float(timer(name, shape, dtype, batch)) for name in candidates(shape, dtype)}
    choice = min(seconds, key=seconds.get)  # ties go to the first, 'xla'
    _write_cache(path, key, {"choice": choice, "seconds": seconds})
    return choice


def step_fn(name, shape):
    """jit(inputs -> gradients) of one layer under `name`: forward + backward, as training runs it.

    Gradients of sum(conv_relu(x) * g) for the weights (and the input if
    shape.input_grad); call it as fn(params, x, g). The ReLU is in, as in the
    backbone, so that an algorithm that fuses it (oneDNN) is credited for that.
    """

    def loss(p, x, g):
        return jnp.sum(conv_relu(p, x, shape.stride, name) * g)

    return jax.jit(jax.grad(loss, argnums=(0, 1) if shape.input_grad else 0))


def forward_fn(name, shape):
    """jit(conv_relu) of one layer under `name`: a backbone layer's forward."""
    return jax.jit(lambda p, x: conv_relu(p, x, shape.stride, name))


def example_inputs(shape, dtype, batch, seed=0):
    """(params, x, g): random weights, input and output gradient for one layer."""
    rng = np.random.default_rng(seed)
    k, c, o = shape.kernel, shape.in_channels, shape.out_channels
    params = {
        "w": jnp.asarray(rng.standard_normal((k, k, c, o)) / np.sqrt(k * k * c), jnp.float32),
        "b": jnp.asarray(rng.standard_normal(o), jnp.float32),
    }
    x = jnp.asarray(rng.standard_normal((batch, *shape.in_hw, c)), dtype)
    g = jnp.asarray(rng.standard_normal((batch, *shape.out_hw(), o)), dtype)
    return params, x, g


def time_fn(fn, args, calls=3):
    """Median seconds of `calls` calls of the compiled fn(*args), after one warm-up call."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def measure(name, shape, dtype, batch=AUTO_BATCH, calls=3):
    """Seconds of one forward + backward of `name` on random data of `shape` (median of `calls`)."""
    params, x, g = example_inputs(shape, dtype, batch)
    return time_fn(step_fn(name, shape), (params, x, g), calls)
