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

    predict(params, frames uint8 [B, h, w, 3], commands [B] codes, speed=None)
    resizes the frames to spec.image_hw on the device (`preprocess`, 3x for the
    paper) and returns `driving_model.apply`'s dict: steer [B], steer_all [B,
    heads], attention [B, R] and attention_all [B, heads, R] (None for
    'no_attention'); a braking model (spec.brakes) reads speed [B] (km/h,
    measured) and adds throttle, brake and speed_pred. `predict` traces inside
    a caller's jit (the train step, the closed loop, DAgger, the CARLA
    agents); calling the record runs it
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

    def apply(self, params, images, commands, dropout_key=None, speed=None):
        """The model on `images` [B, H, W, 3] in [0, 1] (saliency maps differentiate them).

        dropout_key: the train step's key of the top-box dropout, if the model has one.
        """
        return driving_model.apply(self.spec, params, images, commands, dropout_key=dropout_key, speed=speed)

    def predict(self, params, frames, commands, dropout_key=None, speed=None):
        return self.apply(params, self.images(frames), commands, dropout_key, speed)

    def __call__(self, params, frames, commands, speed=None):
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(
                f"frames: {frames.dtype} {tuple(frames.shape)}, expected uint8 [B, height, width, 3]"
            )
        commands_lib.check_commands(np.asarray(commands))
        if self.spec.brakes:
            speed = _check_speed(speed, frames.shape[0])
        return self.jitted(params, frames, commands, speed=speed)


def _check_speed(speed, batch):
    """A braking model's measured speed: float32 [B] km/h, finite and >= 0, or one clear error."""
    if speed is None:
        raise ValueError("speed: a braking model (model.controls) reads the measured speed: [B] km/h")
    speed = np.asarray(speed, np.float32)
    if speed.shape != (batch,) or not np.all(np.isfinite(speed)) or np.any(speed < 0):
        raise ValueError(f"speed: {speed.shape} {speed.ravel()[:4]}, expected [{batch}] finite km/h >= 0")
    return speed


def create(config, key):
    """The model an experiment config describes: (its Predictor, params: a pytree of float32 arrays)."""
    spec = spec_from_config(config.model)
    return Predictor(spec), driving_model.init(spec, key)


def param_count(params):
    return sum(int(np.prod(x.shape)) for x in jax.tree.leaves(params))
