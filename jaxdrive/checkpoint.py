"""Checkpoints that rebuild themselves: the one module that talks to orbax.

Each step directory holds three items:
  state:  {'step', 'params', 'opt_state'} (orbax StandardSave)
  config: the experiment config as JSON, so evaluation needs only a path
  data:   the input iterator's position as JSON, so a resumed run continues
          the exact example order
Orbax writes each step to a temporary directory and renames it when complete,
so a kill mid-save leaves the previous checkpoint intact.
"""

import json
import os
import re
import sys
from pathlib import Path

import jax
import ml_collections
import orbax.checkpoint as ocp
import tensorstore as ts

from jaxdrive import errors

CHECKPOINT_DIR = "checkpoints"


class CheckpointError(errors.JaxdriveError, RuntimeError):
    """A missing, damaged or incompatible checkpoint; the message names the path."""


class DamagedCheckpointError(CheckpointError):
    """A checkpoint with a file that cannot be read (truncated, corrupted, missing).

    `step` is the checkpoint's step and `path` the damaged file (or, where orbax
    does not say which, the step's directory).
    """

    def __init__(self, message, step, path):
        super().__init__(message)
        self.step, self.path = step, path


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
    _quiet_failed_restore_leftovers()
    try:
        restored = mngr.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))
    except Exception as e:  # orbax raises many types for damaged directories
        raise _damaged(mngr, step, e) from e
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
    _quiet_failed_restore_leftovers()
    try:
        restored = mngr.restore(
            step,
            args=ocp.args.Composite(state=ocp.args.StandardRestore(target), data=ocp.args.JsonRestore()),
        )
    except Exception as e:
        if _read_error(e) is not None or _unreadable_json(Path(mngr.directory) / str(step)):
            raise _damaged(mngr, step, e) from e
        raise CheckpointError(
            f"{mngr.directory}/{step}: cannot restore into this model ({type(e).__name__}: "
            f"{_first_line(e)}); is it a checkpoint of another model variant?"
        ) from e
    return restored["state"], restored["data"], step


def _quiet_failed_restore_leftovers():
    """Drops the unraisable exceptions that a failed restore leaves behind.

    A failed orbax restore leaves its other array reads unfinished: when a
    TensorStore read still in flight finishes, its callback finds orbax's event
    loop closed ('Event loop is closed'), and each abandoned read coroutine of
    orbax, collected, raises its own copy of the read error with TensorStore's
    whole spec in it. Python prints each as a traceback around the restore's
    one-line error. Only those go; the hook is set before a restore, as the
    first may come before its error.
    """
    previous = sys.unraisablehook
    if getattr(previous, "drops_failed_restore_leftovers", False):
        return

    def hook(unraisable):
        error, code = unraisable.exc_value, getattr(unraisable.object, "cr_code", None)
        closed_loop = isinstance(error, RuntimeError) and str(error) == "Event loop is closed"
        orbax_read = code is not None and f"{os.sep}orbax{os.sep}" in code.co_filename
        if not (closed_loop or orbax_read):
            previous(unraisable)

    hook.drops_failed_restore_leftovers = True
    sys.unraisablehook = hook


# TensorStore's read error names the array (an OCDBT key) and the database, not the file.
_OCDBT_READ = re.compile(
    r'Error reading "(?P<key>[^"]+)" in OCDBT database at local file "(?P<db>[^"]+)": (?P<why>.*)'
)


def _causes(error):
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        yield error
        error = error.__cause__ or error.__context__


def _read_error(error):
    """The OCDBT read failure in `error`'s chain of causes, as a regex match, or None."""
    for cause in _causes(error):
        match = _OCDBT_READ.search(str(cause))
        if match:
            return match
    return None


def _first_line(error):
    text = str(error).split("See full TensorStore details")[0].strip()
    return text.splitlines()[0][:300] if text else type(error).__name__


def _damaged(mngr, step, error):
    """The DamagedCheckpointError of a failed restore at `step`: names the file."""
    step_dir = Path(mngr.directory) / str(step)
    read = _read_error(error)
    if read is not None:
        path = _ocdbt_value_file(read["db"], read["key"]) or Path(read["db"])
        why = read["why"].splitlines()[0][:200]
        detail = f"array {read['key'].rsplit('/', 1)[0]} cannot be read ({why})"
    else:
        path = _unreadable_json(step_dir) or step_dir
        detail = f"cannot be read ({_first_line(error)})"
    return DamagedCheckpointError(f"checkpoint at step {step} is damaged: {path}: {detail}", step, path)


def _unreadable_json(step_dir):
    """The JSON file of the config or data item of `step_dir` that does not parse, or None."""
    for item in ("config", "data"):
        path = step_dir / item / "metadata"
        try:
            json.loads(path.read_text())
        except (OSError, ValueError):
            return path
    return None


def _ocdbt_value_file(db, key):
    """The data file holding `key` in the OCDBT database at directory `db`, or None.

    Walks the database's B-tree (TensorStore's own dump of it) to the entry of
    `key`, whose indirect value reads 'value:<base>:<file>:<offset>:<length>'.
    """
    wanted = key.encode()
    try:
        store = ts.KvStore.open({"driver": "file", "path": str(db).rstrip("/") + "/"}).result()
        nodes = [ts.ocdbt.dump(store).result()["versions"][-1]["root"]["location"]]
        while nodes:
            for entry in ts.ocdbt.dump(store, nodes.pop()).result().get("entries", []):
                value = entry.get("indirect_value", "")
                if entry.get("key") == wanted and value.startswith("value:"):
                    _, base, name, _, _ = value.rsplit(":", 4)
                    return Path(db) / base / name
                nodes += [v for v in entry.values() if isinstance(v, str) and v.startswith("btreenode::")]
    except Exception:  # an unreadable tree: the caller names the database instead
        return None
    return None
