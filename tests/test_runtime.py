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
