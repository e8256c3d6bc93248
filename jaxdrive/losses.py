"""The steering loss and the per-sample evaluation step, shared by training and evaluation."""

import jax.numpy as jnp

from jaxdrive import commands as commands_lib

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
