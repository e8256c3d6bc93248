"""The run directory: its record round-trips, parts and retrainings are told apart, results merge."""

import json

import pytest

from jaxdrive import workdir
from jaxdrive.workdir import LostTraining, RunRecord


def _episode(index, success=True, task="straight"):
    return {"task": task, "town": "town1", "weather": 1, "index": index, "success": success}


def _results(run_dir, suite, step, episodes, seed=0, variant="attention", timing=None):
    out = workdir.eval_dir(run_dir, suite)
    out.mkdir(parents=True)
    payload = {"step": step, "seed": seed, "variant": variant, "episodes": episodes}
    workdir.write_results(out, {**payload, **({"timing": timing} if timing else {})})


def test_a_record_round_trips_with_the_fields_it_does_not_know(tmp_path):
    data = {
        "name": "attention_s0",
        "experiment": "default",
        "sweep": "cpu_tables",
        "overrides": {"seed": 0},
        "evaluated_parts": [["corl2017", 2300, {}], ["random", 2300, {"episodes": 10, "seed": 7}]],
        "retrained": [{"step": 2300, "train_wall_s": 1011, "metrics": "metrics.lost_2300.jsonl",
                       "suites_driven_before": ["corl2017"], "at": "2026-01-01T00:00Z",
                       "same_losses": False, "max_loss_rel_diff": 0.5}],  # fmt: skip
        "trained_step": 2300,
        "train_wall_s": 1575.0,
        "note": "kept as written",
    }
    (tmp_path / "run.json").write_text(json.dumps(data))
    record = RunRecord.load(tmp_path)
    assert record.trained_step == 2300 and record.notes == {"note": "kept as written"}
    assert record.retrained[0].suites_driven_before == ("corl2017",)
    record.save(tmp_path)
    assert json.loads((tmp_path / "run.json").read_text()) == data
    assert RunRecord.load(tmp_path / "none") == RunRecord()


@pytest.mark.parametrize(
    "data, match",
    [
        ("{", "not valid JSON"),
        ("[]", "expected a JSON object"),
        ('{"evaluated_parts": [["corl2017", 12]]}', r"evaluated_parts: expected \[suite, step, \{filters"),
        ('{"retrained": [{"train_wall_s": 3}]}', "retrained: expected an object with a step"),
        ('{"retrained": 3}', "retrained: expected a list, got 3"),
    ],
)
def test_a_damaged_record_is_an_error_naming_the_file_and_field(tmp_path, data, match):
    (tmp_path / "run.json").write_text(data)
    with pytest.raises(workdir.RunFileError, match=match) as error:
        RunRecord.load(tmp_path)
    assert str(tmp_path / "run.json") in str(error.value) and "\n" not in str(error.value)


def test_a_part_is_pending_until_its_checkpoint_drove_it(tmp_path):
    record = RunRecord(trained_step=12)
    part = workdir.suite_part({"suite": "corl2017", "towns": ("town2",), "episodes": None, "seed": 0})
    assert part == {"towns": ["town2"]}  # as run.json keeps it
    assert workdir.pending(tmp_path, record, "corl2017", part)
    record = record.with_evaluated("corl2017", part)
    assert workdir.pending(tmp_path, record, "corl2017", part)  # recorded, but no results
    _results(tmp_path, "corl2017", 12, [_episode(0)])
    assert not workdir.pending(tmp_path, record, "corl2017", part)
    assert workdir.pending(tmp_path, record, "corl2017", {})  # the whole suite is another part
    assert workdir.pending(tmp_path, record.replace(trained_step=24), "corl2017", part)  # a newer step
    assert record.with_evaluated("corl2017", part).evaluated_parts == record.evaluated_parts


def test_training_again_keeps_each_lost_trainings_metrics_and_compares_losses(tmp_path):
    losses = [{"kind": "train", "step": s, "loss": 1.0 / s} for s in (4, 8)]
    metrics = tmp_path / "metrics.jsonl"
    metrics.write_text("".join(json.dumps(r) + "\n" for r in losses))
    record = RunRecord(trained_step=8, train_wall_s=30.0, evaluated_parts=(("smoke", 8, {}),))
    record = workdir.train_again(tmp_path, record)
    assert record.trained_step is None and RunRecord.load(tmp_path) == record
    lost = record.retrained[0]
    assert (lost.step, lost.train_wall_s, lost.metrics) == (8, 30.0, "metrics.lost_8.jsonl")
    assert lost.suites_driven_before == ("smoke",) and lost.same_losses is None
    metrics.write_text("".join(json.dumps({**r, "loss": 2 * r["loss"]}) + "\n" for r in losses))
    record = workdir.with_loss_change(tmp_path, record.replace(trained_step=8, train_wall_s=20.0))
    assert record.retrained[0].same_losses is False and record.retrained[0].max_loss_rel_diff == 1.0
    assert workdir.with_loss_change(tmp_path, record) == record  # compared once
    again = workdir.train_again(tmp_path, record)
    assert [e.metrics for e in again.retrained] == ["metrics.lost_8.jsonl", "metrics.lost_8.1.jsonl"]


def test_the_record_names_the_training_that_drove_a_suite():
    lost = LostTraining(12, 30.0, "metrics.lost_12.jsonl", suites_driven_before=("smoke",))
    record = RunRecord(trained_step=12, train_wall_s=10.0, retrained=(lost,))
    assert record.training_that_drove(("smoke",)) == lost and record.training_that_drove(("random",)) is None
    assert record.metrics_file(("smoke",)) == "metrics.lost_12.jsonl"
    assert record.train_wall_s_of(("smoke",)) == 30
    assert record.metrics_file(("random",)) == "metrics.jsonl" and record.train_wall_s_of(("random",)) == 10
    kept_none = record.replace(retrained=(LostTraining(step=12, suites_driven_before=("smoke",)),))
    assert kept_none.metrics_file(("smoke",)) is None


def test_episodes_merge_across_suites_of_one_checkpoint_and_seed(tmp_path):
    merged = workdir.merge_episodes([_episode(0, False)], [_episode(0, True)])
    assert merged == [_episode(0, True)]  # a later run of the same episode replaces the earlier
    _results(tmp_path, "ablation", 100, [_episode(0), _episode(3, False, "one_turn")])
    timing = {"wall_s": 5.0, "wall_s_all_parts": 9.0}
    _results(tmp_path, "corl2017", 100, [_episode(0), _episode(1)], timing=timing)
    _results(tmp_path, "smoke", 50, [_episode(2)])  # another checkpoint's
    _results(tmp_path, "random", 100, [_episode(4)], seed=7)  # other routes
    _results(tmp_path, "corl2017_expert", 100, [_episode(5)], variant="expert")
    suites = ("corl2017", "ablation", "smoke", "random", "corl2017_expert")
    driven = workdir.driven_episodes(tmp_path, 100, suites)
    assert [workdir.episode_id(e) for e in driven] == [
        ("one_turn", "town1", 1, 3), ("straight", "town1", 1, 0), ("straight", "town1", 1, 1)
    ]  # fmt: skip
    assert workdir.driven_episodes(tmp_path, 100, ("random",), seed=7) == [_episode(4)]
    assert workdir.resumable_results(workdir.eval_dir(tmp_path, "smoke"), 100, 0) == {}
    assert workdir.resumable_results(workdir.eval_dir(tmp_path, "random"), 100, 0) == {}
    results = workdir.suite_results(tmp_path)
    assert sorted(results) == ["ablation", "corl2017", "corl2017_expert", "random", "smoke"]
    assert workdir.driving_wall_s(results["corl2017"]) == 9.0  # every part's, not the last one's
    assert workdir.driving_wall_s(results["smoke"]) == 0  # no timing


def test_an_export_holds_the_results_and_no_checkpoints(tmp_path):
    (tmp_path / "run.json").write_text("{}")
    (tmp_path / "metrics.jsonl").write_text("")
    (tmp_path / "metrics.lost_12.jsonl").write_text("")
    (tmp_path / "checkpoints" / "12").mkdir(parents=True)
    _results(tmp_path, "smoke", 12, [_episode(0)])
    pictures = workdir.eval_dir(tmp_path, "smoke") / workdir.EXPLANATIONS
    pictures.mkdir()
    for name in ("figure5.png", "faithfulness.json", "episode.gif"):
        (pictures / name).write_text("")
    exported = {str(p.relative_to(tmp_path)) for p in workdir.exported_files(tmp_path)}
    pictures = ("eval/smoke/explanations/figure5.png", "eval/smoke/explanations/faithfulness.json")
    files = ("run.json", "metrics.jsonl", "metrics.lost_12.jsonl", "eval/smoke/results.json")
    assert exported == {*files, *pictures}
    assert workdir.has_checkpoint(tmp_path) and not workdir.has_checkpoint(tmp_path / "none")
