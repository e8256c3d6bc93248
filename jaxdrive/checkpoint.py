"""Checkpoints that rebuild themselves: the one module that talks to orbax.

Each step directory holds three items:
  state:  {'step', 'params', 'opt_state'} (orbax StandardSave)
  config: the experiment config as JSON, so evaluation needs only a path
  data:   the input iterator's position as JSON, so a resumed run continues
          the exact example order
Orbax writes each step to a temporary directory and renames it when complete,
so a kill mid-save leaves the previous checkpoint intact.
"""

from pathlib import Path

import jax
import ml_collections
import orbax.checkpoint as ocp

from jaxdrive import errors

CHECKPOINT_DIR = "checkpoints"


class CheckpointError(errors.JaxdriveError, RuntimeError):
    """A missing, damaged or incompatible checkpoint; the message names the path."""


def checkpoint_dir(workdir):
    return Path(workdir).absolute() / CHECKPOINT_DIR


def manager(workdir, max_to_keep=3, read_only=False):
    directory = checkpoint_dir(workdir)
    if read_only and not directory.is_dir():
        raise CheckpointError(
            f"no checkpoints in {directory}: train first (make train WORKDIR={workdir}) "
            "or point WORKDIR/CHECKPOINT at a training work directory"
        )
    options = ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep,
        create=not read_only,
        read_only=read_only,
        enable_async_checkpointing=False,
    )
    return ocp.CheckpointManager(directory, options=options)


def save(mngr, step, state, config, data_state):
    mngr.save(
        step,
        args=ocp.args.Composite(
            state=ocp.args.StandardSave(state),
            config=ocp.args.JsonSave(config.to_dict()),
            data=ocp.args.JsonSave(data_state),
        ),
        force=True,
    )
    mngr.wait_until_finished()


def _resolve_step(mngr, step):
    steps = mngr.all_steps()
    if not steps:
        raise CheckpointError(f"no checkpoints in {mngr.directory}")
    if step is None:
        return max(steps)
    if step not in steps:
        raise CheckpointError(f"{mngr.directory}: no checkpoint at step {step}; found {sorted(steps)}")
    return step


def restore_config(mngr, step=None):
    """The experiment config saved with a checkpoint, as a locked ConfigDict."""
    step = _resolve_step(mngr, step)
    try:
        restored = mngr.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))
    except Exception as e:  # orbax raises many types for damaged directories
        raise CheckpointError(f"{mngr.directory}/{step}: config unreadable ({e})") from e
    config = ml_collections.ConfigDict(_tuples(restored["config"]))
    config.lock()
    return config, step


def _tuples(tree):
    """JSON turns tuples into lists; config tuples (sizes, box types) are tuples again."""
    if isinstance(tree, dict):
        return {k: _tuples(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return tuple(_tuples(v) for v in tree)
    return tree


def restore(mngr, abstract_state, step=None):
    """(state, data_state, step) restored into the structure of `abstract_state`."""
    step = _resolve_step(mngr, step)
    # Leaves without a sharding (e.g. from jax.eval_shape) go to this process's first
    # device, whatever devices wrote the checkpoint.
    local = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    target = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None) or local),
        abstract_state,
    )
    try:
        restored = mngr.restore(
            step,
            args=ocp.args.Composite(state=ocp.args.StandardRestore(target), data=ocp.args.JsonRestore()),
        )
    except Exception as e:
        raise CheckpointError(
            f"{mngr.directory}/{step}: cannot restore into this model ({type(e).__name__}: {e}); "
            "is it a checkpoint of another model variant or a damaged directory?"
        ) from e
    return restored["state"], restored["data"], step
