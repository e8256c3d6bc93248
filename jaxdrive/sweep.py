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

import time
from pathlib import Path

from jaxdrive import configs
from jaxdrive import workdir as workdir_lib
from jaxdrive.errors import ConfigError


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
    runs = configs.load_sweep(sweep)
    unknown = sorted(set(only) - {r.name for r in runs})
    if unknown:
        raise ConfigError(f"sweep {sweep} has no run(s) {unknown}; its runs: {[r.name for r in runs]}")
    runs = [r for r in runs if not only or r.name in only]
    index, count = shard
    eval_kwargs = dict(eval_kwargs or {})
    eval_kwargs.setdefault("suite", "corl2017")
    workdirs = []
    for run in runs[index::count]:
        workdir = Path(root) / sweep / run.name
        workdir.mkdir(parents=True, exist_ok=True)
        run_overrides = {**run.overrides, **(overrides or {})}
        config = configs.load(run.experiment, run_overrides)
        record = workdir_lib.RunRecord.load(workdir).replace(
            name=run.name, experiment=run.experiment, sweep=sweep, overrides=run_overrides
        )
        if not train_only:
            record = _train_again_if_lost(f"{sweep}/{run.name}", workdir, record, eval_kwargs)
        record = _train(f"{sweep}/{run.name}", workdir, record, config)
        workdirs.append(workdir)
        if not train_only:
            _evaluate(f"{sweep}/{run.name}", workdir, record, eval_kwargs)
    return workdirs


def _train_again_if_lost(tag, workdir, record, eval_kwargs):
    """A run trained, with a suite still to drive but no checkpoint to drive it with, is trained again."""
    suite, part = eval_kwargs["suite"], workdir_lib.suite_part(eval_kwargs)
    if record.trained_step is None or not workdir_lib.pending(workdir, record, suite, part):
        return record
    if workdir_lib.has_checkpoint(workdir):
        return record
    print(
        f"[{tag}] trained to step {record.trained_step}, but {workdir_lib.checkpoint_dir(workdir)} has no "
        "checkpoint (a folder copied back from an export, or a new machine): "
        f"training it again to evaluate {suite}",
        flush=True,
    )
    return workdir_lib.train_again(workdir, record)


def _train(tag, workdir, record, config):
    """Trains the run unless its record says it is trained; returns the record, saved."""
    from jaxdrive import train

    if record.trained_step is not None:
        print(f"[{tag}] trained to step {record.trained_step}: skipped")
        return record
    print(f"[{tag}] training ({record.experiment})", flush=True)
    start = time.perf_counter()
    try:
        state = train.train_and_evaluate(config, workdir, raise_on_preemption=True)
    except train.Preempted as e:  # not finished: the next `make sweep` resumes this run
        print(f"[{tag}] {e}", flush=True)
        raise SystemExit(143) from e
    wall_s = (record.train_wall_s or 0.0) + time.perf_counter() - start
    record = record.replace(trained_step=int(state.step), train_wall_s=wall_s)
    record = workdir_lib.with_loss_change(workdir, record)
    record.save(workdir)
    return record


def _evaluate(tag, workdir, record, eval_kwargs):
    """Drives the asked suite (or part) with the final checkpoint unless it is driven already."""
    from jaxdrive.evaluation import evaluate

    suite, part = eval_kwargs["suite"], workdir_lib.suite_part(eval_kwargs)
    if not workdir_lib.pending(workdir, record, suite, part):
        print(f"[{tag}] evaluated: skipped")
        return
    print(f"[{tag}] evaluating on {suite}", flush=True)
    evaluate.evaluate(workdir, **eval_kwargs)
    record.with_evaluated(suite, part).save(workdir)


def main(argv):
    del argv
    from absl import app, flags

    from jaxdrive import report
    from jaxdrive.evaluation import evaluate

    f = flags.FLAGS
    shard, overrides = parse_shard(f.shard), configs.parse_assignments(f.set)
    eval_kwargs = evaluate.flag_kwargs()
    if eval_kwargs.pop("precision") != "float32":  # run.json records a suite as driven, not how
        raise app.UsageError("--precision=bfloat16 is for `make eval` of one run; a sweep drives float32")
    run_sweep(f.sweep, f.root, overrides, eval_kwargs, shard, f.train_only, f.runs)
    if shard[0] == 0 and not f.train_only:
        print(f"Report: {report.write_report(f.sweep, f.root, f.suite, f.seed)}")


if __name__ == "__main__":
    from absl import flags

    from jaxdrive import errors
    from jaxdrive.evaluation import evaluate

    flags.DEFINE_string("sweep", None, "Sweep module in experiments/sweeps/.", required=True)
    flags.DEFINE_string("root", "workdirs/sweeps", "Where the runs' work directories go.")
    flags.DEFINE_multi_string("set", [], "field=value override for every run, e.g. num_train_steps=300.")
    evaluate.define_flags()
    flags.DEFINE_list("runs", [], "Only these runs of the sweep (default: all).")
    flags.DEFINE_bool("train_only", False, "Train every run, evaluate none (evaluate with a later call).")
    flags.DEFINE_string("shard", "0/1", "i/N: run only runs i, i+N, ... (one process per device or host).")
    errors.run(main)
