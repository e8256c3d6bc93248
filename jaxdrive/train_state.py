"""The training state and the optimiser: what a checkpoint holds and how it is stepped."""

import flax
import jax
import jax.numpy as jnp
import optax

from jaxdrive import models
from jaxdrive.models import driving_model

SCHEDULES = ("constant", "warmup_cosine")


@flax.struct.dataclass
class TrainState:
    """step: int32 []; params: model pytree (float32); opt_state: optax Adam state.

    predictor (the model, `models.Predictor`) and tx (the optimiser) travel
    with the state but are not arrays: they are not checkpointed.
    """

    step: jax.Array
    params: dict
    opt_state: optax.OptState
    predictor: models.Predictor = flax.struct.field(pytree_node=False)
    tx: optax.GradientTransformation = flax.struct.field(pytree_node=False)

    @classmethod
    def create(cls, predictor, tx, params):
        return cls(jnp.zeros((), jnp.int32), params, tx.init(params), predictor, tx)

    def apply_gradients(self, grads):
        updates, opt_state = self.tx.update(grads, self.opt_state, self.params)
        params = optax.apply_updates(self.params, updates)
        return self.replace(step=self.step + 1, params=params, opt_state=opt_state)


def learning_rate(config, total_steps):
    """The learning rate (a float, or an optax schedule of the step) of `config`."""
    name = config.get("lr_schedule", "constant")
    if name not in SCHEDULES:
        raise ValueError(f"config.lr_schedule={name!r}: expected one of {SCHEDULES}")
    if name == "constant":
        return config.learning_rate
    warmup = int(config.warmup_steps)
    if not 0 <= warmup < total_steps:
        raise ValueError(f"config.warmup_steps={warmup}: expected 0 <= warmup_steps < {total_steps} steps")
    return optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=config.learning_rate,
        warmup_steps=warmup,
        decay_steps=total_steps,
        end_value=config.learning_rate * config.final_lr_fraction,
    )


def create_optimizer(config, total_steps=1):
    """Adam at the config's learning rate (the paper: constant 1e-4).

    config.attention_lr_scale != 1 gives the attention's logit layer its own
    Adam at that multiple of the learning rate (optax.multi_transform). Adam
    moves every weight by about the learning rate per step, and the joint
    logit layer reads 48 x 1,024 non-negative inputs, so one step can move a
    logit by up to lr x sum_i |r_i|: a far larger step than any other layer's.
    """
    lr = learning_rate(config, total_steps)
    scale = check_attention_lr_scale(config)
    if scale == 1.0:
        return optax.adam(lr)
    scaled = (lambda step: lr(step) * scale) if callable(lr) else lr * scale
    return optax.multi_transform({"attention": optax.adam(scaled), "rest": optax.adam(lr)}, _attention_labels)


def _attention_labels(params):
    """'attention' for every leaf of the attention's logit layer, 'rest' for the others."""
    return {k: jax.tree.map(lambda _, label=("attention" if k == "attention" else "rest"): label, v)
            for k, v in params.items()}  # fmt: skip


def check_attention_lr_scale(config):
    """config.attention_lr_scale as a float; a one-line error unless it is > 0."""
    scale = float(config.get("attention_lr_scale", 1.0))
    if not scale > 0:
        raise ValueError(f"config.attention_lr_scale={scale}: expected a value > 0")
    return scale


def create_train_state(config, key, total_steps=1):
    """The initial TrainState of an experiment config (model, Adam, step 0)."""
    return state_initializer(config, total_steps)(key)


def state_initializer(config, total_steps=1):
    """key -> the initial TrainState of `config`, every call with the same model and optimiser.

    Traced more than once (eval_shape for the shardings, then jit), it gives
    states of one tree structure: their static fields are the same objects.
    """
    spec = models.spec_from_config(config.model)
    predictor, tx = models.Predictor(spec), create_optimizer(config, total_steps)

    def init(key):
        return TrainState.create(predictor, tx, driving_model.init(spec, key))

    return init
