"""Sweeps: train and evaluate every run of `experiments/sweeps/<name>.py`, skipping finished work.

  python -m jaxdrive.sweep --sweep=ablation [--root=workdirs/sweeps] [--set=num_train_steps=300]
      [--suite=corl2017 --tasks=... --episodes=...] [--shard=0/2] [--train_only] [--runs=a,b]

Each run trains in ROOT/<sweep>/<run>/ (an interrupted run resumes from its
last checkpoint; a finished one is skipped) and is then evaluated (skipped when
its results for the final checkpoint exist). Runs go sequentially; with
several devices or hosts, start one process each with --shard=i/N (and
CUDA_VISIBLE_DEVICES=i for one run per GPU), each taking runs i, i+N, ...
"""

import ast
import dataclasses
import importlib
import json
import time
from pathlib import Path

from jaxdrive import files
from jaxdrive.errors import ConfigError

RUN_FILE = "run.json"
PART_KEYS = ("tasks", "towns", "weathers", "episodes", "seed")  # eval filters that pick a part of a suite


@dataclasses.dataclass(frozen=True)
class Run:
    name: str
    experiment: str
    overrides: dict


def load_sweep(name):
    try:
        module = importlib.import_module(f"experiments.sweeps.{name}")
    except ModuleNotFoundError as e:
        available = sorted(
            p.stem for p in Path(__file__).parents[1].glob("experiments/sweeps/*.py") if p.stem != "__init__"
        )
        raise ConfigError(f"unknown sweep {name!r}; available sweeps: {available}") from e
    runs = []

    def add(run_name, experiment, **overrides):
        if any(r.name == run_name for r in runs):
            raise ConfigError(f"sweep {name}: run name {run_name!r} used twice")
        runs.append(Run(run_name, experiment, overrides))

    module.sweep(add)
    return runs


def load_experiment(experiment):
    try:
        module = importlib.import_module(f"experiments.{experiment}")
    except ModuleNotFoundError as e:
        raise ConfigError(f"unknown experiment {experiment!r} (no experiments/{experiment}.py)") from e
    return module.get_config()


def apply_overrides(config, overrides):
    """Sets dotted fields; unknown keys and wrong types are errors naming the valid fields."""
    for key, value in overrides.items():
        *parents, leaf = key.split(".")
        node = config
        for part in parents:
            if part not in node:
                raise ConfigError(f"config has no field {key!r}; fields at that level: {sorted(node.keys())}")
            node = node[part]
        if leaf not in node:
            raise ConfigError(f"config has no field {key!r}; fields at that level: {sorted(node.keys())}")
        if isinstance(node[leaf], tuple) and isinstance(value, list):
            value = tuple(value)
        try:
            node[leaf] = value
        except TypeError as e:
            raise ConfigError(f"config field {key!r}: {e}") from e
    return config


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


def parse_shard(text):
    """'i/N' -> (i, N), 0 <= i < N."""
    index, sep, count = text.partition("/")
    if not (sep and index.isdigit() and count.isdigit() and int(index) < int(count)):
        raise ConfigError(f"--shard={text}: expected i/N with 0 <= i < N, e.g. 0/2")
    return int(index), int(count)


def run_sweep(
    sweep, root="workdirs/sweeps", overrides=None, eval_kwargs=None, shard=(0, 1), train_only=False, only=()
):
    """Trains and evaluates the sweep's runs of this shard; returns their work directories.

    train_only: train every run first and evaluate none (a later call evaluates them).
    only: run names to take (default: all), e.g. to evaluate finished runs before training more.
    """
    from jaxdrive import train
    from jaxdrive.evaluation import evaluate

    runs = load_sweep(sweep)
    unknown = sorted(set(only) - {r.name for r in runs})
    if unknown:
        raise ConfigError(f"sweep {sweep} has no run(s) {unknown}; its runs: {[r.name for r in runs]}")
    runs = [r for r in runs if not only or r.name in only]
    index, count = shard
    eval_kwargs = dict(eval_kwargs or {})
    suite = eval_kwargs.setdefault("suite", "corl2017")
    workdirs = []
    for run in runs[index::count]:
        workdir = Path(root) / sweep / run.name
        workdir.mkdir(parents=True, exist_ok=True)
        config = apply_overrides(load_experiment(run.experiment), {**run.overrides, **(overrides or {})})
        record_path = workdir / RUN_FILE
        record = json.loads(record_path.read_text()) if record_path.exists() else {}
        record.update(
            name=run.name,
            experiment=run.experiment,
            sweep=sweep,
            overrides={**run.overrides, **(overrides or {})},
        )
        if record.get("trained_step") is None:
            print(f"[{sweep}/{run.name}] training ({run.experiment})", flush=True)
            start = time.perf_counter()
            try:
                state = train.train_and_evaluate(config, workdir, raise_on_preemption=True)
            except train.Preempted as e:  # not finished: the next `make sweep` resumes this run
                print(f"[{sweep}/{run.name}] {e}", flush=True)
                raise SystemExit(143) from e
            record["trained_step"] = int(state.step)
            record["train_wall_s"] = record.get("train_wall_s", 0.0) + time.perf_counter() - start
            files.write_text_atomic(record_path, json.dumps(record, indent=1, default=str))
        else:
            print(f"[{sweep}/{run.name}] trained to step {record['trained_step']}: skipped")
        workdirs.append(workdir)
        if train_only:
            continue
        results = workdir / "eval" / suite / "results.json"
        evaluated = results.exists() and json.loads(results.read_text()).get("step") == record["trained_step"]
        # A part of a suite (--towns=town2, --episodes=5, ...) is a different piece of work.
        part = {k: v for k, v in eval_kwargs.items() if k in PART_KEYS and v}
        done = record.get("evaluated_parts", [])
        key = [suite, record["trained_step"], part]
        if not part and record.get("evaluated") == key[:2]:  # written before parts were told apart
            done = done + [key]
        if key not in done or not evaluated:
            print(f"[{sweep}/{run.name}] evaluating on {suite}", flush=True)
            evaluate.evaluate(workdir, **eval_kwargs)
            record["evaluated_parts"] = done + [key]
            files.write_text_atomic(record_path, json.dumps(record, indent=1, default=str))
        else:
            print(f"[{sweep}/{run.name}] evaluated: skipped")
    return workdirs


def main(argv):
    del argv
    from absl import flags

    f = flags.FLAGS
    index, count = parse_shard(f.shard)
    eval_kwargs = {
        "suite": f.suite,
        "tasks": f.tasks,
        "towns": f.towns,
        "weathers": [int(w) for w in f.weathers],
        "episodes": f.episodes,
        "seed": f.seed,
        "faithfulness_frames": f.faithfulness,
    }
    run_sweep(f.sweep, f.root, parse_assignments(f.set), eval_kwargs, (index, count), f.train_only, f.runs)
    from jaxdrive import report

    if index == 0 and not f.train_only:
        print(f"Report: {report.write_report(f.sweep, f.root, f.suite)}")


if __name__ == "__main__":
    from absl import flags

    from jaxdrive import errors

    flags.DEFINE_string("sweep", None, "Sweep module in experiments/sweeps/.", required=True)
    flags.DEFINE_string("root", "workdirs/sweeps", "Where the runs' work directories go.")
    flags.DEFINE_multi_string("set", [], "field=value override for every run, e.g. num_train_steps=300.")
    flags.DEFINE_string("suite", "corl2017", "Closed-loop suite to evaluate each run on.")
    flags.DEFINE_list("tasks", [], "Only these tasks.")
    flags.DEFINE_list("towns", [], "Only these towns.")
    flags.DEFINE_list("weathers", [], "Only these weathers.")
    flags.DEFINE_integer("episodes", None, "At most this many episodes per task, town and weather.")
    flags.DEFINE_integer("seed", 0, "Draws the routes of suite random (the same for every run).")
    flags.DEFINE_integer("faithfulness", 256, "Frames of each run's faithfulness report (0: none).")
    flags.DEFINE_list("runs", [], "Only these runs of the sweep (default: all).")
    flags.DEFINE_bool("train_only", False, "Train every run, evaluate none (evaluate with a later call).")
    flags.DEFINE_string("shard", "0/1", "i/N: run only runs i, i+N, ... (one process per device or host).")
    errors.run(main)
