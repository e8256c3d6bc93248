"""Sweeps: train and evaluate every run of `experiments/sweeps/<name>.py`, skipping finished work.

  python -m jaxdrive.sweep --sweep=ablation [--root=workdirs/sweeps] [--set=num_train_steps=300]
      [--suite=corl2017 --tasks=... --episodes=...] [--shard=0/2] [--train_only] [--runs=a,b]

Each run trains in ROOT/<sweep>/<run>/ (an interrupted run resumes from its
last checkpoint; a finished one is skipped) and is then evaluated (skipped when
its results for the final checkpoint exist). A run whose record says trained
but whose checkpoints are gone (its folder copied back from `make report
--export`, or a new machine) is trained again when a suite it has not driven
is asked for. Runs go sequentially; with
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
        part = {k: v for k, v in eval_kwargs.items() if k in PART_KEYS and v}
        if (
            record.get("trained_step") is not None
            and not train_only
            and _pending(workdir, record, suite, part)
            and not _has_checkpoint(workdir)
        ):
            _train_again(sweep, run.name, workdir, record, suite)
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
            if record.get("retrained") and "same_losses" not in record["retrained"][-1]:
                record["retrained"][-1].update(_loss_change(workdir, record["retrained"][-1]))
            files.write_text_atomic(record_path, json.dumps(record, indent=1, default=str))
        else:
            print(f"[{sweep}/{run.name}] trained to step {record['trained_step']}: skipped")
        workdirs.append(workdir)
        if train_only:
            continue
        if _pending(workdir, record, suite, part):
            print(f"[{sweep}/{run.name}] evaluating on {suite}", flush=True)
            evaluate.evaluate(workdir, **eval_kwargs)
            key = [suite, record["trained_step"], part]
            record["evaluated_parts"] = [k for k in _done_parts(record, suite, part) if k != key] + [key]
            files.write_text_atomic(record_path, json.dumps(record, indent=1, default=str))
        else:
            print(f"[{sweep}/{run.name}] evaluated: skipped")
    return workdirs


def _done_parts(record, suite, part):
    done = record.get("evaluated_parts", [])
    key = [suite, record["trained_step"], part]
    if not part and record.get("evaluated") == key[:2]:  # written before parts were told apart
        done = done + [key]
    return done


def _pending(workdir, record, suite, part):
    """Whether this suite (or this part of it, e.g. --towns=town2) is still to be driven by the final step."""
    results = Path(workdir) / "eval" / suite / "results.json"
    evaluated = results.exists() and json.loads(results.read_text()).get("step") == record["trained_step"]
    return [suite, record["trained_step"], part] not in _done_parts(record, suite, part) or not evaluated


def _has_checkpoint(workdir):
    from jaxdrive import checkpoint

    directory = checkpoint.checkpoint_dir(workdir)
    return directory.is_dir() and any(p.name.isdigit() for p in directory.iterdir())


LOST_METRICS = "metrics.lost_{step}.jsonl"


def _train_again(sweep, name, workdir, record, suite):
    """Sets up a new training of a run whose record says trained but whose checkpoints are gone.

    That is a run folder copied back from an export (results, no checkpoints) or left by a
    machine that was replaced. The run is trained again from step 0, from the same config and
    seed; its old training metrics are kept as metrics.lost_<step>.jsonl (`retrained[-1].metrics`;
    metrics.lost_<step>.<n>.jsonl when trained again a second time) and compared with the new ones
    when training ends (`retrained[-1]`: `same_losses`, `max_loss_rel_diff`).
    """
    from jaxdrive import checkpoint

    step = record.pop("trained_step")
    print(
        f"[{sweep}/{name}] trained to step {step}, but {checkpoint.checkpoint_dir(workdir)} has no "
        "checkpoint (a folder copied back from an export, or a new machine): "
        f"training it again to evaluate {suite}",
        flush=True,
    )
    lost = {"step": step, "train_wall_s": record.pop("train_wall_s", None)}
    metrics = Path(workdir) / "metrics.jsonl"
    if metrics.exists():  # a run trained again twice keeps both earlier trainings' metrics
        lost_name, copies = LOST_METRICS.format(step=step), len(record.get("retrained", []))
        lost["metrics"] = lost_name if copies == 0 else lost_name.replace(".jsonl", f".{copies}.jsonl")
        metrics.rename(Path(workdir) / lost["metrics"])
    lost["suites_driven_before"] = sorted({part[0] for part in record.get("evaluated_parts", [])})
    lost["at"] = time.strftime("%Y-%m-%dT%H:%MZ", time.gmtime())
    record["retrained"] = record.get("retrained", []) + [lost]
    files.write_text_atomic(Path(workdir) / RUN_FILE, json.dumps(record, indent=1, default=str))


def _loss_change(workdir, lost):
    """How the new training's logged losses compare with the lost ones.

    {"same_losses": bool, "max_loss_rel_diff": float}; the same recipe and seed give the same
    losses on one machine, and may part by float rounding on another CPU. {} without old metrics.
    """
    from jaxdrive import metrics_writer

    lost_name = lost.get("metrics", LOST_METRICS.format(step=lost["step"]))
    if not (Path(workdir) / lost_name).exists():
        return {}
    old = {r["step"]: r["loss"] for r in metrics_writer.read(workdir, "train", lost_name)}
    new = {r["step"]: r["loss"] for r in metrics_writer.read(workdir, "train")}
    common = sorted(set(old) & set(new))
    diffs = [abs(new[s] - old[s]) / max(abs(old[s]), 1e-12) for s in common]
    return {"same_losses": old == new, "max_loss_rel_diff": max(diffs, default=None)}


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
        print(f"Report: {report.write_report(f.sweep, f.root, f.suite, f.seed)}")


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
