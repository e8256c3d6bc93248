"""Training: `train_and_evaluate(config, workdir)` and a pure, jitted `train_step`.

Recipe: data -> model and optimiser -> restore the latest checkpoint if any ->
loop (step; hooks: log, evaluate, checkpoint, DAgger round, preemption) ->
final checkpoint. A run killed at any point and restarted with the same
command continues where its last checkpoint left off, with the same data
order and randomness.
"""

import functools
import signal
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from absl import logging
from tqdm import tqdm

from jaxdrive import (
    augment,
    config_checks,
    dagger,
    data_sources,
    input_pipeline,
    losses,
    parallel,
    train_state,
)
from jaxdrive import checkpoint as ckpt
from jaxdrive import commands as commands_lib
from jaxdrive.evaluation import offline
from jaxdrive.metrics_writer import MetricsWriter

# With skip_nonfinite_batches, more non-finite batches than this in a row stop the run.
MAX_CONSECUTIVE_SKIPS = 20


class NonFiniteError(FloatingPointError):
    """A NaN or Inf loss or gradient; the message names the step and the batch's files."""


def train_step(config, state, batch, key):
    """One Adam step on MSE through the command's head. Returns (state, metrics).

    A non-finite loss or gradient leaves the state unchanged (metrics['finite']
    is False) so the caller can stop or skip with the last good parameters.
    """
    frames = batch["frames"]
    step_key = jax.random.fold_in(key, state.step)
    if config.data.augment:
        frames = augment.augment(step_key, frames)
    dropout_key = jax.random.fold_in(step_key, 1) if state.predictor.spec.top_box_dropout else None

    spec = state.predictor.spec
    speed = batch["speed"] if spec.brakes else None

    def loss_fn(params):
        outputs = state.predictor.predict(params, frames, batch["command"], dropout_key, speed)
        terms = losses.attention_terms(config, outputs, batch, spec)
        terms.update(losses.control_terms(config, outputs, batch, spec))
        steer = losses.steer_loss(outputs, batch["steer"])
        return steer + sum(terms.values()), (outputs, steer, terms)

    (_, (outputs, loss, terms)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    grad_norm = optax.tree.norm(grads)
    finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
    new = jax.tree.map(lambda a, b: jnp.where(finite, a, b), state.apply_gradients(grads), state)
    mae = jnp.mean(jnp.abs(outputs["steer"] - batch["steer"]))
    metrics = {"loss": loss, "grad_norm": grad_norm, "finite": finite, "mae": mae}
    if outputs["attention_all"] is not None:  # how sharp, and how input-dependent, the attention is
        metrics["attention_entropy"] = jnp.mean(losses.entropy(outputs["attention_all"]))
        balance = losses.attention_balance(outputs["attention_all"])
        metrics["attention_balance"] = balance / commands_lib.NUM_HEADS
    metrics.update({f"loss_{k}": v for k, v in terms.items()})
    return new, metrics


def num_train_steps(config, steps_per_epoch):
    if config.num_train_steps > 0:
        return int(config.num_train_steps)
    return int(config.num_epochs * steps_per_epoch)


class Preempted(Exception):
    """Training stopped on SIGTERM after checkpointing `step`; running it again resumes there."""

    def __init__(self, step):
        super().__init__(f"stopped by SIGTERM after checkpointing step {step}; run it again to resume")
        self.step = step


def train_and_evaluate(config, workdir, raise_on_preemption=False):
    """Trains the experiment `config` in `workdir`; returns the final TrainState.

    Writes checkpoints (with the config and the data position) under
    workdir/checkpoints, metrics to workdir/metrics.jsonl, TensorBoard events
    to workdir/tensorboard and DAgger rounds' files to workdir/dagger.
    On SIGTERM it checkpoints and returns the state reached, or, with
    raise_on_preemption, raises Preempted (for callers that go on to other
    work, such as a sweep, and must not take the run as finished).
    """
    config_checks.check_config(config)  # a bad value fails now, not after the data is built
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    mesh = parallel.data_mesh()
    parallel.per_device_batch(config.batch_size, mesh)  # a clear error when it does not divide
    folders = _on_main_process_first(lambda: data_sources.prepare(config, workdir), "data ready")
    datasets = create_process_datasets(config, mesh, folders)
    rounds = dagger.rounds_of(config, workdir, num_train_steps(config, datasets.steps_per_epoch))

    state, shardings = create_sharded_state(config, mesh, rounds.total_steps)
    mngr = ckpt.manager(workdir, config.max_checkpoints_to_keep)
    phase = 0
    if mngr.latest_step() is not None:
        state, data_state, restored_step = ckpt.restore(mngr, state)
        phase = rounds.phase_at(restored_step)
        if phase:
            datasets = create_process_datasets(config, mesh, folders, rounds.folders(phase), phase)
        datasets.train.set_state(data_state)
        if parallel.is_main_process():
            tqdm.write(f"Resumed from {ckpt.checkpoint_dir(workdir)} at step {restored_step}")

    p_train_step = jax.jit(
        functools.partial(train_step, config),
        in_shardings=(shardings, parallel.batch_sharding(mesh), parallel.replicated(mesh)),
        out_shardings=(shardings, parallel.replicated(mesh)),
        donate_argnums=(0,),
    )
    step = int(state.step)
    hooks = Hooks(config, workdir, mngr, state.predictor, rounds.total_steps, step)
    step_key = jax.random.split(jax.random.PRNGKey(config.seed))[1]
    try:
        with _Preemption() as preemption:
            while step < rounds.total_steps:
                if rounds.starts_at(step, phase):
                    hooks.save(step, state, datasets)  # a killed round restarts here
                    phase += 1
                    _on_main_process_first(
                        functools.partial(hooks.dagger_round, rounds, phase, state), "round"
                    )
                    datasets = create_process_datasets(config, mesh, folders, rounds.folders(phase), phase)
                batch = next(datasets.train)
                device_batch = parallel.shard_batch(losses.device_batch(batch), mesh)
                state, metrics = p_train_step(state, device_batch, step_key)
                metrics = jax.device_get(metrics)
                if not hooks.finite(step, state, datasets, batch, metrics):
                    continue
                step += 1
                # Read the flag once: a SIGTERM that lands while after_step runs (it writes the
                # metrics) is seen at the next step, never as a stop without its checkpoint.
                stop = preemption.requested
                hooks.after_step(step, state, datasets, metrics, stop)
                if stop:
                    logging.warning("SIGTERM: checkpointed step %d, stopping", step)
                    break
    finally:
        hooks.close()
    if preemption.requested and raise_on_preemption:
        raise Preempted(step)
    return state


def create_sharded_state(config, mesh, total_steps):
    """(TrainState initialised under jit straight into its shardings, the shardings)."""
    init_state = train_state.state_initializer(config, total_steps)
    init_key = jax.random.split(jax.random.PRNGKey(config.seed))[0]
    shardings = parallel.state_shardings(
        jax.eval_shape(init_state, init_key), mesh, config.get("shard_optimizer_state", False)
    )
    # The same on every process.
    return jax.jit(init_state, out_shardings=shardings)(init_key), shardings


class Hooks:
    """What the loop does around its steps: progress, metrics, validation, checkpoints, DAgger."""

    def __init__(self, config, workdir, mngr, predictor, total_steps, step):
        self.config, self.workdir, self.mngr, self.predictor = config, workdir, mngr, predictor
        self.main = parallel.is_main_process()
        self.log = MetricsWriter(workdir, enabled=self.main)
        self.eval_fn = offline.make_eval_fn(predictor)
        self.bar = tqdm(
            total=total_steps,
            initial=step,
            desc="train",
            unit="step",
            dynamic_ncols=True,
            disable=not self.main,
        )
        self.skipped = self.consecutive = 0
        self.window, self.window_start = [], time.perf_counter()

    def save(self, step, state, datasets):
        if self.mngr.latest_step() != step:  # a step is saved once (a round may start on a save)
            ckpt.save(self.mngr, step, state, self.config, datasets.train.get_state())

    def finite(self, step, state, datasets, batch, metrics):
        """False (the batch is skipped) or a NonFiniteError for a NaN/Inf loss; True otherwise."""
        if metrics["finite"]:
            self.consecutive = 0
            return True
        self.skipped += 1
        self.consecutive += 1
        save = functools.partial(self.save, step, state, datasets)
        _on_nonfinite(self.config, self.workdir, step, batch, metrics, self.consecutive, save)
        return False

    def after_step(self, step, state, datasets, metrics, preempted):
        c, last = self.config, step == self.bar.total
        self.bar.n = step
        self.bar.refresh()
        self.window.append(float(metrics["loss"]))
        if step % c.log_every_steps == 0 or last:
            rate = len(self.window) / max(time.perf_counter() - self.window_start, 1e-9)
            values = {
                "loss": float(np.mean(self.window)),
                "grad_norm": float(metrics["grad_norm"]),
                "steps_per_s": rate,
                "images_per_s": rate * c.batch_size,
                "skipped_batches": self.skipped,
            }
            values.update({k: float(v) for k, v in metrics.items() if k.startswith(("attention_", "loss_"))})
            self.log.write("train", step, values)
            self.bar.set_postfix(loss=f"{values['loss']:.4f}", img_s=f"{values['images_per_s']:.1f}")
            self.window, self.window_start = [], time.perf_counter()
        if datasets.validation is not None and (step % c.eval_every_steps == 0 or last):
            values = offline.evaluate_offline(
                self.eval_fn, state.params, datasets.validation(), c.eval_batches
            )
            self.log.write("validation", step, values)
        if step % c.checkpoint_every_steps == 0 or last or preempted:
            self.save(step, state, datasets)

    def dagger_round(self, rounds, k, state):
        params = jax.tree.map(lambda x: np.asarray(x.addressable_data(0)), state.params)
        start = time.perf_counter()
        written = dagger.collect_round(self.config, rounds, k, self.predictor, params, progress=self.main)
        share = dagger.expert_share(self.config, k)
        values = {"files": len(written), "expert_share": share, "wall_s": time.perf_counter() - start}
        self.log.write("dagger", int(state.step), values)

    def close(self):
        self.bar.close()
        self.log.close()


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


def _on_nonfinite(config, workdir, step, batch, metrics, consecutive, save):
    """Stops (raising NonFiniteError) or lets the loop skip a batch with a NaN/Inf loss."""
    path = _write_bad_batch(workdir, step, batch)
    files = sorted(set(np.asarray(batch["file"]).tolist()))
    if not config.get("skip_nonfinite_batches", False):
        save()
        raise NonFiniteError(
            f"step {step}: non-finite loss {metrics['loss']} or gradient norm "
            f"{metrics['grad_norm']} on a batch from {files}; parameters of the last "
            f"good step are checkpointed in {ckpt.checkpoint_dir(workdir)}, the batch "
            f"is saved to {path}. Set skip_nonfinite_batches=True to skip such batches."
        )
    if consecutive > MAX_CONSECUTIVE_SKIPS:
        save()
        raise NonFiniteError(
            f"step {step}: {consecutive} non-finite batches in a row (last from {files}); "
            "the parameters are not recovering, training stopped"
        )
    logging.warning("step %d: skipped a non-finite batch from %s (saved to %s)", step, files, path)


def _on_main_process_first(fn, what):
    """Runs fn on process 0, then on the others: no two processes write the same files."""
    if jax.process_count() == 1:
        return fn()
    from jax.experimental import multihost_utils

    result = fn() if parallel.is_main_process() else None
    multihost_utils.sync_global_devices(f"jaxdrive: {what}")
    if not parallel.is_main_process():
        result = fn()
    return result


def create_process_datasets(config, mesh, folders, train_only=(), phase=0):
    """This process's Datasets: its devices' part of every global batch.

    Process 0 builds missing datasets first while the others wait.
    """
    if jax.process_count() == 1:
        return input_pipeline.create_datasets(
            config, folders=folders, train_only=train_only, seed_offset=phase
        )
    local = config.copy_and_resolve_references()
    with local.unlocked():
        local.batch_size = parallel.process_batch_size(config.batch_size, mesh)
    shard = {"shard_index": jax.process_index(), "shard_count": jax.process_count()}
    return _on_main_process_first(
        lambda: input_pipeline.create_datasets(
            local, folders=folders, train_only=train_only, seed_offset=phase, **shard
        ),
        "datasets ready",
    )
