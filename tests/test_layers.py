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


def import_graph(root, packages=("jaxdrive", "data_pipelines")):
    """{module: {project modules it imports}} for the packages' files under `root`.

    Function-level imports count: a circle that loads only thanks to one is
    still a circle. `from pkg import name` is an edge to pkg.name when that is
    a module, else to pkg; a package is its __init__.py.
    """
    paths = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            paths[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {}
    for me, path in paths.items():
        targets = set()
        for module, full in _imports(path):
            target = full if full in paths else module
            if target in paths and target != me:
                targets.add(target)
        graph[me] = targets
    return graph


def import_circles(graph):
    """Every circle of the graph, one per strongly connected component: [[a, b, ..., a]]."""
    index, low, stack, on_stack, circles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while v not in component:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
            if len(component) > 1:
                circles.append(_circle_through(graph, component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return circles


def _circle_through(graph, component):
    """One circle inside a strongly connected component, from its first module back to it."""
    start = min(component)
    paths, queue = {start: [start]}, [start]
    for v in queue:  # breadth first: the shortest way back to start
        for w in sorted(graph[v] & component):
            if w == start:
                return paths[v] + [start]
            if w not in paths:
                paths[w] = paths[v] + [w]
                queue.append(w)
    raise AssertionError(f"{sorted(component)} holds no circle")


def test_no_import_circles():
    circles = import_circles(import_graph(ROOT))
    assert not circles, "import circles:\n" + "\n".join(" -> ".join(c) for c in circles)


def test_a_planted_circle_is_caught(tmp_path):
    package = tmp_path / "jaxdrive"
    (package / "evaluation").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "evaluation" / "__init__.py").write_text("")
    (package / "evaluation" / "a.py").write_text("from jaxdrive.evaluation import b\n")
    (package / "evaluation" / "b.py").write_text("def f():\n    from jaxdrive.evaluation import c\n")
    (package / "evaluation" / "c.py").write_text("from jaxdrive.evaluation.a import name\n")
    (package / "leaf.py").write_text("from jaxdrive import evaluation\n")
    graph = import_graph(tmp_path, packages=("jaxdrive",))
    assert graph["jaxdrive.evaluation.b"] == {"jaxdrive.evaluation.c"}  # inside a function
    assert graph["jaxdrive.leaf"] == {"jaxdrive.evaluation"}
    assert import_circles(graph) == [
        ["jaxdrive.evaluation.a", "jaxdrive.evaluation.b", "jaxdrive.evaluation.c", "jaxdrive.evaluation.a"]
    ]
    assert import_circles({"x": {"y"}, "y": {"z"}, "z": set()}) == []
    assert import_circles({"x": {"x"}}) == []  # a module naming itself is no circle
