"""Sweeps and reports: two tiny runs give a report with both rows; a rerun skips both."""

import json

import pytest

from jaxdrive import config_checks, configs, report, sweep
from jaxdrive.errors import ConfigError


def test_sweeps_list_the_papers_comparisons():
    assert [r.name for r in configs.load_sweep("paper_tables")] == ["attention", "no_attention"]
    ablation = {r.name: r.experiment for r in configs.load_sweep("ablation")}
    assert ablation == {
        "all": "paper",
        "no_big_h": "no_big_h",
        "no_big_v": "no_big_v",
        "no_medium": "no_medium",
        "no_small": "no_small",
        "independent_rois": "independent_rois",
    }
    assert len(configs.load_sweep("lr_batch")) == 9
    cpu = {r.name: r for r in configs.load_sweep("cpu_tables")}
    assert list(cpu)[:4] == ["attention_s0", "no_attention_s0", "attention_s1", "no_attention_s1"]
    assert all(r.experiment == "no_look" for r in cpu.values())
    assert cpu["no_big_v_s0"].overrides["model.box_types"] == ("big_h", "medium", "small")
    assert cpu["no_medium_s1"].overrides["seed"] == 1 and cpu["independent_rois_s1"].overrides["seed"] == 1
    for run in cpu.values():  # every run is a valid config, with the recipe the sweep began with
        config = configs.load(run.experiment, run.overrides)
        assert config.dagger.takeover_distance == 2.0
    look = {r.name: r for r in configs.load_sweep("look_tables")}
    assert list(look)[:2] == ["attention_s0", "no_attention_s0"] and len(look) == 6
    for run in look.values():  # the default's recipe; no attention has no look term to train
        config = configs.load(run.experiment, run.overrides)
        config_checks.check_config(config)
        assert config.dagger.takeover_distance == 4.0
        assert (config.attention_loss.look_weight > 0) == (config.model.variant != "no_attention")
    straight = {r.name: r for r in configs.load_sweep("look_straight_tables")}
    assert list(straight)[:3] == ["attention_s0", "no_attention_s0", "no_attention_valid_tail_s0"]
    assert len(straight) == 9
    frames = set()
    for run in straight.values():  # every run a valid config on the same collected frames
        config = configs.load(run.experiment, run.overrides)
        config_checks.check_config(config)
        frames.add((config.data.sim.traffic, config.data.sim.seed, config.data.sim.episodes))
        assert config.seed == int(run.name[-1])
    assert len(frames) == 1


def test_overrides_are_checked():
    config = configs.load("paper")
    configs.apply_overrides(config, configs.parse_assignments(["model.box_types=['small']", "batch_size=8"]))
    assert config.model.box_types == ("small",) and config.batch_size == 8
    with pytest.raises(ConfigError, match="no field 'model.heads'"):
        configs.apply_overrides(config, {"model.heads": 3})
    with pytest.raises(ConfigError, match="batch_size"):
        configs.apply_overrides(config, {"batch_size": "big"})
    with pytest.raises(ValueError, match="unknown sweep 'nope'"):
        configs.load_sweep("nope")


@pytest.mark.slow
def test_tiny_sweep_reports_both_runs_and_skips_them_on_rerun(tmp_path, capsys):
    eval_kwargs = {"suite": "smoke", "tasks": ["straight"], "towns": ["town2"], "gifs": 0}
    sweep.run_sweep("tiny", tmp_path, {}, eval_kwargs, train_only=True)
    assert not list(tmp_path.glob("tiny/*/eval")) and len(list(tmp_path.glob("tiny/*/run.json"))) == 2
    sweep.run_sweep("tiny", tmp_path, {}, eval_kwargs)
    path = report.write_report("tiny", tmp_path, "smoke")
    text = path.read_text()
    assert "| attention | smoke | 12 |" in text and "| no_attention | smoke | 12 |" in text
    for picture in ("curves.png", "success_table4.png", "attention_attention.png"):
        assert (path.parent / picture).exists()
    capsys.readouterr()
    sweep.run_sweep("tiny", tmp_path, {}, eval_kwargs)
    out = capsys.readouterr().out
    assert out.count("trained to step 12: skipped") == 2 and out.count("evaluated: skipped") == 2


def _handmade_run(sweep_dir, name, successes, suite="ablation", seed=0):
    """A finished run folder: run.json and its suite's results.json (ids from that suite)."""
    from jaxdrive.evaluation import suites

    ids = suites.episode_ids(suites.get_suite(suite))[: len(successes)]
    workdir = sweep_dir / name
    (workdir / "eval" / suite).mkdir(parents=True)
    (workdir / "run.json").write_text(json.dumps({"name": name, "experiment": "default", "trained_step": 7}))
    episodes = [
        {"task": t, "town": town, "weather": w, "index": i, "success": bool(s)}
        for (t, town, w, i), s in zip(ids, successes, strict=True)
    ]
    results = {"step": 7, "seed": seed, "variant": "attention", "device": "cpu", "episodes": episodes}
    (workdir / "eval" / suite / "results.json").write_text(json.dumps(results))


def test_report_on_seeds_shows_means_intervals_and_one_row_per_variant(tmp_path):
    sweep_dir = tmp_path / "handmade"
    n = 40  # the first 40 ablation episodes: straight, town1, weathers 1-4
    _handmade_run(sweep_dir, "good_s0", [1] * n)
    _handmade_run(sweep_dir, "good_s1", [1] * (n - 4) + [0] * 4)
    _handmade_run(sweep_dir, "bad_s0", [0] * n)
    _handmade_run(sweep_dir, "bad_s1", [1] * 10 + [0] * (n - 10))
    text = report.write_report("handmade", tmp_path, "corl2017").read_text()
    summary = text.split("## Summary")[1].split("##")[0]
    rows = [line for line in summary.splitlines() if line.startswith("| bad") or line.startswith("| good")]
    assert len(rows) == 2  # one row per variant, not per seed
    bad, good = sorted(rows)
    assert good.startswith("| good | 2 |") and "95 [" in good  # mean of 100 and 90
    assert bad.startswith("| bad | 2 |") and "12 [" in bad  # mean of 0 and 25
    # No sweep module: variants in name order, so `bad` is the reference of the differences.
    assert "+82 [" in good and "*" in good  # good - bad, paired, distinguishable from 0
    payload = json.loads((tmp_path / "handmade" / "report" / "results.json").read_text())
    straight = payload["tables"]["ablation"]["cells"]["good"]["straight"]
    assert straight["mean"] == 95 and straight["seeds"] == 2 and straight["low"] < 95 <= straight["high"]
    assert (tmp_path / "handmade" / "report" / "success_ablation.png").exists()


def test_the_random_suite_gets_a_report_of_its_own(tmp_path):
    sweep_dir = tmp_path / "handmade"
    for name, success in (("good_s0", 1), ("bad_s0", 0)):
        _handmade_run(sweep_dir, name, [success] * 40)
        _handmade_run(sweep_dir, name, [success] * 24, suite="random")
    fixed = report.write_report("handmade", tmp_path, "corl2017")
    own = report.write_report("handmade", tmp_path, "random")
    assert fixed == sweep_dir / "report" / "report.md"
    assert own == sweep_dir / "report" / "random" / "report.md"
    assert "suite `corl2017`" in fixed.read_text() and "suite `random`" in own.read_text()
    assert "Random routes" in own.read_text() and "Random routes" not in fixed.read_text()
    assert "CARLA number" not in own.read_text()  # no paper number for random routes


def test_the_papers_carla_numbers_stand_beside_ours(tmp_path):
    sweep_dir = tmp_path / "handmade"
    _handmade_run(sweep_dir, "attention_s0", [1] * 10)  # the ablation suite's 10 straight episodes
    _handmade_run(sweep_dir, "independent_rois_s0", [1] * 10)
    text = report.write_report("handmade", tmp_path, "corl2017").read_text()
    ablation = text.split("## Box ablation")[1].split("##")[0]
    assert "| Straight | 100 [100, 100] (100) | 100 [100, 100] (100) |" in ablation
    assert "| **Average** | 100 [100, 100] (95) | 100 [100, 100] (58) |" in ablation  # mean of 4 tasks
    assert "the paper's CARLA number" in ablation


def test_the_random_report_holds_the_runs_of_its_seed_only(tmp_path):
    """Other seeds are other routes under the same episode ids: never paired with each other."""
    sweep_dir = tmp_path / "handmade"
    _handmade_run(sweep_dir, "good_s0", [1] * 24, suite="random", seed=7)
    _handmade_run(sweep_dir, "bad_s0", [0] * 24, suite="random", seed=7)
    _handmade_run(sweep_dir, "other_s0", [1] * 24, suite="random", seed=3)
    text = report.write_report("handmade", tmp_path, "random", seed=7).read_text()
    assert "2 run(s) with closed-loop results, suite `random`, seed 7" in text
    assert "| good |" in text and "| bad |" in text and "other" not in text
    assert "+100 [" in text.split("## Summary")[1]  # good - bad (name order), every episode paired
    none = report.write_report("handmade", tmp_path, "random").read_text()  # seed 0: none drove it
    assert "0 run(s)" in none and "ARGS=--seed=0" in none


def test_a_run_stopped_by_sigterm_is_not_taken_as_trained(tmp_path, monkeypatch):
    from jaxdrive import train

    def preempted(config, workdir, raise_on_preemption=False):
        assert raise_on_preemption  # the sweep must be told, not handed a part-trained state
        raise train.Preempted(5)

    monkeypatch.setattr(train, "train_and_evaluate", preempted)
    with pytest.raises(SystemExit) as stop:
        sweep.run_sweep("tiny", tmp_path, {}, {"suite": "smoke"})
    assert stop.value.code == 143
    record = tmp_path / "tiny" / "attention" / "run.json"
    assert not record.exists() or "trained_step" not in json.loads(record.read_text())
    assert not (tmp_path / "tiny" / "no_attention").exists()  # the sweep stopped there


def test_a_run_whose_checkpoints_are_gone_is_trained_again_for_a_new_suite(tmp_path, monkeypatch, capsys):
    """An exported run copied back (results, no checkpoints) drives a new suite after training again."""
    from types import SimpleNamespace

    from jaxdrive import train
    from jaxdrive.evaluation import evaluate

    losses = [{"kind": "train", "step": s, "loss": 1.0 / s} for s in (4, 8, 12)]
    workdir = tmp_path / "tiny" / "attention"
    (workdir / "eval" / "smoke").mkdir(parents=True)
    episode = {"task": "straight", "town": "town2", "weather": 1, "index": 0, "success": True}
    (workdir / "eval" / "smoke" / "results.json").write_text(json.dumps({"step": 12, "episodes": [episode]}))
    (workdir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in losses))
    record = {"trained_step": 12, "train_wall_s": 30.0, "evaluated_parts": [["smoke", 12, {}]]}
    (workdir / "run.json").write_text(json.dumps(record))
    trained, driven = [], []

    def fake_train(config, workdir, raise_on_preemption=False):
        trained.append(workdir.name)
        (workdir / "checkpoints" / "12").mkdir(parents=True)
        (workdir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in losses))
        return SimpleNamespace(step=12)

    def fake_evaluate(workdir, suite, **kwargs):
        driven.append(suite)
        (workdir / "eval" / suite).mkdir(parents=True, exist_ok=True)
        (workdir / "eval" / suite / "results.json").write_text(json.dumps({"step": 12}))

    monkeypatch.setattr(train, "train_and_evaluate", fake_train)
    monkeypatch.setattr(evaluate, "evaluate", fake_evaluate)
    sweep.run_sweep("tiny", tmp_path, {}, {"suite": "smoke"}, only=("attention",))
    assert trained == [] and driven == []  # its suite is driven: nothing to do, nothing trained
    assert "evaluated: skipped" in capsys.readouterr().out

    sweep.run_sweep("tiny", tmp_path, {}, {"suite": "random"}, only=("attention",))
    assert trained == ["attention"] and driven == ["random"]
    assert "has no checkpoint" in capsys.readouterr().out
    record = json.loads((workdir / "run.json").read_text())
    assert record["trained_step"] == 12 and record["train_wall_s"] < 30.0
    assert record["retrained"][0]["step"] == 12 and record["retrained"][0]["train_wall_s"] == 30.0
    assert record["retrained"][0]["same_losses"] and record["retrained"][0]["max_loss_rel_diff"] == 0.0
    assert (workdir / "metrics.lost_12.jsonl").exists()
    assert ["smoke", 12, {}] in record["evaluated_parts"] and ["random", 12, {}] in record["evaluated_parts"]

    assert record["retrained"][0]["suites_driven_before"] == ["smoke"]
    assert "trained again" not in report.write_report("tiny", tmp_path, "smoke").read_text()  # same losses
    lost = {**record["retrained"][0], "same_losses": False, "max_loss_rel_diff": 0.2}
    parted = {**record, "retrained": [lost]}
    (workdir / "run.json").write_text(json.dumps(parted))
    text = report.write_report("tiny", tmp_path, "smoke").read_text()
    assert "`attention` was trained again" in text and "up to 20.0%" in text and "(`smoke`)" in text
    run = next(r for r in report.load_runs(tmp_path / "tiny", "smoke") if r.name == "attention")
    assert run.metrics_path("smoke").name == "metrics.lost_12.jsonl"  # smoke was driven before
    assert run.metrics_path("random").name == "metrics.jsonl"
    assert "| attention | smoke | 12 | attention | 1 | 0.01 |" in text  # the first training's 30 s
    (workdir / "run.json").write_text(json.dumps(record))

    # Now it has a checkpoint: a third suite is driven, not trained.
    sweep.run_sweep("tiny", tmp_path, {}, {"suite": "ablation"}, only=("attention",))
    assert trained == ["attention"] and driven == ["random", "ablation"]

    # Exported and copied back to a new machine: trained a second time, both earlier trainings'
    # metrics are kept (and exported), the first one's under its original name.
    exported = report.export("tiny", tmp_path, tmp_path / "export" / "tiny")
    assert (exported / "attention" / "metrics.lost_12.jsonl").exists()
    assert not (exported / "attention" / "checkpoints").exists()
    first = (workdir / "metrics.lost_12.jsonl").read_text()
    losses[:] = [{**r, "loss": 2 * r["loss"]} for r in losses]  # the new machine's training differs
    copy = tmp_path / "export" / "tiny" / "attention"
    sweep.run_sweep("tiny", tmp_path / "export", {}, {"suite": "corl2017"}, only=("attention",))
    assert trained == ["attention", "attention"]
    record = json.loads((copy / "run.json").read_text())
    kept = [e.get("metrics") for e in record["retrained"]]
    assert kept == ["metrics.lost_12.jsonl", "metrics.lost_12.1.jsonl"]
    assert (copy / "metrics.lost_12.jsonl").read_text() == first
    assert not record["retrained"][1]["same_losses"] and record["retrained"][1]["max_loss_rel_diff"] == 1.0
