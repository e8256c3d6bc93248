"""Training: `train_and_evaluate(config, workdir)` and a pure, jitted `train_step`.

Recipe: data -> model and optimiser -> restore the latest checkpoint if any ->
loop (step, log, evaluate, checkpoint) -> final checkpoint. A run killed at any
point and restarted with the same command continues where its last
checkpoint left off, with the same data order and randomness.
"""

import functools
import json
import signal
import time
from pathlib import Path

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax
from absl import logging
from tqdm import tqdm

from jaxdrive import checkpoint as ckpt
from jaxdrive import commands as commands_lib
from jaxdrive import input_pipeline, models, parallel
from jaxdrive.data import sources
from jaxdrive.models import preprocess


@flax.struct.dataclass
class TrainState:
    """step: int32 []; params: model pytree (float32); opt_state: optax Adam state."""

    step: jax.Array
    params: dict
    opt_state: optax.OptState


# With skip_nonfinite_batches, more non-finite batches than this in a row stop the run.
MAX_CONSECUTIVE_SKIPS = 20


class NonFiniteError(FloatingPointError):
    """A NaN or Inf loss or gradient; the message names the step and the batch's files."""


def create_optimizer(config):
    return optax.adam(config.learning_rate)


def create_train_state(config, key):
    """(apply_fn, tx, state) for an experiment config."""
    apply_fn, params = models.create(config, key)
    tx = create_optimizer(config)
    state = TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=tx.init(params))
    return apply_fn, tx, state


def batch_to_model_inputs(config, batch, key=None):
    """Device side of the input pipeline: (augment), upsample to the model's input size."""
    frames = batch["frames"]
    if key is not None and config.data.augment:
        from jaxdrive import augment

        frames = augment.augment(key, frames)
    images = preprocess.frames_to_images(frames, tuple(config.model.image_hw))
    return images, batch["command"]


def steer_loss(outputs, steer):
    """MSE between the selected head's steer and the expert's: scalar."""
    return jnp.mean((outputs["steer"] - steer) ** 2)


def train_step(apply_raw, tx, config, state, batch, key):
    """One Adam step on MSE through the command's head. Returns (state, metrics).

    A non-finite loss or gradient leaves the state unchanged (metrics['finite']
    is False) so the caller can stop or skip with the last good parameters.
    """
    step_key = jax.random.fold_in(key, state.step)
    images, commands = batch_to_model_inputs(config, batch, step_key)

    def loss_fn(params):
        outputs = apply_raw(params, images, commands)
        return steer_loss(outputs, batch["steer"]), outputs

    (loss, outputs), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    grad_norm = optax.tree.norm(grads)
    finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    new = TrainState(step=state.step + 1, params=params, opt_state=opt_state)
    new = jax.tree.map(lambda a, b: jnp.where(finite, a, b), new, state)
    metrics = {
        "loss": loss,
        "grad_norm": grad_norm,
        "finite": finite,
        "mae": jnp.mean(jnp.abs(outputs["steer"] - batch["steer"])),
    }
    return new, metrics


def eval_step(apply_raw, config, params, batch):
    """Per-sample squared and absolute steering errors, and head indices: [B] each."""
    images, commands = batch_to_model_inputs(config, batch)
    err = apply_raw(params, images, commands)["steer"] - batch["steer"]
    return {"se": err**2, "ae": jnp.abs(err), "head": commands_lib.command_to_head(commands)}


def evaluate_offline(eval_fn, params, batches, max_batches=-1):
    """Loss (MSE) and mean absolute steering error, per command head and overall."""
    se, ae, head = [], [], []
    for i, batch in enumerate(batches):
        if 0 <= max_batches <= i:
            break
        out = jax.device_get(eval_fn(params, _device_batch(batch)))
        se.append(out["se"]), ae.append(out["ae"]), head.append(out["head"])
    if not se:
        return {}
    se, ae, head = map(np.concatenate, (se, ae, head))
    result = {"loss": float(se.mean()), "mae": float(ae.mean()), "frames": int(se.size)}
    for h, name in enumerate(commands_lib.HEAD_NAMES):
        sel = head == h
        if sel.any():
            result[f"loss_{name}"] = float(se[sel].mean())
            result[f"mae_{name}"] = float(ae[sel].mean())
            result[f"frames_{name}"] = int(sel.sum())
    return result


def _device_batch(batch):
    return {k: batch[k] for k in ("frames", "steer", "command")}


def num_train_steps(config, steps_per_epoch):
    if config.num_train_steps > 0:
        return int(config.num_train_steps)
    return int(config.num_epochs * steps_per_epoch)


class _Preemption:
    """SIGTERM (what schedulers send) asks the loop to checkpoint and stop."""

    def __init__(self):
        self.requested = False
        self._previous = None

    def __enter__(self):
        try:
            self._previous = signal.signal(signal.SIGTERM, self._handle)
        except ValueError:  # not the main thread
            self._previous = None
        return self

    def _handle(self, signum, frame):
        del signum, frame
        self.requested = True

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGTERM, self._previous)


def _write_bad_batch(workdir, step, batch):
    path = Path(workdir) / f"nonfinite_batch_step{step}.npz"
    # 'file' is savez's own argument name: the source file names go in as 'source_file'.
    arrays = {("source_file" if k == "file" else k): np.asarray(v) for k, v in batch.items()}
    np.savez_compressed(path, **arrays)
    return path


def train_and_evaluate(config, workdir):
    """Trains the experiment `config` in `workdir`; returns the final TrainState.

    Writes checkpoints (with the config and the data position) under
    workdir/checkpoints, metrics to workdir/metrics.jsonl and TensorBoard
    events to workdir/tensorboard.
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    main_process = parallel.is_main_process()
    mesh = parallel.data_mesh()
    parallel.per_device_batch(config.batch_size, mesh)  # a clear error when it does not divide
    config, datasets = create_process_datasets(config, mesh, workdir)
    total_steps = num_train_steps(config, datasets.steps_per_epoch)

    key = jax.random.PRNGKey(config.seed)
    init_key, step_key = jax.random.split(key)
    apply_fn = models.make_apply_fn(models.spec_from_config(config.model))
    tx = create_optimizer(config)

    def init_state(k):
        return create_train_state(config, k)[2]

    shardings = parallel.state_shardings(
        jax.eval_shape(init_state, init_key), mesh, config.get("shard_optimizer_state", False)
    )
    # Initialised under jit straight into its shardings: the same on every process.
    state = jax.jit(init_state, out_shardings=shardings)(init_key)
    mngr = ckpt.manager(workdir, config.max_checkpoints_to_keep)
    if mngr.latest_step() is not None:
        state, data_state, restored_step = ckpt.restore(mngr, state)
        datasets.train.set_state(data_state)
        if main_process:
            tqdm.write(f"Resumed from {ckpt.checkpoint_dir(workdir)} at step {restored_step}")

    p_train_step = jax.jit(
        functools.partial(train_step, apply_fn.raw, tx, config),
        in_shardings=(shardings, parallel.batch_sharding(mesh), parallel.replicated(mesh)),
        out_shardings=(shardings, parallel.replicated(mesh)),
        donate_argnums=(0,),
    )
    p_eval_step = jax.jit(functools.partial(eval_step, apply_fn.raw, config))
    log = MetricsLog(workdir, enabled=main_process)

    def save(step):
        ckpt.save(mngr, step, state, config, datasets.train.get_state())

    step = int(state.step)
    skipped = consecutive = 0
    bar = tqdm(
        total=total_steps,
        initial=step,
        desc="train",
        unit="step",
        dynamic_ncols=True,
        disable=not main_process,
    )
    window, window_start = [], time.perf_counter()
    try:
        with _Preemption() as preemption:
            while step < total_steps:
                batch = next(datasets.train)
                device_batch = parallel.shard_batch(_device_batch(batch), mesh)
                state, metrics = p_train_step(state, device_batch, step_key)
                metrics = jax.device_get(metrics)
                if not metrics["finite"]:
                    # The step left the state as it was: checkpoint it before stopping.
                    skipped += 1
                    consecutive += 1
                    _on_nonfinite(config, workdir, step, batch, metrics, consecutive, save)
                    continue
                consecutive = 0
                step += 1
                bar.update(1)
                window.append(float(metrics["loss"]))
                if step % config.log_every_steps == 0 or step == total_steps:
                    rate = len(window) / max(time.perf_counter() - window_start, 1e-9)
                    values = {
                        "loss": float(np.mean(window)),
                        "grad_norm": float(metrics["grad_norm"]),
                        "steps_per_s": rate,
                        "images_per_s": rate * config.batch_size,
                        "skipped_batches": skipped,
                    }
                    log.write("train", step, values)
                    bar.set_postfix(loss=f"{values['loss']:.4f}", img_s=f"{values['images_per_s']:.1f}")
                    window, window_start = [], time.perf_counter()
                last = step == total_steps
                if datasets.validation is not None and (step % config.eval_every_steps == 0 or last):
                    values = evaluate_offline(
                        p_eval_step, state.params, datasets.validation(), config.eval_batches
                    )
                    log.write("validation", step, values)
                if step % config.checkpoint_every_steps == 0 or last or preemption.requested:
                    save(step)
                if preemption.requested:
                    logging.warning("SIGTERM: checkpointed step %d, stopping", step)
                    break
    finally:
        bar.close()
        log.close()
    return state


def _on_nonfinite(config, workdir, step, batch, metrics, consecutive, save):
    """Stops (raising NonFiniteError) or lets the loop skip a batch with a NaN/Inf loss."""
    path = _write_bad_batch(workdir, step, batch)
    files = sorted(set(np.asarray(batch["file"]).tolist()))
    if not config.get("skip_nonfinite_batches", False):
        save(step)
        raise NonFiniteError(
            f"step {step}: non-finite loss {metrics['loss']} or gradient norm "
            f"{metrics['grad_norm']} on a batch from {files}; parameters of the last "
            f"good step are checkpointed in {ckpt.checkpoint_dir(workdir)}, the batch "
            f"is saved to {path}. Set skip_nonfinite_batches=True to skip such batches."
        )
    if consecutive > MAX_CONSECUTIVE_SKIPS:
        save(step)
        raise NonFiniteError(
            f"step {step}: {consecutive} non-finite batches in a row (last from {files}); "
            "the parameters are not recovering, training stopped"
        )
    logging.warning("step %d: skipped a non-finite batch from %s (saved to %s)", step, files, path)


class MetricsLog:
    """Metrics to workdir/metrics.jsonl (one JSON object a line) and TensorBoard events."""

    def __init__(self, workdir, enabled=True):
        self.enabled = enabled
        if enabled:
            from tensorboardX import SummaryWriter

            self.writer = SummaryWriter(str(Path(workdir) / "tensorboard"))
            self.file = open(Path(workdir) / "metrics.jsonl", "a")

    def write(self, kind, step, values):
        if not self.enabled:
            return
        for k, v in values.items():
            self.writer.add_scalar(f"{kind}/{k}", v, step)
        self.file.write(json.dumps({"kind": kind, "step": step, **values}) + "\n")
        self.file.flush()

    def close(self):
        if self.enabled:
            self.writer.close()
            self.file.close()


def create_process_datasets(config, mesh, workdir):
    """(config with its data folder resolved, this process's Datasets).

    Process 0 collects or builds the data first while the others wait, so no
    two processes write the same files. Each process loads its devices' part
    of every global batch.
    """
    if jax.process_count() == 1:
        config = sources.prepare(config, workdir)
        return config, input_pipeline.create_datasets(config)
    from jax.experimental import multihost_utils

    local = config.copy_and_resolve_references()
    with local.unlocked():
        local.batch_size = parallel.process_batch_size(config.batch_size, mesh)
    shard = {"shard_index": jax.process_index(), "shard_count": jax.process_count()}
    if parallel.is_main_process():
        local = sources.prepare(local, workdir)
        datasets = input_pipeline.create_datasets(local, **shard)
    multihost_utils.sync_global_devices("jaxdrive: data ready")
    if not parallel.is_main_process():
        local = sources.prepare(local, workdir)
        datasets = input_pipeline.create_datasets(local, **shard)
    config = config.copy_and_resolve_references()
    with config.unlocked():
        config.data.corl2017_dir = local.data.corl2017_dir
    return config, datasets
