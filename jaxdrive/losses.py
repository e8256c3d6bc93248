"""The steering loss and the per-sample evaluation step, shared by training and evaluation."""

import jax.numpy as jnp

from jaxdrive import commands as commands_lib
from jaxdrive import errors

BATCH_KEYS = ("frames", "steer", "command")  # what the device needs of a batch


def device_batch(batch):
    """The arrays of an input-pipeline batch that go to the device."""
    return {k: batch[k] for k in BATCH_KEYS}


def steer_loss(outputs, steer):
    """MSE between the selected head's steer and the expert's: scalar."""
    return jnp.mean((outputs["steer"] - steer) ** 2)


def eval_step(predictor, params, batch):
    """Per-sample squared and absolute steering errors, and head indices: [B] each."""
    err = predictor.predict(params, batch["frames"], batch["command"])["steer"] - batch["steer"]
    return {"se": err**2, "ae": jnp.abs(err), "head": commands_lib.command_to_head(batch["command"])}


def entropy(alpha):
    """Per-row entropy of attention weights [..., R] in nats: [...]."""
    return -jnp.sum(alpha * jnp.log(jnp.maximum(alpha, 1e-12)), axis=-1)


def attention_balance(alpha):
    """Load balance (as mixture-of-experts routers use): log R - H(batch-mean alpha), per head, summed.

    alpha [B, heads, R]. Zero, with zero gradient, when each head's attention
    averaged over the batch is uniform; it forbids one favourite box for every
    frame and still lets each frame's attention be sharp.
    """
    mean = jnp.mean(alpha, axis=0)  # [heads, R]
    return jnp.sum(jnp.log(alpha.shape[-1]) - entropy(mean))


def entropy_hinge(alpha, floor, ceiling=None):
    """Mean over frames of max(0, floor - H)^2 + max(0, H - ceiling)^2, per head, summed.

    Zero while every frame's entropy H(alpha) stays in [floor, ceiling] nats
    (no ceiling: None): the floor keeps a head from collapsing onto one box,
    the ceiling from spreading over all of them.
    """
    h = entropy(alpha)
    penalty = jnp.maximum(0.0, floor - h) ** 2
    if ceiling is not None:
        penalty = penalty + jnp.maximum(0.0, h - ceiling) ** 2
    return jnp.sum(jnp.mean(penalty, axis=0))


def attention_terms(config, outputs):
    """The optional attention terms of the loss: {name: weighted scalar}, empty for the paper.

    config.attention_loss.balance_weight scales `attention_balance`;
    entropy_weight the `entropy_hinge` between entropy_floor and
    entropy_ceiling (nats; a ceiling of 0 is none). Both read every head on
    every frame of the batch.
    """
    terms = {}
    cfg = config.get("attention_loss")
    alpha = outputs["attention_all"]
    if cfg is None or alpha is None:
        return terms
    if cfg.get("balance_weight", 0.0) > 0:
        terms["balance"] = cfg.balance_weight * attention_balance(alpha)
    if cfg.get("entropy_weight", 0.0) > 0:
        ceiling = cfg.get("entropy_ceiling", 0.0) or None
        terms["entropy_hinge"] = cfg.entropy_weight * entropy_hinge(alpha, cfg.entropy_floor, ceiling)
    return terms


def check_attention_loss(config):
    """Raises a one-line ConfigError for a bad config.attention_loss value."""
    cfg = config.get("attention_loss")
    if cfg is None:
        return
    for name in ("balance_weight", "entropy_weight", "entropy_floor", "entropy_ceiling"):
        value = float(cfg.get(name, 0.0))
        if not value >= 0:
            raise errors.ConfigError(f"config.attention_loss.{name}={value}: expected a value >= 0")
    floor, ceiling = float(cfg.get("entropy_floor", 0.0)), float(cfg.get("entropy_ceiling", 0.0))
    if cfg.get("entropy_weight", 0.0) > 0 and not (0 < floor <= 3.9 or ceiling > 0):
        raise errors.ConfigError(
            f"config.attention_loss.entropy_floor={floor}, entropy_ceiling={ceiling}: expected a floor in "
            "(0, 3.9] nats (log 48 = 3.87 is uniform) or a ceiling > 0 when entropy_weight > 0"
        )
    if ceiling and ceiling < floor:
        raise errors.ConfigError(
            f"config.attention_loss.entropy_ceiling={ceiling}: expected 0 (none) or at least "
            f"entropy_floor={floor}"
        )
    shaped = cfg.get("balance_weight", 0.0) or cfg.get("entropy_weight", 0.0)
    if shaped and config.model.variant == "no_attention":
        raise errors.ConfigError(
            "config.attention_loss: the 'no_attention' variant has no attention to shape; expected 0 weights"
        )
