"""A trained model from a work directory alone: the config travels with the weights."""

import jax

from jaxdrive import checkpoint as ckpt
from jaxdrive import models
from jaxdrive.train_state import create_train_state


def load_model(workdir, step=None, fallback=False):
    """(config, predictor, params, step) from the checkpoint at `step` (default: the latest).

    A damaged checkpoint is a DamagedCheckpointError naming its step and file
    (and, for the latest, offering the fallback); with `fallback=True` (and no
    explicit step) the newest checkpoint that restores is used instead.
    """
    mngr = ckpt.manager(workdir, read_only=True)
    if fallback and step is None:
        errors = []
        for candidate in sorted(mngr.all_steps(), reverse=True):
            try:
                return _load(mngr, workdir, candidate)
            except ckpt.CheckpointError as e:
                errors.append(str(e))
                print(f"Skipping: {e}")
        raise ckpt.CheckpointError(f"no checkpoint in {ckpt.checkpoint_dir(workdir)} restores: {errors}")
    try:
        return _load(mngr, workdir, step)
    except ckpt.DamagedCheckpointError as e:
        if step is not None:
            raise
        hint = "make eval ARGS=--fallback evaluates the newest checkpoint that restores"
        raise ckpt.DamagedCheckpointError(f"{e}; {hint}", e.step, e.path) from e


def _load(mngr, workdir, step):
    config, step = ckpt.restore_config(mngr, step)
    try:
        models.spec_from_config(config.model)
    except (ValueError, AttributeError, KeyError) as e:
        raise ckpt.CheckpointError(
            f"{ckpt.checkpoint_dir(workdir)}/{step}: its saved config does not describe a model "
            f"this version can build ({e})"
        ) from e
    # The optimiser's structure (a schedule adds a step count) is rebuilt from the config too.
    total = max(int(config.get("num_train_steps", 1)), int(config.get("warmup_steps", 0)) + 1)
    target = jax.eval_shape(lambda key: create_train_state(config, key, total), jax.random.PRNGKey(0))
    state, _, step = ckpt.restore(mngr, target, step)
    return config, state.predictor, state.params, step
