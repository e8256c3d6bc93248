"""Compile conv_ffi.cc into _conv_ffi.so beside it: `python -m jaxdrive.ops.onednn.build`.

`make install` runs this after the pip install. It never fails the install: when
g++, oneDNN's headers or library, or XLA's FFI headers are missing, or the
compile fails, it prints a warning and exits 0, and the `onednn` conv
algorithms report themselves unavailable (`conv.applies` is False; the model
uses XLA's convs). Headers and library come from the pip packages
`onednn-devel-cpu-gomp` / `onednn-cpu-gomp` (installed under the virtual
environment's include/ and lib/); XLA's headers from `jax.ffi.include_dir()`.

Flags: --force rebuilds even when the .so is newer than its inputs;
--strict exits 1 instead of warning (for checking by hand).
"""

import argparse
import importlib.metadata
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "conv_ffi.cc"
LIBRARY = HERE / "_conv_ffi.so"
# The packages that ship oneDNN's headers and libdnnl.so (the CPU-only, GNU OpenMP build).
DEVEL_DISTRIBUTIONS = ("onednn-devel-cpu-gomp", "onednn-devel")
RUNTIME_DISTRIBUTIONS = ("onednn-cpu-gomp", "onednn")


class BuildError(Exception):
    pass


def _installed_file(distributions, name):
    """The path of file `name` installed by the first of `distributions` that has it."""
    for dist in distributions:
        try:
            files = importlib.metadata.files(dist) or []
        except importlib.metadata.PackageNotFoundError:
            continue
        for f in files:
            if f.name == name:
                path = Path(importlib.metadata.distribution(dist).locate_file(f)).resolve()
                if path.exists():
                    return path
    return None


def find_onednn():
    """(include dir, lib dir) of oneDNN, from the pip packages, else $DNNL_ROOT."""
    header = _installed_file(DEVEL_DISTRIBUTIONS, "dnnl.hpp")
    lib = _installed_file(RUNTIME_DISTRIBUTIONS, "libdnnl.so")
    if header is not None and header.parent.name == "dnnl":  # include/oneapi/dnnl/dnnl.hpp
        include = header.parent.parent.parent
    elif header is not None:  # include/dnnl.hpp
        include = header.parent
    else:
        include = None
    root = os.environ.get("DNNL_ROOT")
    if root and (include is None or lib is None):
        include = include or Path(root) / "include"
        lib = lib or Path(root) / "lib" / "libdnnl.so"
    if include is None or not (include / "oneapi" / "dnnl" / "dnnl.hpp").exists():
        raise BuildError(
            "oneDNN's headers are missing (pip package onednn-devel-cpu-gomp, pinned in requirements.lock)"
        )
    if lib is None or not lib.exists():
        raise BuildError("oneDNN's libdnnl.so is missing (pip package onednn-cpu-gomp)")
    return include, lib.parent


def find_ffi_include():
    try:
        import jax.ffi
    except ImportError as e:
        raise BuildError(f"jax is not importable ({e})") from e
    include = Path(jax.ffi.include_dir())
    if not (include / "xla" / "ffi" / "api" / "ffi.h").exists():
        raise BuildError(f"XLA's FFI headers are missing under {include}")
    return include


def find_compiler():
    cxx = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")
    if not cxx:
        raise BuildError("no C++ compiler (g++) on PATH")
    return cxx


def command(cxx, ffi_include, dnnl_include, dnnl_lib, out):
    return [
        cxx,
        "-std=c++17",
        "-O2",
        "-fPIC",
        "-shared",
        f"-I{ffi_include}",
        f"-I{dnnl_include}",
        str(SOURCE),
        "-o",
        str(out),
        f"-L{dnnl_lib}",
        "-ldnnl",
        f"-Wl,-rpath,{dnnl_lib}",
    ]


def up_to_date(inputs):
    if not LIBRARY.exists():
        return False
    built = LIBRARY.stat().st_mtime
    return all(Path(p).stat().st_mtime <= built for p in inputs)


def build(force=False):
    """Compile the library; returns its path. Raises BuildError with the reason."""
    cxx = find_compiler()
    ffi_include = find_ffi_include()
    dnnl_include, dnnl_lib = find_onednn()
    if not force and up_to_date([SOURCE, Path(__file__), dnnl_lib / "libdnnl.so"]):
        return LIBRARY
    with tempfile.TemporaryDirectory(dir=HERE) as tmp:
        out = Path(tmp) / LIBRARY.name
        cmd = command(cxx, ffi_include, dnnl_include, dnnl_lib, out)
        try:
            result = subprocess.run(cmd, capture_output=True, text=True, check=False)
        except OSError as e:
            raise BuildError(f"could not run {cxx}: {e}") from e
        if result.returncode != 0:
            tail = "\n".join((result.stderr or result.stdout).strip().splitlines()[-20:])
            raise BuildError(f"compiling {SOURCE.name} failed:\n{' '.join(cmd)}\n{tail}")
        os.replace(out, LIBRARY)  # atomic: a process loading it meanwhile sees old or new
    return LIBRARY


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--force", action="store_true", help="rebuild even when up to date")
    parser.add_argument("--strict", action="store_true", help="exit 1 when the build is not possible")
    args = parser.parse_args(argv)
    try:
        path = build(force=args.force)
    except BuildError as e:
        print(
            f"warning: the oneDNN conv library was not built: {e}\n"
            "warning: conv_impl 'onednn' / 'onednn_bf16' fall back to XLA's convs",
            file=sys.stderr,
        )
        return 1 if args.strict else 0
    from jaxdrive.ops import onednn

    status = onednn.status(path)
    if status.available:
        print(f"oneDNN conv library: {path} (oneDNN {status.version})")
        return 0
    print(f"warning: built {path}, but it does not load: {status.reason}", file=sys.stderr)
    return 1 if args.strict else 0


if __name__ == "__main__":
    sys.exit(main())
