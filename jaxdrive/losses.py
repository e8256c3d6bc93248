"""The steering loss and the per-sample evaluation step, shared by training and evaluation."""

import jax.numpy as jnp

from jaxdrive import augment
from jaxdrive import commands as commands_lib
from jaxdrive.models import preprocess

BATCH_KEYS = ("frames", "steer", "command")  # what the device needs of a batch


def device_batch(batch):
    """The arrays of an input-pipeline batch that go to the device."""
    return {k: batch[k] for k in BATCH_KEYS}


def batch_to_model_inputs(config, batch, key=None):
    """Device side of the input pipeline: (augment), resize to the model's input size."""
    frames = batch["frames"]
    if key is not None and config.data.augment:
        frames = augment.augment(key, frames)
    images = preprocess.frames_to_images(frames, tuple(config.model.image_hw))
    return images, batch["command"]


def steer_loss(outputs, steer):
    """MSE between the selected head's steer and the expert's: scalar."""
    return jnp.mean((outputs["steer"] - steer) ** 2)


def eval_step(apply_raw, config, params, batch):
    """Per-sample squared and absolute steering errors, and head indices: [B] each."""
    images, commands = batch_to_model_inputs(config, batch)
    err = apply_raw(params, images, commands)["steer"] - batch["steer"]
    return {"se": err**2, "ae": jnp.abs(err), "head": commands_lib.command_to_head(commands)}
