"""A run's work directory: every path in it, its record (run.json) and its results.

  run.json                         RunRecord: the run's sweep, experiment, overrides,
                                   trained step and the suites (parts) its checkpoint drove
  metrics.jsonl                    training and validation metrics (metrics_writer.py)
  metrics.lost_<step>[.<n>].jsonl  the metrics of an earlier training whose checkpoints were lost
  checkpoints/<step>/              checkpoints (checkpoint.py)
  eval/<suite>/results.json        closed-loop results of one checkpoint: `step`, `seed`,
                                   `timing`, `episodes` (beside results.csv, results.md)
  eval/<suite>/explanations/       attention figures, the episode viewer, faithfulness.json

The sweep, the report and the evaluation read and write these through this module.
"""

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from jaxdrive import files
from jaxdrive.errors import JaxdriveError

RUN = "run.json"
METRICS = "metrics.jsonl"
LOST_METRICS = "metrics.lost_{step}.jsonl"
CHECKPOINTS = "checkpoints"
EVAL = "eval"
RESULTS = "results.json"
EXPLANATIONS = "explanations"
# Eval filters that pick a part of a suite; run.json records each part driven.
PART_KEYS = ("tasks", "towns", "weathers", "episodes", "seed")
# What an export copies of a run: enough to rebuild the report, no checkpoints or data.
EXPORTED = (RUN, METRICS, "metrics.lost_*.jsonl", f"{EVAL}/*/{RESULTS}", f"{EVAL}/*/results.md",
            f"{EVAL}/*/{EXPLANATIONS}/figure5.png", f"{EVAL}/*/{EXPLANATIONS}/faithfulness.json",
            f"{EVAL}/*/{EXPLANATIONS}/faithfulness.md")  # fmt: skip


class RunFileError(JaxdriveError, ValueError):
    """A file of a work directory that cannot be read as what it should hold."""


def checkpoint_dir(workdir):
    return Path(workdir).absolute() / CHECKPOINTS


def eval_dir(workdir, suite):
    return Path(workdir) / EVAL / suite


def has_checkpoint(workdir):
    directory = checkpoint_dir(workdir)
    return directory.is_dir() and any(p.name.isdigit() for p in directory.iterdir())


def run_dirs(sweep_dir):
    """The run folders of a sweep: those with a run.json."""
    return [path.parent for path in sorted(Path(sweep_dir).glob(f"*/{RUN}"))]


def exported_files(workdir):
    """The files of `EXPORTED` that the run folder holds."""
    return [path for pattern in EXPORTED for path in sorted(Path(workdir).glob(pattern))]


def eval_file(workdir, suite, relative):
    """eval/<suite>/<relative> of the run, else the first other suite's, else None."""
    candidates = [eval_dir(workdir, suite) / relative]
    candidates += sorted(Path(workdir).glob(f"{EVAL}/*/{relative}"))
    return next((p for p in candidates if p.exists()), None)


# Results: eval/<suite>/results.json.


def episode_id(result):
    """(task, town, weather, index) of an episode's result dict."""
    return (result["task"], result["town"], int(result["weather"]), int(result["index"]))


def merge_episodes(*episode_lists):
    """Results of suites run in parts: later runs of the same episode replace earlier ones."""
    merged = {}
    for episodes in episode_lists:
        for e in episodes:
            merged[episode_id(e)] = e
    return [merged[k] for k in sorted(merged)]


def read_results(out_dir):
    """out_dir/results.json; {} where there is none."""
    return _read_json(Path(out_dir) / RESULTS) or {}


def write_results(out_dir, payload):
    """out_dir/results.json, written whole or not at all: a resumed evaluation reads it back."""
    text = json.dumps(payload, indent=1, default=_json_default)
    files.write_text_atomic(Path(out_dir) / RESULTS, text)


def resumable_results(out_dir, step, seed):
    """out_dir's results if checkpoint `step` drove them on the routes of `seed`, else {}.

    Results of another checkpoint, or of other random routes, are not merged with new ones.
    """
    saved = read_results(out_dir)
    return saved if saved.get("step") == step and saved.get("seed", 0) == seed else {}


def suite_results(workdir):
    """{suite folder name: its results.json} of every suite the run has results of."""
    return {p.parent.name: _read_json(p) for p in sorted(Path(workdir).glob(f"{EVAL}/*/{RESULTS}"))}


def driving_wall_s(results):
    """Seconds spent driving every part of a suite's results with their checkpoint."""
    return (results.get("timing") or {}).get("wall_s_all_parts", 0.0)


def driven_episodes(workdir, step, suite_names, seed=0):
    """Episodes checkpoint `step` of `workdir` drove in the given suites (eval/<suite>/results.json).

    seed: the random suite's routes (the fixed suites are saved with seed 0); results
    driven with another seed are other routes under the same episode ids, so left out.

    The fixed suites share episodes (ablation is a part of corl2017), and the
    simulator is deterministic given an episode's key, which depends on the
    episode's identity only: a shared episode's result is the same in each.
    Expert results and results of other checkpoints are left out.
    """
    found = []
    for name in suite_names:
        results = read_results(eval_dir(workdir, name))
        ours = results.get("step") == step and results.get("variant") != "expert"
        if ours and results.get("seed", 0) == seed:
            found = merge_episodes(found, results.get("episodes", []))
    return found


def suite_part(eval_kwargs):
    """The filters of evaluate()'s keyword arguments that pick a part of a suite, as run.json keeps them."""
    return json.loads(json.dumps({k: v for k, v in eval_kwargs.items() if k in PART_KEYS and v}))


# The record: run.json.


@dataclasses.dataclass(frozen=True)
class LostTraining:
    """An earlier training of a run, whose checkpoints were lost; the run was trained again after it.

    step: the step it reached. train_wall_s: its training time, s. metrics: its metrics file
    in the run folder (None: none was kept). suites_driven_before: the suites its checkpoint
    drove. at: when the run was trained again (UTC). same_losses, max_loss_rel_diff: how the
    next training's logged losses compare with its own (None until that training ends).
    """

    step: int
    train_wall_s: float | None = None
    metrics: str | None = None
    suites_driven_before: tuple[str, ...] = ()
    at: str | None = None
    same_losses: bool | None = None
    max_loss_rel_diff: float | None = None

    def to_json(self):
        out = dataclasses.asdict(self)
        out["suites_driven_before"] = list(self.suites_driven_before)
        return {k: v for k, v in out.items() if v is not None or k == "train_wall_s"}


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """run.json: what a sweep knows of one run.

    trained_step: the final step of its training (None: not trained, or to be trained again).
    train_wall_s: that training's time, s. evaluated_parts: (suite, step, part) that the
    checkpoint of `step` drove, part being the filters (`suite_part`; {}: the whole suite).
    retrained: the earlier trainings whose checkpoints were lost, oldest first. notes: any
    other field of the file, kept as written.
    """

    name: str | None = None
    experiment: str | None = None
    sweep: str | None = None
    overrides: dict | None = None
    trained_step: int | None = None
    train_wall_s: float | None = None
    evaluated_parts: tuple[tuple[str, int, dict], ...] = ()
    retrained: tuple[LostTraining, ...] = ()
    notes: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def load(cls, workdir):
        """The record of `workdir`; an empty one where it has no run.json."""
        path = Path(workdir) / RUN
        data = _read_json(path)
        if data is None:
            return cls()
        if not isinstance(data, dict):
            raise RunFileError(f"{path}: expected a JSON object, got {type(data).__name__}")
        for name in ("evaluated_parts", "retrained"):
            if not isinstance(data.get(name, []), list):
                raise RunFileError(f"{path}: {name}: expected a list, got {data[name]!r}")
        fields = {f.name for f in dataclasses.fields(cls)} - {"notes"}
        record = cls(
            **{k: v for k, v in data.items() if k in fields},
            notes={k: v for k, v in data.items() if k not in fields},
        )
        return record.replace(
            evaluated_parts=tuple(_part(path, p) for p in record.evaluated_parts),
            retrained=tuple(_lost_training(path, e) for e in record.retrained),
        )

    def save(self, workdir):
        files.write_text_atomic(Path(workdir) / RUN, json.dumps(self.to_json(), indent=1, default=str))

    def to_json(self):
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "notes"}
        out["evaluated_parts"] = [list(p) for p in self.evaluated_parts]
        out["retrained"] = [e.to_json() for e in self.retrained]
        out = {k: v for k, v in out.items() if v not in (None, [])}
        return {**out, **self.notes}

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    def evaluated(self, suite, part):
        """Whether the final checkpoint drove this part of `suite` (part: `suite_part`)."""
        return (suite, self.trained_step, part) in self.evaluated_parts

    def with_evaluated(self, suite, part):
        key = (suite, self.trained_step, part)
        return self.replace(evaluated_parts=tuple(p for p in self.evaluated_parts if p != key) + (key,))

    def training_that_drove(self, suite_names):
        """The lost training whose checkpoint drove any of `suite_names`; None: the current one."""
        return next((e for e in self.retrained if set(suite_names) & set(e.suites_driven_before)), None)

    def metrics_file(self, suite_names):
        """The metrics file (name in the run folder) of the training that drove `suite_names`."""
        lost = self.training_that_drove(suite_names)
        return METRICS if lost is None else lost.metrics

    def train_wall_s_of(self, suite_names):
        """Training seconds of the checkpoint that drove `suite_names` (None: not recorded)."""
        lost = self.training_that_drove(suite_names)
        return self.train_wall_s if lost is None else lost.train_wall_s


def pending(workdir, record, suite, part):
    """Whether this suite (or this part of it, e.g. --towns=town2) is still to be driven by the final step."""
    saved = read_results(eval_dir(workdir, suite))
    driven = bool(saved) and saved.get("step") == record.trained_step
    return not record.evaluated(suite, part) or not driven


def train_again(workdir, record):
    """The record of a run, trained but with its checkpoints gone, set up to be trained again.

    That is a run folder copied back from an export (results, no checkpoints) or left by a
    machine that was replaced. The run is trained again from step 0, from the same config and
    seed; its old training metrics are kept as metrics.lost_<step>.jsonl (`retrained[-1].metrics`;
    metrics.lost_<step>.<n>.jsonl when trained again a second time), to be compared with the new
    ones when training ends (`with_loss_change`). Saves the record.
    """
    lost = LostTraining(step=record.trained_step, train_wall_s=record.train_wall_s)
    metrics = Path(workdir) / METRICS
    if metrics.exists():  # a run trained again twice keeps both earlier trainings' metrics
        name, copies = LOST_METRICS.format(step=lost.step), len(record.retrained)
        name = name if copies == 0 else name.replace(".jsonl", f".{copies}.jsonl")
        metrics.rename(Path(workdir) / name)
        lost = dataclasses.replace(lost, metrics=name)
    lost = dataclasses.replace(
        lost,
        suites_driven_before=tuple(sorted({part[0] for part in record.evaluated_parts})),
        at=time.strftime("%Y-%m-%dT%H:%MZ", time.gmtime()),
    )
    record = record.replace(trained_step=None, train_wall_s=None, retrained=record.retrained + (lost,))
    record.save(workdir)
    return record


def with_loss_change(workdir, record):
    """The record with how the new training's logged losses compare with the last lost training's.

    `same_losses` and `max_loss_rel_diff` of retrained[-1]: the same recipe and seed give the
    same losses on one machine, and may part by float rounding on another CPU. Unchanged when
    the lost training kept no metrics, or when they are compared already.
    """
    if not record.retrained or record.retrained[-1].same_losses is not None:
        return record
    lost = record.retrained[-1]
    if lost.metrics is None or not (Path(workdir) / lost.metrics).exists():
        return record
    old, new = _train_losses(Path(workdir) / lost.metrics), _train_losses(Path(workdir) / METRICS)
    diffs = [abs(new[s] - old[s]) / max(abs(old[s]), 1e-12) for s in sorted(set(old) & set(new))]
    compared = dataclasses.replace(lost, same_losses=old == new, max_loss_rel_diff=max(diffs, default=None))
    return record.replace(retrained=record.retrained[:-1] + (compared,))


def _train_losses(path):
    """{step: loss} of the training records of a metrics file (one JSON object a line)."""
    if not path.exists():
        return {}
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return {r["step"]: r["loss"] for r in records if r["kind"] == "train"}


def _read_json(path):
    """The JSON of `path`; None where there is no such file."""
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        return None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise RunFileError(f"{path}: not valid JSON ({e})") from None


def _part(path, entry):
    if not (isinstance(entry, list) and len(entry) == 3 and isinstance(entry[2], dict)):
        raise RunFileError(f"{path}: evaluated_parts: expected [suite, step, {{filters}}], got {entry!r}")
    return tuple(entry)


def _lost_training(path, entry):
    names = {f.name for f in dataclasses.fields(LostTraining)}
    if not (isinstance(entry, dict) and "step" in entry and set(entry) <= names):
        expected = f"an object with a step, of fields {sorted(names)}"
        raise RunFileError(f"{path}: retrained: expected {expected}, got {entry!r}")
    return LostTraining(**{**entry, "suites_driven_before": tuple(entry.get("suites_driven_before", ()))})


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"not JSON serialisable: {type(v)}")
