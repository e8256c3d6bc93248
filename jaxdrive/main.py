"""Command line: flags -> `train_and_evaluate(config, workdir)` or the evaluation.

  python -m jaxdrive.main --mode=train --config=experiments/paper.py[:arg] --workdir=DIR \
      [--config.batch_size=32 ...]
  python -m jaxdrive.main --mode=eval --workdir=DIR [--checkpoint=STEP] [--suite=corl2017]
"""

import functools
import sys

import jax
from absl import app, flags, logging

from jaxdrive import configs, errors, runtime
from jaxdrive import workdir as workdir_lib
from jaxdrive.evaluation import evaluate

FLAGS = flags.FLAGS
flags.DEFINE_enum("mode", "train", ["train", "eval"], "What to run.")
flags.DEFINE_string("workdir", None, "Directory for checkpoints and results.", required=True)
flags.DEFINE_string(
    "config", None, "Experiment config file and its argument, experiments/NAME.py[:arg]; "
    "--config.FIELD=VALUE sets a field of it."
)  # fmt: skip
flags.DEFINE_integer("checkpoint", None, "Step to evaluate (default: the latest).")
evaluate.define_flags()
flags.DEFINE_integer("batch_episodes", 64, "Eval: episodes driven together in one batch.")
flags.DEFINE_integer("gifs", 1, "Eval: GIFs (with attention) of this many successes and failures per task.")
flags.DEFINE_bool(
    "expert", False, "Eval: drive the simulator's expert instead (WORKDIR/eval/<suite>_expert)."
)
flags.DEFINE_bool(
    "fallback", False, "Eval: use the newest checkpoint that restores if the latest is damaged."
)


def _experiment_config(overrides):
    """--config with the --config.FIELD=VALUE overrides; a bad override is one line naming its flag."""
    if FLAGS.config is None:
        raise app.UsageError("--config=experiments/NAME.py is required for training")
    for key, value in overrides.items():
        if value is None:
            raise app.UsageError(f"flag --config.{key}: expected --config.{key}=VALUE")
    try:
        return configs.load(FLAGS.config, overrides)
    except configs.OverrideError as e:
        raise app.UsageError(f"flag --config.{e.key}={overrides[e.key]}: {e}") from None


def main(argv, config_overrides=None):
    if len(argv) > 1:
        raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
    # absl's default INFO level drowns the progress bar in orbax's messages;
    # --verbosity=0 brings them back.
    if not FLAGS["verbosity"].present:
        logging.set_verbosity(logging.WARNING)
    from jaxdrive import parallel

    # What the user named is checked before any work: a missing config file, an
    # unknown or mistyped config field, an unknown suite, task, town or weather.
    if FLAGS.mode == "train":
        config = _experiment_config(config_overrides or {})
    else:
        suite = evaluate.flag_kwargs()
    parallel.initialize_distributed()  # a no-op unless the environment describes a cluster
    print(f"JAX devices: {jax.devices()}", flush=True)
    if jax.default_backend() == "cpu" and (hint := runtime.huge_pages_hint()):
        print(hint, flush=True)
    if FLAGS.mode == "train":
        from jaxdrive import train

        train.train_and_evaluate(config, FLAGS.workdir)
    elif FLAGS.expert:
        out_dir = workdir_lib.eval_dir(FLAGS.workdir, f"{suite['suite']}_expert")
        if suite["precision"] != "float32":
            raise app.UsageError("--precision: the expert has no network to run in bfloat16")
        expert = {k: v for k, v in suite.items() if k not in ("faithfulness_frames", "precision")}
        evaluate.evaluate_expert(out_dir, batch_episodes=FLAGS.batch_episodes, **expert)
    else:
        evaluate.evaluate(
            FLAGS.workdir,
            step=FLAGS.checkpoint,
            batch_episodes=FLAGS.batch_episodes,
            gifs=FLAGS.gifs,
            fallback=FLAGS.fallback,
            **suite,
        )


if __name__ == "__main__":
    # --config.FIELD=VALUE are not absl flags: the config loader reads them, against the config's fields.
    sys.argv, overrides = configs.split_overrides(sys.argv)
    errors.run(functools.partial(main, config_overrides=overrides))
