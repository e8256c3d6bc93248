"""The paper's model: `create(config, key) -> (predictor, params)`."""

import dataclasses

import jax
import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive.models import driving_model, preprocess
from jaxdrive.models.driving_model import VARIANTS, ModelSpec, spec_from_config  # noqa: F401


@dataclasses.dataclass(frozen=True, eq=False)
class Predictor:
    """The model of `spec` on stored frames: the one way every caller applies it.

    predict(params, frames uint8 [B, h, w, 3], commands [B] codes) resizes the
    frames to spec.image_hw on the device (`preprocess`, 3x for the paper) and
    returns `driving_model.apply`'s dict: steer [B], steer_all [B, heads],
    attention [B, R] and attention_all [B, heads, R] (None for
    'no_attention'). `predict` traces inside a caller's jit (the train step,
    the closed loop, DAgger, the CARLA agents); calling the record runs it
    jitted, its inputs checked, for callers outside any jit. Records compare
    by identity, so a jit taking one as a static argument compiles once per
    model.
    """

    spec: ModelSpec
    jitted: object = dataclasses.field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "jitted", jax.jit(self.predict))

    def images(self, frames):
        """uint8 frames [B, h, w, 3] -> the model's input, float32 [B, H, W, 3] in [0, 1]."""
        return preprocess.frames_to_images(frames, self.spec.image_hw)

    def apply(self, params, images, commands, dropout_key=None):
        """The model on `images` [B, H, W, 3] in [0, 1] (saliency maps differentiate them).

        dropout_key: the train step's key of the top-box dropout, if the model has one.
        """
        return driving_model.apply(self.spec, params, images, commands, dropout_key=dropout_key)

    def predict(self, params, frames, commands, dropout_key=None):
        return self.apply(params, self.images(frames), commands, dropout_key)

    def __call__(self, params, frames, commands):
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(
                f"frames: {frames.dtype} {tuple(frames.shape)}, expected uint8 [B, height, width, 3]"
            )
        commands_lib.check_commands(np.asarray(commands))
        return self.jitted(params, frames, commands)


def create(config, key):
    """The model an experiment config describes: (its Predictor, params: a pytree of float32 arrays)."""
    spec = spec_from_config(config.model)
    return Predictor(spec), driving_model.init(spec, key)


def param_count(params):
    return sum(int(np.prod(x.shape)) for x in jax.tree.leaves(params))
