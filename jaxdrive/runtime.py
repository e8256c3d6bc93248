"""Process-wide XLA settings for CPU hosts, applied when `jaxdrive` is imported.

XLA reads its flags once, when JAX's backend starts, so `configure_cpu()`
runs from `jaxdrive/__init__.py`: importing any part of the library before the
first JAX computation is enough. It only adds flags the user has not set in
`XLA_FLAGS` (the user's own settings win), and JAXDRIVE_CPU_FLAGS=0 turns it
off (XLA's defaults, e.g. for a before/after benchmark). When the backend has
already started it changes nothing and warns once, naming the flags and the fix.
"""

import os
import sys
import warnings

# flag name -> value. Why each:
CPU_FLAGS = {
    # XLA's default sends convolutions to YNNPACK, which runs this model's
    # NHWC VALID convs (and their gradients) several times slower than XLA's
    # own Eigen convolution on x86 (measured ~6x forward on the backbone).
    "xla_cpu_experimental_ynn_fusion_type": "-individual_convolution",
}
OPT_OUT = "JAXDRIVE_CPU_FLAGS"  # "0": leave XLA's flags alone

_warned = False


def _backend_started():
    xla_bridge = sys.modules.get("jax._src.xla_bridge")
    return bool(xla_bridge is not None and getattr(xla_bridge, "_backends", None))


def _has(flags, name):
    return any(f.lstrip("-").split("=", 1)[0] == name for f in flags)


def configure_cpu():
    """Adds CPU_FLAGS to XLA_FLAGS (user's own settings win). Returns the flags in force.

    Safe to call more than once. Once JAX's backend has started, XLA no longer
    reads its flags: then it changes nothing, and warns once if a flag is missing.
    """
    global _warned
    flags = os.environ.get("XLA_FLAGS", "").split()
    if os.environ.get(OPT_OUT) == "0":
        return flags
    missing = [name for name in CPU_FLAGS if not _has(flags, name)]
    if not missing:
        return flags
    if _backend_started():
        if not _warned:
            _warned = True
            wanted = " ".join(f"--{n}={CPU_FLAGS[n]}" for n in missing)
            warnings.warn(
                f"JAX started before jaxdrive was imported, so XLA runs without {wanted} "
                "(the model's convolutions are several times slower on CPU); import jaxdrive "
                f"before the first JAX computation, or set XLA_FLAGS='{wanted}'",
                RuntimeWarning,
                stacklevel=2,
            )
        return flags
    flags += [f"--{name}={CPU_FLAGS[name]}" for name in missing]
    os.environ["XLA_FLAGS"] = " ".join(flags)
    return flags
