"""`make explain-eval`: the attention's faithfulness and the pointing game, written as a report.

On `frames` validation frames, the causal effects and deletion curves of
`faithfulness`; on frames of the simulator's expert drives, the pointing game
of `pointing` and the same analysis again (the expert's steer is the label).

  python -m jaxdrive.evaluation.explain_eval --workdir=DIR [--frames=512] [--pointing_frames=300]

writes DIR/eval/explanations/faithfulness.{json,md} and PNG plots
(`faithfulness_report`), and the same analysis on frames of the expert's
closed-loop drives in explanations/closed_loop/. With --attention_only, only
the attention's measures and claims (`attention_game`), to DIR/eval/attention.json,
the input of the lever table (`attention_table`).
"""

import json
import time
from pathlib import Path

import numpy as np

from jaxdrive import data_sources, files, input_pipeline
from jaxdrive.evaluation import attention_game, faithfulness, faithfulness_report, pointing

CLOSED_LOOP_SOURCE = "closed-loop (the expert's drives; its steer is the label)"


def evaluate_faithfulness(
    predictor, params, frames, expert_steer, commands, out_dir, seed=0, chunk=32, pointing_game=None,
    source="validation", attention=None,
):  # fmt: skip
    """Runs everything on the frames and writes faithfulness.{json,md} and the PNGs; returns the JSON dict.

    pointing_game, attention: `pointing.pointing_game`'s and
    `attention_game.evaluate`'s results, written beside, if given.
    source: where the frames come from, for the report's text.
    """
    start = time.perf_counter()
    results = faithfulness.run_frames(predictor, params, frames, seed=seed, chunk=chunk)
    summary, mean_curves = faithfulness.summarise(results, expert_steer, commands, seed=seed)
    seconds = time.perf_counter() - start
    return faithfulness_report.write(
        out_dir, predictor.spec, frames, results, summary, mean_curves, commands, seconds, pointing_game,
        source, attention,
    )  # fmt: skip


def validation_frames(config, workdir, count):
    """`count` frames spread evenly over the validation split: (frames, expert steer, commands)."""
    datasets = input_pipeline.create_datasets(config, folders=data_sources.folders(config, workdir))
    if datasets.validation is None:
        raise ValueError(f"{workdir}: the experiment's data has no validation split to explain")
    keep = set(np.linspace(0, datasets.validation_size - 1, min(count, datasets.validation_size)).astype(int))
    frames, steer, commands, seen = [], [], [], 0
    for batch in datasets.validation():
        rows = [i for i in range(len(batch["steer"])) if seen + i in keep]
        seen += len(batch["steer"])
        frames.append(batch["frames"][rows])
        steer.append(batch["steer"][rows])
        commands.append(batch["command"][rows])
    return np.concatenate(frames), np.concatenate(steer), np.concatenate(commands)


def evaluate_workdir(
    config, predictor, params, workdir, frames=512, out_dir=None, seed=0, pointing_frames=pointing.FRAMES,
    own_drives=True,
):  # fmt: skip
    """The report on `frames` validation frames, written to out_dir (default WORKDIR/eval/explanations).

    pointing_frames: frames of the expert's closed-loop drives (0 skips
    them) for the pointing game, and for the same
    causal and deletion analysis as the validation frames, written to
    out_dir/closed_loop/. The attention's measures and the paper's claims
    (`attention_game`, the JSON's "attention" section) read the validation
    frames, the expert's drives and, with own_drives, the model's own drives
    of the same episodes.
    """
    drives = expert_drives(pointing_frames, seed)
    game = pointing.pointing_game(predictor, params, seed=seed, frames=drives) if drives else None
    out_dir = Path(out_dir or Path(workdir) / "eval" / "explanations")
    if predictor.spec.variant == "no_attention":  # no boxes to remove: the baselines' pointing game only
        return {**faithfulness_report.write_pointing_only(out_dir, game), "out_dir": str(out_dir)}
    (frames, steer, commands), attention = attention_measures(
        config, predictor, params, workdir, frames, pointing_frames, drives, seed, own_drives
    )
    report = evaluate_faithfulness(
        predictor,
        params,
        frames,
        steer,
        commands,
        out_dir,
        seed=seed,
        pointing_game=game,
        attention=attention,
    )
    if drives is not None:
        data, _ = drives
        evaluate_faithfulness(
            predictor, params, data["frame"], data["expert_steer"], data["command"],
            out_dir / "closed_loop", seed=seed, source=CLOSED_LOOP_SOURCE,
        )  # fmt: skip
    return {**report, "out_dir": str(out_dir)}


def expert_drives(pointing_frames=pointing.FRAMES, seed=0):
    """`pointing.game_frames` of about pointing_frames frames (0: None)."""
    return pointing.game_frames(pointing_frames, seed) if pointing_frames > 0 else None


def attention_measures(config, predictor, params, workdir, frames, pointing_frames, drives, seed, own_drives):
    """((frames, expert steer, commands) of the validation split, `attention_game.evaluate`'s dict).

    drives: `expert_drives(pointing_frames, seed)`; own_drives: also on the model's own drives
    of the same episodes (none without expert drives).
    """
    held_out = validation_frames(config, workdir, frames)
    attention = attention_game.evaluate(
        predictor, params, (held_out[0], held_out[2]), drives, own_drives, pointing_frames, seed,
        look_config(config),
    )  # fmt: skip
    return held_out, attention


def look_config(config):
    """config.attention_loss when the run trained with the look loss, else None."""
    cfg = config.get("attention_loss")
    return cfg if cfg is not None and cfg.get("look_weight", 0.0) > 0 else None


def attention_workdir(config, predictor, params, workdir, frames=512, pointing_frames=pointing.FRAMES,
                      seed=0, own_drives=True, step=None):  # fmt: skip
    """Only the attention's measures (`attention_game.evaluate`), written to WORKDIR/eval/attention.json."""
    if predictor.spec.variant == "no_attention":
        raise ValueError(f"{workdir}: the 'no_attention' variant has no attention to measure")
    drives = expert_drives(pointing_frames, seed)
    _, report = attention_measures(
        config, predictor, params, workdir, frames, pointing_frames, drives, seed, own_drives
    )
    report["step"] = step
    path = Path(workdir) / "eval" / "attention.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    files.write_text_atomic(path, json.dumps(report, indent=1))
    return path


def main(argv):
    from absl import flags

    from jaxdrive.evaluation import restore

    del argv
    f = flags.FLAGS
    if f.frames < 1:
        raise ValueError(f"--frames={f.frames}: expected at least 1")
    if f.pointing_frames < 0:
        raise ValueError(f"--pointing_frames={f.pointing_frames}: expected 0 (skip) or more")
    config, predictor, params, step = restore.load_model(f.workdir, f.checkpoint)
    if f.attention_only:
        path = attention_workdir(
            config, predictor, params, f.workdir, f.frames, f.pointing_frames, f.seed, f.own_drives, step
        )
        print(f"step {step}: the attention's measures; wrote {path}")
        return
    report = evaluate_workdir(
        config, predictor, params, f.workdir, f.frames, f.out, f.seed, f.pointing_frames, f.own_drives
    )
    if predictor.spec.variant == "no_attention":
        print(f"step {step}: pointing game of the saliency baselines; wrote {report['out_dir']}")
    else:
        seconds = report["seconds"]
        print(f"step {step}: {report['frames']} frames in {seconds:.0f} s; wrote {report['out_dir']}")


if __name__ == "__main__":
    from absl import flags

    from jaxdrive import errors

    flags.DEFINE_string("workdir", None, "Training work directory.", required=True)
    flags.DEFINE_integer("checkpoint", None, "Step (default: the latest).")
    flags.DEFINE_integer("frames", 512, "Validation frames, spread evenly over the split.")
    flags.DEFINE_integer("seed", 0, "Seed of the random order and of tie-breaking.")
    flags.DEFINE_integer(
        "pointing_frames", pointing.FRAMES, "Simulator frames of the pointing game (0 skips it)."
    )
    flags.DEFINE_string("out", None, "Output folder (default: WORKDIR/eval/explanations).")
    flags.DEFINE_bool("own_drives", True, "Also measure the attention on the model's own closed-loop drives.")
    flags.DEFINE_bool(
        "attention_only", False, "Only the attention's measures, to WORKDIR/eval/attention.json."
    )
    errors.run(main)
