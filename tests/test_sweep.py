"""Sweeps and reports: two tiny runs give a report with both rows; a rerun skips both."""

import pytest

from jaxdrive import report, sweep
from jaxdrive.errors import ConfigError


def test_sweeps_list_the_papers_comparisons():
    assert [r.name for r in sweep.load_sweep("paper_tables")] == ["attention", "no_attention"]
    ablation = {r.name: r.experiment for r in sweep.load_sweep("ablation")}
    assert ablation == {
        "all": "paper",
        "no_big_h": "no_big_h",
        "no_big_v": "no_big_v",
        "no_medium": "no_medium",
        "no_small": "no_small",
        "independent_rois": "independent_rois",
    }
    assert len(sweep.load_sweep("lr_batch")) == 9


def test_overrides_are_checked():
    config = sweep.load_experiment("paper")
    sweep.apply_overrides(config, sweep.parse_assignments(["model.box_types=['small']", "batch_size=8"]))
    assert config.model.box_types == ("small",) and config.batch_size == 8
    with pytest.raises(ConfigError, match="no field 'model.heads'"):
        sweep.apply_overrides(config, {"model.heads": 3})
    with pytest.raises(ConfigError, match="batch_size"):
        sweep.apply_overrides(config, {"batch_size": "big"})
    with pytest.raises(ValueError, match="unknown sweep 'nope'"):
        sweep.load_sweep("nope")


@pytest.mark.slow
def test_tiny_sweep_reports_both_runs_and_skips_them_on_rerun(tmp_path, capsys):
    eval_kwargs = {"suite": "smoke", "tasks": ["straight"], "towns": ["town2"], "gifs": 0}
    sweep.run_sweep("tiny", tmp_path, {}, eval_kwargs)
    path = report.write_report("tiny", tmp_path, "smoke")
    text = path.read_text()
    assert "| attention | smoke | 12 |" in text and "| no_attention | smoke | 12 |" in text
    for picture in ("curves.png", "success.png", "attention_attention.png"):
        assert (path.parent / picture).exists()
    capsys.readouterr()
    sweep.run_sweep("tiny", tmp_path, {}, eval_kwargs)
    out = capsys.readouterr().out
    assert out.count("trained to step 12: skipped") == 2 and out.count("evaluated: skipped") == 2
