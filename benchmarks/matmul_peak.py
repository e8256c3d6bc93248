"""The machine's measured matmul peak: float32 (and bfloat16) GEMM GFLOP/s, JAX and PyTorch."""

import numpy as np

from benchmarks import timing


def jax_matmul(n=2048, dtype="float32", calls=10):
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(0)
    a = jnp.asarray(rng.random((n, n), np.float32), dtype)
    b = jnp.asarray(rng.random((n, n), np.float32), dtype)
    f = jax.jit(jnp.dot)
    timing.block(f(a, b))
    s = timing.summary(timing.time_calls(lambda: timing.block(f(a, b)), calls), 2 * n**3 / 1e9)
    return {"n": n, "dtype": dtype, "gflop_per_s": s["per_s"], "best_gflop_per_s": s["best_per_s"]}


def torch_matmul(n=2048, dtype="float32", calls=10):
    import torch

    a = torch.rand(n, n, dtype=getattr(torch, dtype))
    b = torch.rand(n, n, dtype=getattr(torch, dtype))
    a @ b
    s = timing.summary(timing.time_calls(lambda: a @ b, calls), 2 * n**3 / 1e9)
    return {"n": n, "dtype": dtype, "gflop_per_s": s["per_s"], "best_gflop_per_s": s["best_per_s"]}


def run(with_torch=True, n=2048):
    """Median GFLOP/s of an n x n x n GEMM; 'peak_fp32' is the best library's median."""
    out = {"jax_float32": jax_matmul(n), "jax_bfloat16": jax_matmul(n, "bfloat16")}
    if with_torch:
        out["torch_float32"] = torch_matmul(n)
        out["torch_bfloat16"] = torch_matmul(n, "bfloat16")
    out["peak_fp32_gflop_per_s"] = max(
        v["gflop_per_s"] for k, v in out.items() if k.endswith("float32")
    )
    out["peak_bf16_gflop_per_s"] = max(
        v["gflop_per_s"] for k, v in out.items() if k.endswith("bfloat16")
    )
    return out
