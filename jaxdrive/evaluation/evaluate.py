"""`make eval`: a checkpoint -> closed-loop results, offline metrics and explanations.

  python -m jaxdrive.main --mode=eval --workdir=DIR [--checkpoint=STEP] [--suite=corl2017]
      [--tasks=straight,one_turn] [--towns=town1] [--weathers=1,3] [--episodes=5]
  python -m jaxdrive.main --mode=eval --workdir=DIR --suite=random --seed=S --episodes=N

Writes DIR/eval/<suite>/results.{json,csv,md}, offline.json and explanations/
(--precision=bfloat16: DIR/eval/<suite>_bf16/, the convolutions on oneDNN's
bf16 kernels, `with_precision`).
Episodes already in results.json are kept and not driven again, so a suite
can be run in parts (filters) and resumed; the parts merge. results.json is
rewritten as episodes finish, so an interrupted run resumes where it stopped.
"""

import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from absl import app, flags

from jaxdrive import commands as commands_lib
from jaxdrive import data_sources, input_pipeline, models
from jaxdrive import workdir as workdir_lib
from jaxdrive.evaluation import closed_loop, explain, explain_eval, metrics, restore, suites, viewer
from jaxdrive.evaluation import offline as offline_lib
from jaxdrive.models import backbone, driving_model
from jaxdrive.ops import onednn
from jaxdrive.sim import dynamics
from jaxdrive.sim import scenarios as sim_scenarios

# The closed loop's arithmetic: 'float32', as the model trained, or 'bfloat16',
# its convolutions on oneDNN's bf16 kernels (`with_precision`).
PRECISIONS = ("float32", "bfloat16")
BF16_SUFFIX = "_bf16"  # eval/<suite>_bf16: a bf16 run's results, never merged with fp32's


def evaluate(
    workdir,
    step=None,
    suite="corl2017",
    tasks=None,
    towns=None,
    weathers=None,
    episodes=None,
    batch_episodes=64,
    gifs=1,
    offline=True,
    fallback=False,
    out_dir=None,
    seed=0,
    faithfulness_frames=0,
    precision="float32",
):
    """Evaluates the checkpoint of `workdir`; returns the results summary.

    seed: draws the routes of suite `random` (the other suites are fixed).
    faithfulness_frames: validation frames for `explain_eval` (0: not run).
    precision: one of PRECISIONS (`with_precision`); 'bfloat16' writes to
    eval/<suite>_bf16 and borrows no fp32 episode.
    """
    config, predictor, params, step = restore.load_model(workdir, step, fallback=fallback)
    predictor = with_precision(predictor, precision)
    bf16 = precision == "bfloat16"
    out_dir_given = out_dir is not None or bf16
    out_dir = Path(out_dir or workdir_lib.eval_dir(workdir, suite + (BF16_SUFFIX if bf16 else "")))
    out_dir.mkdir(parents=True, exist_ok=True)
    spec = predictor.spec
    print(f"Evaluating {workdir} step {step} ({spec.variant}) on suite '{suite}' -> {out_dir}")

    if offline:
        offline_metrics(config, predictor, params, out_dir, workdir)
    if faithfulness_frames:  # without attention: the saliency baselines' pointing game only
        faithfulness_report(config, predictor, params, workdir, faithfulness_frames, out_dir)

    seed = int(seed) if suite == suites.RANDOM else 0
    groups = suites.get_suite(suite, tasks, towns, weathers, episodes)
    saved = workdir_lib.resumable_results(out_dir, step, seed)
    ids = suites.episode_ids(groups)
    previous = _driven_before(workdir, step, suite, ids, saved, borrow=not out_dir_given)
    done = {workdir_lib.episode_id(e) for e in previous}
    todo = [i for i in ids if i not in done]
    policy = closed_loop.model_policy(predictor)
    cruise = trained_cruise_speed(config)
    extra = {
        "step": step,
        "seed": seed,
        "workdir": str(workdir),
        "experiment": config.get("name", spec.variant),
        "device": str(jax.devices()[0].device_kind),
        "precision": precision,
        "cruise_speed": dynamics.CRUISE_KMH if cruise is None else cruise,  # km/h
    }

    def save(new):
        previous[:] = workdir_lib.merge_episodes(previous, new)
        metrics.write_results(previous, out_dir, spec.variant, suite, extra)

    new, timing = drive_episodes(
        policy, params, todo, batch_episodes, seed=seed, on_results=save, cruise_speed=cruise
    )
    episodes_all = workdir_lib.merge_episodes(previous, new)
    timing["inference_images_per_s"] = bare_inference_rate(predictor, params, timing.get("slots") or 1)
    if timing["steady_frames_per_s"]:
        timing["closed_loop_vs_inference"] = timing["steady_frames_per_s"] / timing["inference_images_per_s"]
    # Wall time of every part of this suite driven with this checkpoint (for CPU-hour accounting).
    timing["wall_s_all_parts"] = workdir_lib.driving_wall_s(saved) + timing["wall_s"]
    extra["timing"] = timing
    summary = metrics.write_results(episodes_all, out_dir, spec.variant, suite, extra)
    print((out_dir / "results.md").read_text())
    print(
        f"Drove {len(new)} episodes ({timing['frames']} frames) in {timing['wall_s']:.1f} s: "
        f"{timing['frames_per_s']:.1f} frames/s ({timing['steady_frames_per_s'] or 0:.1f} after "
        f"compilation, slots busy {100 * timing['busy']:.0f}%); "
        f"bare inference {timing['inference_images_per_s']:.1f} images/s"
    )

    pictures = out_dir / workdir_lib.EXPLANATIONS
    write_explanation_pictures(policy, params, spec, groups, pictures, gifs, seed, episodes_all, cruise)
    return summary


def _driven_before(workdir, step, suite, ids, saved, borrow):
    """The results of episodes `ids` that checkpoint `step` drove already: those of `saved`
    (its results.json, to resume) and, with `borrow`, those of the other fixed suites.

    An episode is driven once: the fixed suites share episodes (ablation is a part
    of corl2017), and the same checkpoint drives a shared one the same way.
    """
    previous = saved.get("episodes", [])
    if suite == suites.RANDOM or not borrow:
        return previous
    wanted = set(ids)
    borrowed = [e for e in shared_episodes(workdir, step, suite) if workdir_lib.episode_id(e) in wanted]
    return workdir_lib.merge_episodes(borrowed, previous)


def shared_episodes(workdir, step, suite):
    """Episodes of checkpoint `step` already driven in the other fixed suites of `workdir`."""
    others = [name for name in suites.SUITES if name not in (suite, suites.RANDOM)]
    return workdir_lib.driven_episodes(workdir, step, others)


def evaluate_expert(out_dir, suite="corl2017", tasks=None, towns=None, weathers=None, episodes=None,
                    batch_episodes=64, seed=0):  # fmt: skip
    """The simulator's expert on a suite, the ceiling of any model's table -> out_dir/results.*"""
    seed = int(seed) if suite == suites.RANDOM else 0
    ids = suites.episode_ids(suites.get_suite(suite, tasks, towns, weathers, episodes))
    results, timing = drive_episodes(closed_loop.expert_policy(), None, ids, batch_episodes, seed=seed)
    extra = {
        "seed": seed,
        "experiment": "expert",
        "timing": timing,
        "device": str(jax.devices()[0].device_kind),
    }
    summary = metrics.write_results(results, out_dir, "expert", suite, extra)
    print((Path(out_dir) / "results.md").read_text())
    return summary


def with_precision(predictor, precision):
    """`predictor` whose closed loop runs at `precision` (one of PRECISIONS).

    'float32' is the model as trained. 'bfloat16' runs every convolution on
    oneDNN's bf16 kernels (conv_impl 'onednn_bf16': the frame's activations
    and the weights rounded to bf16, sums in fp32; the RoI pool, the attention
    and the heads stay fp32), the same weights. Where oneDNN has no bf16
    convolutions (an AVX2 CPU, or no oneDNN build) it is a ValueError naming why.
    """
    check_precision(precision)
    if precision == "float32":
        return predictor
    spec = dataclasses.replace(predictor.spec, conv_impl=("onednn_bf16",) * len(backbone.LAYERS))
    return models.Predictor(spec)


def check_precision(precision):
    """A ValueError naming why unless `precision` is one of PRECISIONS and runs on this machine."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    if precision == "bfloat16" and not (status := onednn.bf16_status())[0]:
        raise ValueError(f"precision 'bfloat16' needs oneDNN's bf16 convolutions, not here: {status[1]}")


def trained_cruise_speed(config):
    """The cruise speed (km/h) the checkpoint's config trained with (`data.sim.cruise_speed`), which
    its closed loop drives at; None: the default, 10 km/h (configs from before the field, and
    CARLA's data)."""
    if config.data.get("source", "corl2017") != "sim" or "sim" not in config.data:
        return None
    return config.data.sim.get("cruise_speed")


def drive_episodes(policy, params, ids, batch_episodes, seed=0, on_results=None, chunk=closed_loop.CHUNK,
                   cruise_speed=None):  # fmt: skip
    """Drives episodes `batch_episodes` at a time, continuously batched (all tasks, towns, weathers mixed).

    Episodes whose scenarios have other shapes (NoCrash's traffic levels pad
    their traffic each to its own counts) are driven one shape after another,
    each with its own compiled loop. Returns (results in the order of `ids`
    sorted longest first, timing); on_results(finished results) after each
    chunk in which episodes finished (to save them as the run goes).
    """
    start = time.perf_counter()
    scenarios = [sim_scenarios.with_cruise_speed(suites.episode_scenario(i, seed), cruise_speed) for i in ids]
    # Longest first: the last episodes to start are short, so the slots finish together.
    order = sorted(range(len(ids)), key=lambda i: -int(scenarios[i].timeout_steps))
    ids, scenarios = [ids[i] for i in order], [scenarios[i] for i in order]
    keys = closed_loop.episode_keys(ids, seed) if ids else None
    count = [0]

    def progress(finished):
        count[0] += len(finished)
        if count[0] // batch_episodes > (count[0] - len(finished)) // batch_episodes or count[0] == len(ids):
            wall = time.perf_counter() - start
            print(f"  episodes {count[0]}/{len(ids)} in {wall:.0f} s", flush=True)
        if on_results is not None:
            on_results(finished)

    parts = closed_loop.same_shapes(scenarios)
    results, part_stats = [None] * len(ids), []
    for part in parts:
        part_keys = keys if len(parts) == 1 else keys[np.asarray(part)]
        part_results, stats = closed_loop.drive_continuous(
            policy, params, [ids[i] for i in part], [scenarios[i] for i in part], part_keys,
            slots=batch_episodes, chunk=chunk, on_results=progress,
        )  # fmt: skip
        for i, result in zip(part, part_results, strict=True):
            results[i] = result
        part_stats.append(stats)
    stats = _merged(part_stats)
    wall = time.perf_counter() - start
    return results, {
        **stats,
        "wall_s": wall,
        "frames_per_s": stats["frames"] / wall if stats["frames"] else 0.0,
        # Share of the computed slot-steps that drove an episode (the rest: finished slots waiting).
        "busy": stats["frames"] / stats["slot_frames"] if stats["slot_frames"] else 0.0,
    }


def _merged(part_stats):
    """One closed_loop.drive_continuous stats dict of several drives' (the one, if one)."""
    if len(part_stats) == 1:
        return part_stats[0]
    summed = ("episodes", "frames", "slot_frames", "wall_s")
    total = {name: sum(s[name] for s in part_stats) for name in summed}
    steady = [s for s in part_stats if s["steady_frames_per_s"]]
    steady_s = sum(s["slot_frames"] / s["steady_frames_per_s"] for s in steady)
    return {
        **total,
        "slots": max(s.get("slots", 0) for s in part_stats),
        "chunk": part_stats[0].get("chunk"),
        "parts": len(part_stats),
        "steady_frames_per_s": sum(s["slot_frames"] for s in steady) / steady_s if steady else None,
    }


def _groups_of(ids):
    by_key = {}
    for task, town, weather, index in ids:
        by_key.setdefault((task, town, weather), []).append(index)
    return [suites.Group(t, town, w, tuple(ix)) for (t, town, w), ix in by_key.items()]


def bare_inference_rate(predictor, params, batch, repeats=3):
    """Images/s of the model alone (upsampling included) at the closed loop's batch size."""
    speed = driving_model.explain_speed(predictor.spec, batch)
    fn = jax.jit(lambda p, f, c: predictor.predict(p, f, c, speed=speed)["steer"])
    frames = jnp.zeros((batch, 88, 200, 3), jnp.uint8)
    commands = jnp.full((batch,), 2, jnp.int32)
    fn(params, frames, commands).block_until_ready()
    start = time.perf_counter()
    for _ in range(repeats):
        fn(params, frames, commands).block_until_ready()
    return batch * repeats / (time.perf_counter() - start)


def faithfulness_report(config, predictor, params, workdir, frames, out_dir):
    """The attention's faithfulness on validation frames -> out_dir/explanations/faithfulness.*"""
    try:
        return explain_eval.evaluate_workdir(
            config, predictor, params, workdir, frames, out_dir=Path(out_dir) / workdir_lib.EXPLANATIONS
        )
    except (ValueError, FileNotFoundError, OSError) as e:
        print(f"Faithfulness skipped: the validation data is not available here ({e})")
        return None


def offline_metrics(config, predictor, params, out_dir, workdir):
    """Loss and mean absolute steering error per command on the validation split -> offline.json."""
    try:
        if config.data.get("source", "corl2017") == "corl2017" and not config.data.corl2017_dir:
            raise ValueError("config.data.corl2017_dir is empty")
        datasets = input_pipeline.create_datasets(config, folders=data_sources.folders(config, workdir))
    except (ValueError, FileNotFoundError, OSError) as e:
        print(f"Offline metrics skipped: the training data is not available here ({e})")
        return None
    if datasets.validation is None:
        print("Offline metrics skipped: the dataset has no validation split")
        return None
    eval_fn = offline_lib.make_eval_fn(predictor)
    result = offline_lib.evaluate_offline(eval_fn, params, datasets.validation())
    (Path(out_dir) / "offline.json").write_text(json.dumps(result, indent=1))
    print("Offline validation:", {k: round(v, 4) if isinstance(v, float) else v for k, v in result.items()})
    return result


def example_episodes(episodes, per_outcome=1):
    """Per task, up to `per_outcome` successes and failures of the results, shortest first.

    Returns [(outcome, (task, town, weather, index))] with outcome 'success' or 'failure'.
    """
    picked, count = [], {}
    for e in sorted(episodes, key=lambda e: (e["steps"], e["task"], e["town"], e["weather"], e["index"])):
        outcome = "success" if e["success"] else "failure"
        key = (e["task"], outcome)
        if count.get(key, 0) < per_outcome:
            count[key] = count.get(key, 0) + 1
            picked.append((outcome, workdir_lib.episode_id(e)))
    return sorted(picked, key=lambda p: (p[1][0], p[0]))


def _record(policy, params, ids, seed, cruise_speed=None):
    scenarios, ids = closed_loop.build_scenarios(_groups_of(ids), seed, cruise_speed)
    keys = closed_loop.episode_keys(ids, seed)
    _, records, _ = closed_loop.drive(policy, params, scenarios, keys, record=True)
    return ids, records


def write_explanation_pictures(policy, params, spec, groups, out_dir, gifs=1, seed=0, episodes=(),
                               cruise_speed=None):  # fmt: skip
    """Figure-5 grid of frames of the suite's first episode; per task, GIF + attention NPZ of
    `gifs` successes and `gifs` failures among the `episodes` results (the suite's first episode
    when there are none), and index.html, the episode viewer of those drives (viewer.py).
    A model without attention gets the viewer only (frames and steer, no boxes)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    attention = spec.variant != "no_attention"
    examples = example_episodes(episodes, gifs) if gifs else []
    if attention:
        first = examples[0][1] if examples else suites.episode_ids(groups)[0]
        _, records = _record(policy, params, [first], seed, cruise_speed)
        # Figure 5: four moments of the episode, each under all four commands.
        t_idx = np.linspace(0, len(records["frame"]) - 1, 4).astype(int)
        explain.write_explanations(
            models.Predictor(spec), params, records["frame"][t_idx, 0], out_dir, "figure5"
        )
    results = {workdir_lib.episode_id(e): e for e in episodes}
    recorded = []
    for outcome, episode in examples:
        ids, records = _record(policy, params, [episode], seed, cruise_speed)
        task, town, weather, index = ids[0]
        steps = int((~records["done"][:, 0]).sum())
        name = f"{task}_{outcome}_{town}_w{weather}_{index}"
        drive = {key: values[:steps, 0] for key, values in records.items() if values is not None}
        recorded.append(
            viewer.Episode(
                name=name,
                frames=drive["frame"],
                attention=drive.get("attention"),
                command=drive["command"],
                steer=drive["steer"],
                expert_steer=drive["expert_steer"],
                result=results[episode],
            )
        )
        if not attention:
            continue
        explain.episode_gif(
            out_dir / f"{name}.gif",
            records["frame"][:steps:2, 0],
            records["attention"][:steps:2, 0],
            records["command"][:steps:2, 0],
            records["steer"][:steps:2, 0],
            spec.boxes_image,
            spec.image_hw,
        )
        np.savez_compressed(
            out_dir / f"{name}_attention.npz",
            attention=records["attention"][:steps, 0],
            command=records["command"][:steps, 0],
            steer=records["steer"][:steps, 0],
            head_names=np.asarray(commands_lib.HEAD_NAMES),
        )
    title = f"Recorded episodes ({spec.variant})"
    viewer.write_viewer(out_dir, recorded, spec.boxes_image, spec.image_hw, title)
    print(f"Explanations in {out_dir} (episode viewer: {out_dir / 'index.html'})")


def define_flags():
    """The flags of a closed-loop evaluation, shared by `make eval` and `make sweep`."""
    flags.DEFINE_string("suite", "corl2017", "Closed-loop benchmark suite.")
    flags.DEFINE_list("tasks", [], "Only these tasks (straight, one_turn, navigation, navigation_dynamic).")
    flags.DEFINE_list("towns", [], "Only these towns (town1, town2).")
    flags.DEFINE_list("weathers", [], "Only these CARLA weather numbers (1, 3, 6, 8, 4, 14).")
    flags.DEFINE_integer("episodes", None, "At most this many start/goal pairs per task, town and weather.")
    flags.DEFINE_integer("seed", 0, "Draws the routes of --suite=random (the other suites are fixed).")
    flags.DEFINE_integer("faithfulness", 256, "Validation frames of the faithfulness report (0: none).")
    flags.DEFINE_enum(
        "precision", "float32", list(PRECISIONS),
        "bfloat16: the convolutions on oneDNN's bf16 kernels (results in eval/<suite>_bf16).",
    )  # fmt: skip


def flag_kwargs():
    """evaluate()'s suite arguments from the flags of `define_flags`, checked before any work:
    an unknown suite, task, town or weather is an error now."""
    f = flags.FLAGS
    try:
        weathers = [int(w) for w in f.weathers]
    except ValueError:
        raise app.UsageError(f"--weathers={','.join(f.weathers)}: expected CARLA numbers, e.g. 1,3") from None
    suites.get_suite(f.suite, f.tasks, f.towns, weathers, f.episodes)
    try:
        check_precision(f.precision)
    except ValueError as e:
        raise app.UsageError(f"--precision={f.precision}: {e}") from None
    return {"suite": f.suite, "tasks": f.tasks, "towns": f.towns, "weathers": weathers,
            "episodes": f.episodes, "seed": f.seed, "faithfulness_frames": f.faithfulness,
            "precision": f.precision}  # fmt: skip
