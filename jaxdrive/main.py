"""Command line: flags -> `train_and_evaluate(config, workdir)` or the evaluation.

  python -m jaxdrive.main --mode=train --config=experiments/paper.py --workdir=DIR \
      [--config.batch_size=32 ...]
  python -m jaxdrive.main --mode=eval --workdir=DIR [--checkpoint=STEP] [--suite=corl2017]
"""

from pathlib import Path

import jax
from absl import app, flags, logging
from ml_collections import config_flags

from jaxdrive import errors, runtime

FLAGS = flags.FLAGS
flags.DEFINE_enum("mode", "train", ["train", "eval"], "What to run.")
flags.DEFINE_string("workdir", None, "Directory for checkpoints and results.", required=True)
flags.DEFINE_integer("checkpoint", None, "Step to evaluate (default: the latest).")
flags.DEFINE_string("suite", "corl2017", "Closed-loop benchmark suite for --mode=eval.")
flags.DEFINE_list("tasks", [], "Eval: only these tasks (straight, one_turn, navigation, navigation_dynamic).")
flags.DEFINE_list("towns", [], "Eval: only these towns (town1, town2).")
flags.DEFINE_list("weathers", [], "Eval: only these CARLA weather numbers (1, 3, 6, 8, 4, 14).")
flags.DEFINE_integer("episodes", None, "Eval: at most this many start/goal pairs per task, town and weather.")
flags.DEFINE_integer("batch_episodes", 64, "Eval: episodes driven together in one batch.")
flags.DEFINE_integer("seed", 0, "Eval: draws the routes of --suite=random (other suites are fixed).")
flags.DEFINE_integer("gifs", 1, "Eval: GIFs (with attention) of this many successes and failures per task.")
flags.DEFINE_bool(
    "expert", False, "Eval: drive the simulator's expert instead (WORKDIR/eval/<suite>_expert)."
)
flags.DEFINE_integer(
    "faithfulness", 256, "Eval: validation frames for the attention's faithfulness report (0: none)."
)
flags.DEFINE_bool(
    "fallback", False, "Eval: use the newest checkpoint that restores if the latest is damaged."
)
config_flags.DEFINE_config_file(
    "config", None, "Experiment config file (experiments/*.py).", lock_config=True
)


def _experiment_config():
    """FLAGS.config, with a missing file named as such (config_flags would fail later, obscurely)."""
    filename = config_flags.get_config_filename(FLAGS["config"])
    if filename is None:
        raise app.UsageError("--config=experiments/NAME.py is required for training")
    path = Path(filename.split(":", 1)[0])
    if not path.is_file():
        known = sorted(p.name for p in path.parent.glob("*.py") if p.name != "__init__.py")
        raise errors.ConfigError(
            f"unknown experiment config {str(path)!r}: no such file"
            + (f"; {path.parent}/ has {known}" if known else "")
        )
    return FLAGS.config


def _weather_numbers(values):
    try:
        return [int(w) for w in values]
    except ValueError:
        raise app.UsageError(f"--weathers={','.join(values)}: expected CARLA numbers, e.g. 1,3") from None


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
    # absl's default INFO level drowns the progress bar in orbax's messages;
    # --verbosity=0 brings them back.
    if not FLAGS["verbosity"].present:
        logging.set_verbosity(logging.WARNING)
    from jaxdrive import parallel
    from jaxdrive.evaluation import suites

    # What the user named is checked before any work: a missing config file,
    # an unknown suite, task, town or weather.
    if FLAGS.mode == "train":
        config = _experiment_config()
    else:
        weathers = _weather_numbers(FLAGS.weathers)
        suites.get_suite(FLAGS.suite, FLAGS.tasks, FLAGS.towns, weathers, FLAGS.episodes)
    parallel.initialize_distributed()  # a no-op unless the environment describes a cluster
    print(f"JAX devices: {jax.devices()}", flush=True)
    if jax.default_backend() == "cpu" and (hint := runtime.huge_pages_hint()):
        print(hint, flush=True)
    if FLAGS.mode == "train":
        from jaxdrive import train

        train.train_and_evaluate(config, FLAGS.workdir)
    else:
        from jaxdrive.evaluation import evaluate

        if FLAGS.expert:
            out_dir = f"{FLAGS.workdir}/eval/{FLAGS.suite}_expert"
            evaluate.evaluate_expert(
                out_dir, FLAGS.suite, FLAGS.tasks, FLAGS.towns, weathers, FLAGS.episodes,
                FLAGS.batch_episodes, FLAGS.seed,
            )  # fmt: skip
            return
        evaluate.evaluate(
            FLAGS.workdir,
            step=FLAGS.checkpoint,
            suite=FLAGS.suite,
            tasks=FLAGS.tasks,
            towns=FLAGS.towns,
            weathers=weathers,
            episodes=FLAGS.episodes,
            batch_episodes=FLAGS.batch_episodes,
            gifs=FLAGS.gifs,
            fallback=FLAGS.fallback,
            faithfulness_frames=FLAGS.faithfulness,
            seed=FLAGS.seed,
        )


if __name__ == "__main__":
    errors.run(main)
