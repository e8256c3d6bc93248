"""Process-wide JAX settings for CPU hosts, applied once before JAX starts.

`configure_cpu()` is called by `jaxdrive.main` (and `benchmarks.run`) before
any JAX computation. It only adds XLA flags the user has not set themselves
in `XLA_FLAGS`, and does nothing once JAX's CPU backend exists (flags are
read when the backend starts). Every flag here was kept because `make bench`
showed it faster on the paper's model (benchmarks/README.md has the numbers).
"""

import os
import sys

# flag name -> value. Why each:
CPU_FLAGS = {
    # XLA's default sends convolutions to YNNPACK, which runs this model's
    # NHWC VALID convs (and their gradients) several times slower than XLA's
    # own Eigen convolution on x86 (measured ~6x forward on the backbone).
    "xla_cpu_experimental_ynn_fusion_type": "-individual_convolution",
}


def cpu_flags():
    """The flags `configure_cpu` adds, as '--name=value' strings."""
    return [f"--{name}={value}" for name, value in CPU_FLAGS.items()]


def _backend_started():
    xla_bridge = sys.modules.get("jax._src.xla_bridge")
    return bool(xla_bridge is not None and getattr(xla_bridge, "_backends", None))


def configure_cpu():
    """Adds CPU_FLAGS to XLA_FLAGS (user's own settings win). Returns the flags in force.

    Safe to call more than once; a no-op (returning the current XLA_FLAGS)
    once JAX's backends are initialised, since XLA reads flags only then.
    """
    current = os.environ.get("XLA_FLAGS", "")
    if _backend_started():
        return current.split()
    flags = current.split()
    for name, value in CPU_FLAGS.items():
        if not any(f.lstrip("-").split("=", 1)[0] == name for f in flags):
            flags.append(f"--{name}={value}")
    os.environ["XLA_FLAGS"] = " ".join(flags)
    return flags
