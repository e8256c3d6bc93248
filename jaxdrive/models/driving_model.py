"""The conditional, attention-based steering model (paper §3; docs/design.md, "The model").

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
from jaxdrive.models import attention, backbone, heads, layers, roi
from jaxdrive.ops import conv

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
    conv_impl: tuple = ("xla",) * len(backbone.LAYERS)  # a `conv.ALGORITHMS` name per layer
    roi_grad: str = "autodiff"  # the RoI pool's gradient, one of `roi.GRADS`
    attention_temperature: float = 1.0  # alpha = softmax(logits / T); 1 is the paper's
    top_box_dropout: float = 0.0  # training only: chance of removing a head's top box (0: the paper)

    @property
    def num_regions(self):
        return len(self.boxes_image)

    @property
    def region_features(self):
        return self.pool_size[0] * self.pool_size[1] * backbone.OUT_CHANNELS


def spec_from_config(model_config, measure_conv=True):
    """The ModelSpec of `config.model`; clear errors for bad values.

    model.conv_impl='auto' measures the conv algorithms here (once per shape,
    cached on disk, see `conv`); measure_conv=False leaves 'auto' unresolved,
    for checking a config without the measurement.
    """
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
    conv_impl = conv.resolve(
        model_config.get("conv_impl", "xla"), backbone.layer_shapes(image_hw), dtype, measure_conv
    )
    roi_grad = model_config.get("roi_grad", "autodiff")
    if roi_grad not in roi.GRADS:
        raise ValueError(f"config.model.roi_grad={roi_grad!r}: expected one of {roi.GRADS}")
    temperature = float(model_config.get("attention_temperature", 1.0))
    if not temperature > 0:
        raise ValueError(f"config.model.attention_temperature={temperature}: expected a value > 0")
    dropout = float(model_config.get("top_box_dropout", 0.0))
    if not 0 <= dropout < 1:
        raise ValueError(f"config.model.top_box_dropout={dropout}: expected a value in [0, 1)")
    if variant == "no_attention" and (temperature != 1.0 or dropout):
        raise ValueError(
            "config.model.attention_temperature and top_box_dropout: the 'no_attention' variant has no "
            "attention; expected 1.0 and 0.0"
        )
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
        conv_impl=conv_impl,
        roi_grad=roi_grad,
        attention_temperature=temperature,
        top_box_dropout=dropout,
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
            params["attention"] = attention.init_joint(k_attention, n, spec.num_regions, spec.region_features)
        else:
            params["attention"] = attention.init_independent(k_attention, n, spec.region_features)
    params["heads"] = heads.init(k_heads, n, head_in, spec.head_sizes)
    return params


def apply(spec, params, images, commands, dropout_key=None):
    """Steering for each sample's command.

    Args:
      images: [B, H, W, 3] float in [0, 1], H x W = spec.image_hw.
      commands: [B] CoRL2017 command codes (0/2/3/4/5).
      dropout_key: training only, with spec.top_box_dropout > 0: the key of
        the top-box dropout (`attention.drop_top_box`); None at inference.
    Returns a dict:
      steer [B]; steer_all [B, heads];
      attention [B, R] (the command's alpha) and attention_all [B, heads, R],
      both None for 'no_attention'.
    """
    features = backbone_features(spec, params, images)
    return apply_from_features(spec, params, features, commands, dropout_key=dropout_key)


def backbone_features(spec, params, images):
    """images [B, H, W, 3] in [0, 1] -> the last conv layer's maps [B, H', W', 64]."""
    images = images.astype(jnp.dtype(spec.compute_dtype))
    return backbone.apply(params["backbone"], images, spec.conv_impl)


def apply_with(spec, params, images, commands, attention_override=None, region_mask=None):
    """`apply` with the attention or the pooled regions changed, for explanations.

    region_mask [B, R] scales each pooled region r_i before the attention reads
    it (0 removes box i from the logits and from the weighted sum);
    attention_override [B, heads, R] replaces every head's alpha. Either needs
    an attention variant. Same outputs as `apply`.
    """
    features = backbone_features(spec, params, images)
    return apply_from_features(spec, params, features, commands, attention_override, region_mask)


def apply_from_features(
    spec, params, features, commands, attention_override=None, region_mask=None, dropout_key=None
):
    """`apply_with` from the last conv layer's maps [B, H', W', 64] (Grad-CAM's input)."""
    batch = features.shape[0]
    n = commands_lib.NUM_HEADS
    if spec.variant == "no_attention":
        if attention_override is not None or region_mask is not None:
            raise ValueError("the 'no_attention' variant has no attention or regions to change")
        flat = features.reshape(batch, 1, -1)
        head_in = jnp.broadcast_to(flat, (batch, n, flat.shape[-1]))
        alpha = None
    else:
        pooled = roi.roi_max_pool(features, spec.boxes_feature, spec.pool_size, spec.roi_grad)
        regions = pooled.reshape(batch, spec.num_regions, -1)  # r_i: (bin_h, bin_w, C) flattened
        if region_mask is not None:
            regions = regions * region_mask.astype(regions.dtype)[..., None]
        if spec.variant == "attention":
            logits = attention.joint_logits(params["attention"], regions)
        else:
            logits = attention.independent_logits(params["attention"], regions)
        alpha = attention.weights(logits, spec.attention_temperature)
        if dropout_key is not None and spec.top_box_dropout > 0:
            alpha = attention.drop_top_box(dropout_key, alpha, spec.top_box_dropout)
        head_in = attention.attended(alpha, regions)
        if attention_override is not None:
            alpha = attention_override.astype(jnp.float32)
            head_in = jnp.einsum("bhr,brf->bhf", alpha.astype(regions.dtype), regions)
    steer_all = heads.apply(params["heads"], head_in).astype(jnp.float32)  # [B, heads]

    mask = commands_lib.command_one_hot(commands)  # [B, heads]
    out = {"steer": jnp.sum(steer_all * mask, axis=-1), "steer_all": steer_all}
    if alpha is None:
        out["attention"] = out["attention_all"] = None
    else:
        out["attention"] = jnp.sum(alpha * mask[..., None], axis=1)
        out["attention_all"] = alpha
    return out


def region_terms(spec, params, images):
    """Each region's additive share of the attention logits and of the heads' first layer.

    Both are linear in the regions: logit_j = sum_i r_i W_a[i, j] + b_a[j] and
    the first layer reads sum_i alpha_i r_i W_1. Computed once per frame, they
    let `steer_from_region_terms` run thousands of masked variants of the
    frame without the backbone or the 48 x 1024 x 48 logit product.
    Returns a dict: regions [B, R, F]; logit_terms [B, heads, R, R] (region i's
    term in logit j); hidden_terms [B, heads, R, N1] (r_i W_1 per head).
    """
    if spec.variant == "no_attention":
        raise ValueError("the 'no_attention' variant has no regions")
    features = backbone_features(spec, params, images).astype(jnp.float32)
    pooled = roi.roi_max_pool(features, spec.boxes_feature, spec.pool_size, spec.roi_grad)
    regions = pooled.reshape(features.shape[0], spec.num_regions, -1)
    r = spec.num_regions
    w = params["attention"]["w"]
    if spec.variant == "attention":
        logit_terms = jnp.einsum("brf,hrfs->bhrs", regions, w.reshape(w.shape[0], r, -1, r))
    else:
        scores = jnp.einsum("brf,hf->bhr", regions, w[..., 0])
        logit_terms = scores[..., None] * jnp.eye(r, dtype=scores.dtype)
    hidden_terms = jnp.einsum("brf,hfn->bhrn", regions, params["heads"][0]["w"])
    return {"regions": regions, "logit_terms": logit_terms, "hidden_terms": hidden_terms}


def steer_from_region_terms(spec, params, terms, region_mask=None, attention_override=None):
    """Every head's steer for K variants of each frame, from `region_terms`.

    region_mask [B, K, heads, R]: head h reads region i scaled by
    mask[b, k, h, i] (as `apply_with`'s region_mask, one per head);
    attention_override [B, K, heads, R] replaces alpha. Float32.
    Returns (steer_all [B, K, heads], alpha [B, K, heads, R]).
    """
    logit_terms, hidden_terms = terms["logit_terms"], terms["hidden_terms"]
    batch, n, r = logit_terms.shape[:3]
    shape = region_mask.shape if region_mask is not None else attention_override.shape
    mask = jnp.ones(shape, jnp.float32) if region_mask is None else region_mask.astype(jnp.float32)
    b_a = params["attention"]["b"].astype(jnp.float32)  # [heads, R]
    logits = jnp.einsum("bkhr,bhrs->bkhs", mask, logit_terms) + b_a
    alpha = jax.nn.softmax(logits / spec.attention_temperature, axis=-1)
    if attention_override is not None:
        alpha = attention_override.astype(jnp.float32)
    first = params["heads"][0]["b"].astype(jnp.float32)
    x = jax.nn.relu(jnp.einsum("bkhr,bhrn->bkhn", alpha * mask, hidden_terms) + first)
    x = x.reshape(batch * shape[1], n, -1)
    for p in params["heads"][1:-1]:
        x = jax.nn.relu(layers.stacked_dense(p, x))
    steer_all = layers.stacked_dense(params["heads"][-1], x)[..., 0]
    return steer_all.reshape(batch, shape[1], n), alpha
