"""Process-wide settings for CPU hosts: XLA's flags, applied when `jaxdrive` is imported,
and the memory-page setting the Makefile starts every process with.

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

# glibc's malloc tunable for 2 MiB transparent huge pages. XLA CPU allocates a train step's
# temporaries as one buffer per call (686 MiB at 264 x 600, batch 64), and glibc maps each
# such buffer afresh: 4 KiB pages fault 175,000 times a step, 2 MiB pages 512x less.
# glibc reads GLIBC_TUNABLES once, when the process starts, so it cannot be set from here:
# the Makefile exports it for every target (HUGETLB=0 there turns it off).
HUGETLB = "glibc.malloc.hugetlb"
HUGETLB_ON = f"GLIBC_TUNABLES={HUGETLB}=1"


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


def _tunables():
    """This process's GLIBC_TUNABLES as a list of 'name=value' items."""
    return [t for t in os.environ.get("GLIBC_TUNABLES", "").split(":") if t]


def huge_pages():
    """The `glibc.malloc.hugetlb=V` setting this process started with, else '' (not set)."""
    return next((t for t in _tunables() if t.split("=", 1)[0] == HUGETLB), "")


def glibc_tunables(huge_pages_on):
    """GLIBC_TUNABLES for a child process: this process's own other tunables, with
    `glibc.malloc.hugetlb=1` added (huge_pages_on) or left out."""
    own = [t for t in _tunables() if t.split("=", 1)[0] != HUGETLB]
    return ":".join([*own, f"{HUGETLB}=1"] if huge_pages_on else own)


def huge_pages_hint():
    """One line for a Linux user who started Python without HUGETLB_ON ('' where it is set or moot)."""
    if not sys.platform.startswith("linux") or huge_pages():
        return ""
    return (
        f"note: started without {HUGETLB_ON} (make sets it): large buffers then take 4 KiB "
        "pages, and training runs 11-25% slower on CPU"
    )
