"""Speed of each convolution algorithm per backbone layer, and of the train step under 'auto'.

Per layer and resolution (88 x 200 and 264 x 600, batch 64 by default): the
forward, and forward + backward as training runs it (a backbone layer: conv,
bias and ReLU; weight gradient, and the input gradient except on the first
layer), for every algorithm of
`jaxdrive.ops.conv` that applies (the oneDNN ones where the library is
built; `onednn_bf16`, inexact, is timed too but never counted as fastest). GFLOP/s count the direct conv's
multiply-adds (x2; x3 forward+backward, x2 on the first layer), so Winograd's
saved multiplications show as a higher rate. Then the model's training step
(`bench_model.JaxModel`, the same step as the `model` part) under 'xla' and
under the per-layer choice 'auto' makes at the bench's batch (`conv.resolve`,
through the cache: this run's measurements fill missing entries).

With PyTorch installed (the `bench` group) each layer is also timed as a
PyTorch user runs it (`torch_layer_timings`: channels-last fp32
`conv2d` with bias, ReLU, and its backward, in a spawned process of its own):
the `torch` row beside the JAX algorithms, never counted as fastest. It tells
whether a gap of the whole train step against PyTorch lies in the
convolutions or around them.
"""

import os

import numpy as np

from benchmarks import bench_model, timing

RESOLUTIONS = ((88, 200), (264, 600))
TORCH = "torch"  # the layer's PyTorch row (`torch_layer_timings`)


def layer_timings(hw, batch, calls):
    """{layer: {algorithm: {forward_ms, forward_backward_ms, *_gflop_per_s}}} at input `hw`."""
    import jax.numpy as jnp

    from jaxdrive.models import backbone
    from jaxdrive.ops import conv

    out = {}
    for i, shape in enumerate(backbone.layer_shapes(hw)):
        params, x, g = conv.example_inputs(shape, jnp.float32, batch)
        flops = shape.flops(batch)
        rows = {}
        inexact = tuple(
            n
            for n in conv.INEXACT
            if conv.applies(n, shape.kernel, shape.stride) and conv.runs_here_in(n, jnp.float32)
        )
        for name in conv.candidates(shape) + inexact:
            fwd = conv.time_fn(conv.forward_fn(name, shape), (params, x), calls)
            both = conv.time_fn(conv.step_fn(name, shape), (params, x, g), calls)
            rows[name] = {
                "forward_ms": 1e3 * fwd,
                "forward_backward_ms": 1e3 * both,
                "forward_gflop_per_s": flops / fwd / 1e9,
                "forward_backward_gflop_per_s": (3 if shape.input_grad else 2) * flops / both / 1e9,
            }
        out[_layer_name(i, shape)] = rows
    return out


def torch_layer_timings(hw, batch, calls):
    """{layer: {forward_ms, forward_backward_ms, *_gflop_per_s}} of PyTorch's conv2d (channels
    last, fp32, bias and ReLU; the input gradient except on the first layer), median of `calls`
    after two warm-up calls, in a spawned process so that its thread pool and JAX's never share
    the cores at once."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:
        return pool.apply(_torch_layers, (hw, batch, calls))


def _torch_layers(hw, batch, calls):
    import torch

    from jaxdrive.models import backbone

    torch.set_num_threads(len(os.sched_getaffinity(0)))
    out = {}
    for i, shape in enumerate(backbone.layer_shapes(hw)):
        h, w = shape.in_hw
        x = torch.randn(batch, shape.in_channels, h, w).to(memory_format=torch.channels_last)
        x.requires_grad_(shape.input_grad)
        k = torch.randn(shape.out_channels, shape.in_channels, shape.kernel, shape.kernel) * 0.05
        k = k.to(memory_format=torch.channels_last).requires_grad_()
        b = torch.zeros(shape.out_channels, requires_grad=True)
        fwd = _torch_median(torch, x, k, b, shape.stride, False, calls)
        both = _torch_median(torch, x, k, b, shape.stride, True, calls)
        flops = shape.flops(batch)
        out[_layer_name(i, shape)] = {
            "forward_ms": 1e3 * fwd,
            "forward_backward_ms": 1e3 * both,
            "forward_gflop_per_s": flops / fwd / 1e9,
            "forward_backward_gflop_per_s": (3 if shape.input_grad else 2) * flops / both / 1e9,
        }
    return out


def _torch_median(torch, x, k, b, stride, backward, calls):
    """Median seconds of one conv2d + bias + ReLU (and its backward), after two warm-up calls."""
    import time

    def call():
        with torch.set_grad_enabled(backward):
            y = torch.relu(torch.nn.functional.conv2d(x, k, b, stride=stride))
            if backward:
                y.backward(torch.ones_like(y))

    call()
    call()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _layer_name(i, shape):
    return (f"conv{i + 1} {shape.kernel}x{shape.kernel}/{shape.stride} {shape.in_channels}->"
            f"{shape.out_channels} in {shape.in_hw[0]}x{shape.in_hw[1]}")  # fmt: skip


def auto_choice(hw, batch, measured):
    """'auto' at this batch: the cached choice per layer, else this run's fastest (and cache it)."""
    import jax.numpy as jnp

    from jaxdrive.models import backbone
    from jaxdrive.ops import conv

    shapes = backbone.layer_shapes(hw)
    rows = list(measured.values())

    def timer(name, shape, dtype, batch):
        return rows[shapes.index(shape)][name]["forward_backward_ms"]

    return conv.resolve("auto", shapes, jnp.float32, batch=batch, timer=timer)


def train_step_rates(config, hw, batch, conv_impls, rounds, steps_per_round):
    """{conv_impl: images/s summary} of the train step at `hw`, the variants timed alternately."""
    config = config.copy_and_resolve_references()
    config.batch_size = batch
    config.model.image_hw = hw
    config.model.compute_dtype = "float32"
    data = bench_model.make_batch(bench_model._spec(config), batch)
    fns = {}
    for label, value in conv_impls.items():
        c = config.copy_and_resolve_references()
        c.model.conv_impl = value
        fns[label] = bench_model.JaxModel(c, data).run_train
    for fn in fns.values():
        fn()
    times = timing.interleaved(fns, rounds, steps_per_round)
    out = {}
    for label, secs in times.items():
        s = timing.summary(secs, batch)
        s["images_per_s"], s["best_images_per_s"] = s.pop("per_s"), s.pop("best_per_s")
        s["conv_impl"] = conv_impls[label]
        out[label] = s
    if "xla" in times and "auto" in times:
        out["auto_speedup_vs_xla"] = timing.ratio_per_round(times["auto"], times["xla"], steps_per_round)
    return out


def run(config, batch_size=64, rounds=5, steps_per_round=2, calls=3, with_torch=False):
    """Per-layer algorithm timings (and PyTorch's, `with_torch`) and the train step under 'xla'
    and 'auto', both resolutions."""
    result = {"batch_size": batch_size, "calls_per_measurement": calls}
    for hw in RESOLUTIONS:
        key = f"{hw[0]}x{hw[1]}"
        layers = layer_timings(hw, batch_size, calls)
        choice = auto_choice(hw, batch_size, layers)
        if with_torch:
            for layer, timings in torch_layer_timings(hw, batch_size, calls).items():
                layers[layer][TORCH] = timings
        result[key] = {
            "layers": layers,
            "auto": list(choice),
            "train_step": train_step_rates(
                config, hw, batch_size, {"xla": "xla", "auto": ",".join(choice)}, rounds, steps_per_round
            ),
        }
    return result


def rows(result):
    """Table rows (4 columns) for benchmarks.run's table."""
    from jaxdrive.ops import conv

    out = []
    for key, r in result.items():
        if not isinstance(r, dict) or "layers" not in r:
            continue
        for layer, algos in r["layers"].items():
            exact = [n for n in algos if n not in conv.INEXACT and n != TORCH]
            best = min(exact, key=lambda n: algos[n]["forward_backward_ms"])
            for name, t in algos.items():
                note = "fastest" if name == best else "bf16, inexact" if name in conv.INEXACT else ""
                if name == TORCH:
                    ratio = t["forward_backward_ms"] / algos[best]["forward_backward_ms"]
                    note = f"PyTorch; the fastest JAX is x{ratio:.2f} its speed"
                out.append((
                    f"conv {layer} {name}",
                    f"fwd {t['forward_gflop_per_s']:.0f} GFLOP/s",
                    f"fwd+bwd {t['forward_backward_gflop_per_s']:.0f} GFLOP/s",
                    note,
                ))  # fmt: skip
        for label, s in r["train_step"].items():
            if isinstance(s, dict):
                out.append((f"conv train step {key} {label} (batch {result['batch_size']})",
                            f"{s['images_per_s']:.1f} img/s (best {s['best_images_per_s']:.1f})",
                            s["conv_impl"], ""))  # fmt: skip
        ratio = r["train_step"].get("auto_speedup_vs_xla")
        if ratio is not None and np.isfinite(ratio):
            out.append((f"conv train step {key} auto / xla", f"x{ratio:.2f}", "", ""))
    return out
