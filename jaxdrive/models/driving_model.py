"""The conditional, attention-based steering model (paper §3, SPEC §1).

image -> backbone -> RoI max-pool over the fixed grid -> per-command attention
-> per-command regressor; every head runs for every sample and the command's
head is selected by a one-hot mask (a masked gather: no lax.switch, no
lax.cond, no Python branch on data). Only the selected head gets gradient.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive.models import attention, backbone, heads, roi

VARIANTS = ("attention", "no_attention", "independent_rois")


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """Static description of a model, derived from `config.model` once."""

    variant: str
    image_hw: tuple
    feature_hw: tuple
    pool_size: tuple
    box_types: tuple
    head_sizes: tuple
    compute_dtype: str
    boxes_image: np.ndarray  # [R, 4] image pixels (x0, y0, x1, y1)
    boxes_feature: np.ndarray  # [R, 4] feature-map cells

    @property
    def num_regions(self):
        return len(self.boxes_image)

    @property
    def region_features(self):
        return self.pool_size[0] * self.pool_size[1] * backbone.OUT_CHANNELS


def spec_from_config(model_config):
    variant = model_config.variant
    if variant not in VARIANTS:
        raise ValueError(f"config.model.variant={variant!r}: expected one of {VARIANTS}")
    image_hw = tuple(int(v) for v in model_config.image_hw)
    if len(image_hw) != 2:
        raise ValueError(f"config.model.image_hw={image_hw}: expected (height, width)")
    feature_hw = backbone.output_hw(image_hw)
    box_types = roi.check_box_types(model_config.box_types)
    dtype = model_config.compute_dtype
    if dtype not in ("float32", "bfloat16"):
        raise ValueError(f"config.model.compute_dtype={dtype!r}: expected 'float32' or 'bfloat16'")
    boxes = roi.roi_grid(image_hw, box_types)
    return ModelSpec(
        variant=variant,
        image_hw=image_hw,
        feature_hw=feature_hw,
        pool_size=tuple(int(v) for v in model_config.pool_size),
        box_types=box_types,
        head_sizes=tuple(int(v) for v in model_config.head_sizes),
        compute_dtype=dtype,
        boxes_image=boxes,
        boxes_feature=roi.image_to_feature_boxes(boxes, image_hw, feature_hw),
    )


def init(spec, key):
    k_backbone, k_attention, k_heads = jax.random.split(key, 3)
    n = commands_lib.NUM_HEADS
    params = {"backbone": backbone.init(k_backbone)}
    if spec.variant == "no_attention":
        h, w = spec.feature_hw
        head_in = h * w * backbone.OUT_CHANNELS
    else:
        head_in = spec.region_features
        if spec.variant == "attention":
            params["attention"] = attention.init_joint(
                k_attention, n, spec.num_regions, spec.region_features
            )
        else:
            params["attention"] = attention.init_independent(k_attention, n, spec.region_features)
    params["heads"] = heads.init(k_heads, n, head_in, spec.head_sizes)
    return params


def apply(spec, params, images, commands):
    """Steering for each sample's command.

    Args:
      images: [B, H, W, 3] float in [0, 1], H x W = spec.image_hw.
      commands: [B] CoRL2017 command codes (0/2/3/4/5).
    Returns a dict:
      steer [B]; steer_all [B, heads];
      attention [B, R] (the command's alpha) and attention_all [B, heads, R],
      both None for 'no_attention'.
    """
    dtype = jnp.dtype(spec.compute_dtype)
    features = backbone.apply(params["backbone"], images.astype(dtype))
    batch = features.shape[0]
    n = commands_lib.NUM_HEADS
    if spec.variant == "no_attention":
        flat = features.reshape(batch, 1, -1)
        head_in = jnp.broadcast_to(flat, (batch, n, flat.shape[-1]))
        alpha = None
    else:
        pooled = roi.roi_max_pool(features, spec.boxes_feature, spec.pool_size)
        regions = pooled.reshape(batch, spec.num_regions, -1)  # r_i: (bin_h, bin_w, C) flattened
        if spec.variant == "attention":
            logits = attention.joint_logits(params["attention"], regions)
        else:
            logits = attention.independent_logits(params["attention"], regions)
        alpha, head_in = attention.attend(logits, regions)
    steer_all = heads.apply(params["heads"], head_in).astype(jnp.float32)  # [B, heads]

    mask = commands_lib.command_one_hot(commands)  # [B, heads]
    out = {"steer": jnp.sum(steer_all * mask, axis=-1), "steer_all": steer_all}
    if alpha is None:
        out["attention"] = out["attention_all"] = None
    else:
        out["attention"] = jnp.sum(alpha * mask[..., None], axis=1)
        out["attention_all"] = alpha
    return out
