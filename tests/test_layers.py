"""Imports run one way: every import of the library against the layer table of docs/design.md."""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _layers():
    text = (ROOT / "docs" / "design.md").read_text()
    section = text[text.index("## Layers") :]
    layers = {}
    for number, modules in re.findall(r"^\| (\d+) \| (.+) \|$", section, re.M):
        for name in re.findall(r"`([\w.]+)`", modules):
            layers[name] = int(number)
    return layers


def _layer_of(module, layers):
    """The layer of the longest listed prefix of `module` (jaxdrive.sim.env -> jaxdrive.sim)."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        name = ".".join(parts[:n])
        if name in layers:
            return name, layers[name]
    raise AssertionError(f"{module} is in no layer of docs/design.md")


def _imports(path):
    """Project modules imported anywhere in a file (function-level imports included)."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                yield node.module, f"{node.module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, alias.name


def _module_name(path):
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def test_every_import_goes_down_or_sideways_in_the_layer_table():
    layers = _layers()
    assert layers["jaxdrive.sim"] == layers["jaxdrive.data"]
    bad = []
    files = sorted((ROOT / "jaxdrive").rglob("*.py")) + sorted((ROOT / "data_pipelines").rglob("*.py"))
    for path in files:
        me, my_layer = _layer_of(_module_name(path), layers)
        for module, full in _imports(path):
            if module.split(".")[0] not in ("jaxdrive", "data_pipelines"):
                continue
            # `from jaxdrive import train` imports jaxdrive.train, not the package.
            target = full if _listed(full, layers) else module
            other, layer = _layer_of(target, layers)
            sideways = layer == my_layer and other != me and {me, other} == {"jaxdrive.sim", "jaxdrive.data"}
            if layer > my_layer or sideways:
                bad.append(f"{_module_name(path)} imports {target} (layer {layer} > {my_layer})")
    assert not bad, "\n".join(bad)


def _listed(module, layers):
    try:
        return _layer_of(module, layers)[0] != "jaxdrive"
    except AssertionError:
        return False
