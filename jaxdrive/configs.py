"""Experiment configs and sweeps: `experiments/<name>.py[:arg]` -> a locked ConfigDict.

One loader for `make train` (--config=experiments/NAME.py[:arg] and
--config.FIELD=VALUE overrides) and for the sweeps, whose runs name an
experiment and set fields of it (`experiments/sweeps/<name>.py`):

  config = configs.load("experiments/paper.py:drop=big_h", {"batch_size": "32"})
  config = configs.load("no_attention", {"model.image_hw": (88, 200)})

As in big_vision and ml_collections' config_flags, everything after the first
':' goes to the experiment's `get_config(arg)`.
"""

import ast
import dataclasses
import difflib
import importlib
import importlib.util
from pathlib import Path

from jaxdrive.errors import ConfigError

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
SWEEPS = EXPERIMENTS / "sweeps"


class OverrideError(ConfigError):
    """An override names no field of the config, or gives a field a value of the wrong type."""

    def __init__(self, key, message):
        super().__init__(message)
        self.key = key


def load(spec, overrides=None):
    """The experiment's `get_config(arg)` with the dotted fields of `overrides` set, locked.

    spec: a config file and its argument, 'experiments/paper.py:drop=big_h', or an
      experiment's name, 'paper' (experiments/paper.py).
    overrides: {'model.box_types': ('small',), 'batch_size': '32'}; a string given to a
      field that holds no string is read as a Python literal ('32' -> 32), as on a command line.
    """
    source, *arg = spec.split(":", 1)
    path = Path(source) if source.endswith(".py") or "/" in source else EXPERIMENTS / f"{source}.py"
    if not path.is_file():
        shown = source if path.parent != EXPERIMENTS else f"experiments/{path.name}"
        known = sorted(p.name for p in path.parent.glob("*.py") if p.name != "__init__.py")
        raise ConfigError(
            f"unknown experiment config {shown!r}: no such file"
            + (f"; {Path(shown).parent}/ has {known}" if known else "")
        )
    module_spec = importlib.util.spec_from_file_location(f"config_{path.stem}", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    config = apply_overrides(module.get_config(*arg), overrides or {})
    config.lock()
    return config


def apply_overrides(config, overrides):
    """Sets dotted fields; an unknown field or a wrong type is an OverrideError naming the valid fields."""
    for key, value in overrides.items():
        *parents, leaf = key.split(".")
        node = config
        for part in parents:
            if part not in node or not hasattr(node[part], "keys"):
                raise OverrideError(key, _unknown_field(config, key))
            node = node[part]
        if leaf not in node:
            raise OverrideError(key, _unknown_field(config, key))
        value = _typed(value, node[leaf])
        try:
            node[leaf] = value
        except TypeError as e:
            raise OverrideError(key, f"config field {key!r}: {e}") from None
    return config


def _typed(value, current):
    """`value` as the type of the field's `current` value: command-line strings are read as literals."""
    if isinstance(value, list) and isinstance(current, tuple):
        return tuple(value)
    if not isinstance(value, str) or isinstance(current, str):
        return value
    if isinstance(current, bool) and value.lower() in ("true", "false"):
        return value.lower() == "true"
    try:
        value = ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return value  # not a literal: the field's type check names what it expected
    return tuple(value) if isinstance(value, list) else value


def _unknown_field(config, key):
    """'config has no field KEY; nearest valid fields: ...', the three nearest by difflib's ratio."""
    nearest = difflib.get_close_matches(key, list(_dotted_fields(config)), n=3, cutoff=0.0)
    return f"config has no field {key!r}; nearest valid fields: {', '.join(nearest)}"


def _dotted_fields(config, prefix=""):
    """The dotted names of the config's values ('model.box_types'), not of its sub-configs."""
    for name in config.keys():
        if hasattr(config[name], "keys"):
            yield from _dotted_fields(config[name], f"{prefix}{name}.")
        else:
            yield prefix + name


def parse_assignments(items):
    """['a.b=3', 'c=foo'] -> {'a.b': 3, 'c': 'foo'} (Python literals, else strings)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected field=value")
        key, raw = item.split("=", 1)
        try:
            out[key] = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            out[key] = raw
        if isinstance(out[key], list):
            out[key] = tuple(out[key])
    return out


def split_overrides(argv, name="config"):
    """argv -> (argv without its --config.FIELD=VALUE arguments, {FIELD: VALUE} in order).

    A --config.FIELD without '=VALUE' maps to None, for the caller to report.
    """
    rest, overrides = [], {}
    for arg in argv:
        flag = arg.lstrip("-")
        if arg.startswith("-") and flag.startswith(f"{name}."):
            field, sep, value = flag[len(name) + 1 :].partition("=")
            overrides.pop(field, None)  # the last one given wins, in its place
            overrides[field] = value if sep else None
        else:
            rest.append(arg)
    return rest, overrides


@dataclasses.dataclass(frozen=True)
class Run:
    """One run of a sweep: its folder name, its experiment and the fields it sets."""

    name: str
    experiment: str
    overrides: dict


def load_sweep(name):
    """The runs `sweep(add)` of experiments/sweeps/<name>.py lists, in its order."""
    try:
        module = importlib.import_module(f"experiments.sweeps.{name}")
    except ModuleNotFoundError as e:
        available = sorted(p.stem for p in SWEEPS.glob("*.py") if p.stem != "__init__")
        raise ConfigError(f"unknown sweep {name!r}; available sweeps: {available}") from e
    runs = []

    def add(run_name, experiment, **overrides):
        if any(r.name == run_name for r in runs):
            raise ConfigError(f"sweep {name}: run name {run_name!r} used twice")
        runs.append(Run(run_name, experiment, overrides))

    module.sweep(add)
    return runs
