"""Importing the library sets XLA's CPU flags before JAX starts; too late, it warns once."""

import os
import subprocess
import sys

from jaxdrive import runtime

FLAG = next(iter(runtime.CPU_FLAGS))


def _python(code, **env):
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", runtime.OPT_OUT)}
    p = subprocess.run(
        [sys.executable, "-c", code], env={**base, **env}, capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0, p.stderr
    return p.stdout, p.stderr


def test_importing_the_models_sets_the_cpu_flags():
    out, err = _python("import os, jaxdrive.models; print(os.environ.get('XLA_FLAGS', ''))")
    assert f"--{FLAG}={runtime.CPU_FLAGS[FLAG]}" in out and "Warning" not in err


def test_the_users_own_setting_wins_and_the_opt_out_leaves_xla_alone():
    out, _ = _python("import os, jaxdrive; print(os.environ['XLA_FLAGS'])", XLA_FLAGS=f"--{FLAG}=x")
    assert out.split() == [f"--{FLAG}=x"]
    out, _ = _python("import os, jaxdrive; print(os.environ.get('XLA_FLAGS', ''))", JAXDRIVE_CPU_FLAGS="0")
    assert out.strip() == ""


def test_a_started_backend_warns_once_naming_the_flag():
    code = "import jax; jax.devices(); import jaxdrive; from jaxdrive import runtime; runtime.configure_cpu()"
    _, err = _python(code)
    assert err.count("RuntimeWarning") == 1 and FLAG in err


def _make_env(*args, **env):
    """GLIBC_TUNABLES as the Makefile exports it to its recipes."""
    base = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", "HUGETLB")}
    p = subprocess.run(
        ["make", "-s", "--no-print-directory", "--eval", "show-tunables: ; @echo \"[$$GLIBC_TUNABLES]\"",
         "show-tunables", *args],
        env={**base, **env}, capture_output=True, text=True, timeout=60,
        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    return p.stdout.strip()


def test_the_makefile_starts_every_target_with_huge_pages_unless_told_not_to():
    assert _make_env() == f"[{runtime.HUGETLB}=1]"
    assert _make_env("HUGETLB=0") == "[]"
    # The user's own tunables are kept, and their own hugetlb value wins.
    own = "glibc.malloc.arena_max=2"
    assert _make_env(GLIBC_TUNABLES=own) == f"[{own}:{runtime.HUGETLB}=1]"
    assert _make_env(GLIBC_TUNABLES=f"{runtime.HUGETLB}=0") == f"[{runtime.HUGETLB}=0]"


_FAULTS = """
import ctypes, resource, jaxdrive
from jaxdrive import runtime
libc = ctypes.CDLL(None)
libc.malloc.restype = ctypes.c_void_p
size = 256 << 20
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
ptr = libc.malloc(size)
ctypes.memset(ptr, 1, size)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before, repr(runtime.huge_pages()),
      bool(runtime.huge_pages_hint()))
"""


def _thp_mode():
    """The kernel's transparent huge page mode ('always', 'madvise', 'never'), '' if unknown."""
    try:
        with open("/sys/kernel/mm/transparent_hugepage/enabled") as f:
            text = f.read()
    except OSError:
        return ""
    return text.split("[", 1)[1].split("]", 1)[0] if "[" in text else ""


def test_huge_pages_fault_a_large_buffer_in_far_fewer_pieces():
    mode = _thp_mode()
    if not sys.platform.startswith("linux") or mode not in ("always", "madvise"):
        import pytest

        pytest.skip("needs Linux with transparent huge pages")
    pages = (256 << 20) // 4096
    out, _ = _python(_FAULTS, GLIBC_TUNABLES="")
    faults, setting, hint = out.split()
    assert setting == "''" and hint == "True"
    if mode == "madvise":  # only buffers that ask get huge pages ('always' gives them to every buffer)
        assert int(faults) >= pages * 0.9
    out, _ = _python(_FAULTS, GLIBC_TUNABLES=f"{runtime.HUGETLB}=1")
    faults, setting, hint = out.split()
    assert int(faults) < pages / 20, faults
    assert setting == f"'{runtime.HUGETLB}=1'" and hint == "False"
