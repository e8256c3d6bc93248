"""The paper's model: `create(config, key) -> (apply_fn, params)`."""

import functools

import jax
import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive.models import driving_model
from jaxdrive.models.driving_model import VARIANTS, ModelSpec, spec_from_config  # noqa: F401


def create(config, key):
    """Builds the model an experiment config describes.

    Returns (apply_fn, params): apply_fn(params, images [B, H, W, 3] in [0, 1],
    commands [B] codes) -> dict with steer [B] and attention [B, R] (None for
    'no_attention'); params is a pytree of float32 arrays.
    """
    spec = spec_from_config(config.model)
    params = driving_model.init(spec, key)
    return make_apply_fn(spec), params


def make_apply_fn(spec):
    jitted = jax.jit(functools.partial(driving_model.apply, spec))

    def apply_fn(params, images, commands):
        if tuple(images.shape[1:]) != (*spec.image_hw, 3):
            raise ValueError(
                f"images: shape {tuple(images.shape)}, expected [B, {spec.image_hw[0]}, "
                f"{spec.image_hw[1]}, 3] (config.model.image_hw)"
            )
        if not isinstance(commands, jax.core.Tracer):
            commands_lib.check_commands(np.asarray(commands))
        return jitted(params, images, commands)

    apply_fn.spec = spec
    apply_fn.raw = functools.partial(driving_model.apply, spec)  # traceable, for jitted callers
    return apply_fn


def param_count(params):
    return sum(int(np.prod(x.shape)) for x in jax.tree.leaves(params))
