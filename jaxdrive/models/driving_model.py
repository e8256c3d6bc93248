"""The conditional, attention-based steering model (paper §3; docs/design.md, "The model").

image -> backbone -> RoI max-pool over the fixed grid -> per-command attention
-> per-command regressor; every head runs for every sample and the command's
head is selected by a one-hot mask (a masked gather: no lax.switch, no
lax.cond, no Python branch on data). Only the selected head gets gradient.
A braking model (`model.controls`, docs/design.md "The braking driver") also
reads the measured speed into each head after the attention, predicts
throttle and brake (or a target speed) beside the steer, and has CILRS's
speed branch.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive.models import attention, backbone, heads, layers, roi
from jaxdrive.ops import conv

VARIANTS = ("attention", "no_attention", "independent_rois")
# What each head predicts: the paper's steer alone (throttle and brake from the
# simulator's speed controller), or CIL's steer, throttle and brake from the
# frame, the command and the measured speed, with CILRS's speed branch; or the
# steer and a target speed (km/h) for the simulator's speed controller to hold.
CONTROLS = ("steer", "steer_throttle_brake", "steer_target_speed")
SPEED_SIZES = (128, 128)  # the measured speed's layers (CIL's measurement module)
SPEED_BRANCH_SIZES = (256, 256)  # the speed branch's layers (CILRS), then 1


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
    controls: str = "steer"  # one of CONTROLS
    speed_scale: float = 40.0  # km/h: the measured and the predicted speed are in this unit
    tail_padding: str = "valid"  # `backbone.layer_pads`: 'same' keeps layer 3's grid to the end

    @property
    def backbone_pads(self):
        return backbone.layer_pads(self.tail_padding)

    @property
    def brakes(self):
        """The model controls its speed (throttle and brake, or a target speed); it reads the speed."""
        return self.controls != "steer"

    @property
    def outputs(self):
        """Each head's outputs: 1 (steer), 3 (and throttle, brake) or 2 (and a target speed)."""
        return {"steer": 1, "steer_throttle_brake": 3, "steer_target_speed": 2}[self.controls]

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
    tail_padding = model_config.get("tail_padding", "valid")
    pads = backbone.layer_pads(tail_padding)
    feature_hw = backbone.output_hw(image_hw, pads)
    box_types = roi.check_box_types(model_config.box_types)
    dtype = model_config.compute_dtype
    if dtype not in ("float32", "bfloat16"):
        raise ValueError(f"config.model.compute_dtype={dtype!r}: expected 'float32' or 'bfloat16'")
    boxes = roi.roi_grid(image_hw, box_types)
    conv_impl = conv.resolve(
        model_config.get("conv_impl", "xla"), backbone.layer_shapes(image_hw, pads=pads), dtype, measure_conv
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
    controls = model_config.get("controls", "steer")
    if controls not in CONTROLS:
        raise ValueError(f"config.model.controls={controls!r}: expected one of {CONTROLS}")
    speed_scale = float(model_config.get("speed_scale", 40.0))
    if not speed_scale > 0:
        raise ValueError(f"config.model.speed_scale={speed_scale}: expected a value > 0 (km/h)")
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
        controls=controls,
        speed_scale=speed_scale,
        tail_padding=tail_padding,
    )


def init(spec, key):
    k_backbone, k_attention, k_heads = jax.random.split(key, 3)
    n = commands_lib.NUM_HEADS
    params = {"backbone": backbone.init(k_backbone)}
    if spec.variant == "no_attention":
        h, w = spec.feature_hw
        features = head_in = h * w * backbone.OUT_CHANNELS
    else:
        features = head_in = spec.region_features
        if spec.variant == "attention":
            params["attention"] = attention.init_joint(k_attention, n, spec.num_regions, spec.region_features)
        else:
            params["attention"] = attention.init_independent(k_attention, n, spec.region_features)
    if spec.brakes:  # keys of their own: the paper's model initialises as it always has
        k_speed, k_branch = jax.random.split(jax.random.fold_in(key, 1), 2)
        params["speed_in"] = heads.init_mlp(k_speed, 1, SPEED_SIZES, final_relu=True)
        params["speed_branch"] = heads.init_mlp(k_branch, features, (*SPEED_BRANCH_SIZES, 1))
        head_in = head_in + SPEED_SIZES[-1]
    params["heads"] = heads.init(k_heads, n, head_in, spec.head_sizes, spec.outputs)
    return params


def apply(spec, params, images, commands, dropout_key=None, speed=None):
    """Steering (and, for a braking model, throttle and brake) for each sample's command.

    Args:
      images: [B, H, W, 3] float in [0, 1], H x W = spec.image_hw.
      commands: [B] CoRL2017 command codes (0/2/3/4/5).
      dropout_key: training only, with spec.top_box_dropout > 0: the key of
        the top-box dropout (`attention.drop_top_box`); None at inference.
      speed: [B] the measured speed in km/h; a braking model (spec.brakes) reads
        it, the paper's ignores it.
    Returns a dict:
      steer [B]; steer_all [B, heads];
      attention [B, R] (the command's alpha) and attention_all [B, heads, R],
      both None for 'no_attention';
      and for a braking model throttle [B], brake [B] in [0, 1], throttle_all
      and brake_all [B, heads], and speed_pred [B] (km/h: CILRS's speed branch).
    """
    features = backbone_features(spec, params, images)
    return apply_from_features(spec, params, features, commands, dropout_key=dropout_key, speed=speed)


def backbone_features(spec, params, images):
    """images [B, H, W, 3] in [0, 1] -> the last conv layer's maps [B, H', W', 64]."""
    images = images.astype(jnp.dtype(spec.compute_dtype))
    return backbone.apply(params["backbone"], images, spec.conv_impl, spec.backbone_pads)


def apply_with(spec, params, images, commands, attention_override=None, region_mask=None, speed=None):
    """`apply` with the attention or the pooled regions changed, for explanations.

    region_mask [B, R] scales each pooled region r_i before the attention reads
    it (0 removes box i from the logits and from the weighted sum);
    attention_override [B, heads, R] replaces every head's alpha. Either needs
    an attention variant. Same outputs as `apply`.
    """
    features = backbone_features(spec, params, images)
    return apply_from_features(spec, params, features, commands, attention_override, region_mask, speed=speed)


# The measured speed (km/h) a braking model's explanations read it at, on frames
# that come without one: the data's cruise speed. The attention never reads the
# speed (it joins the heads' input after the attention), so the attention and
# its measures are exact; the steer they explain is the steer at this speed.
EXPLAIN_SPEED = 10.0


def explain_speed(spec, batch):
    """`apply`'s speed for explaining `batch` frames: [batch] at EXPLAIN_SPEED km/h for a
    braking model, None for the paper's (which reads none)."""
    return jnp.full((batch,), EXPLAIN_SPEED, jnp.float32) if spec.brakes else None


def speed_embedding(spec, params, speed, batch):
    """The measured speed's layers: [B, 128] for a braking model, else None."""
    if not spec.brakes:
        return None
    if speed is None:
        raise ValueError(
            f"config.model.controls={spec.controls!r}: the model reads the measured speed; "
            "expected speed [B] in km/h"
        )
    x = jnp.asarray(speed, jnp.float32).reshape(batch, 1) / spec.speed_scale
    return heads.apply_mlp(params["speed_in"], x, final_relu=True)


def apply_from_features(
    spec,
    params,
    features,
    commands,
    attention_override=None,
    region_mask=None,
    dropout_key=None,
    speed=None,
):
    """`apply_with` from the last conv layer's maps [B, H', W', 64] (Grad-CAM's input)."""
    batch = features.shape[0]
    measured = speed_embedding(spec, params, speed, batch)
    n = commands_lib.NUM_HEADS
    if spec.variant == "no_attention":
        if attention_override is not None or region_mask is not None:
            raise ValueError("the 'no_attention' variant has no attention or regions to change")
        flat = features.reshape(batch, 1, -1)
        head_in = jnp.broadcast_to(flat, (batch, n, flat.shape[-1]))
        alpha = None
        perception = flat[:, 0]
    else:
        pooled = roi.roi_max_pool(features, spec.boxes_feature, spec.pool_size, spec.roi_grad)
        regions = pooled.reshape(batch, spec.num_regions, -1)  # r_i: (bin_h, bin_w, C) flattened
        perception = jnp.mean(regions, axis=1)  # what the speed branch reads: every region, no command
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
    if measured is not None:
        measured = jnp.broadcast_to(measured[:, None].astype(head_in.dtype), (batch, n, measured.shape[-1]))
        head_in = jnp.concatenate([head_in, measured], axis=-1)
    raw = heads.apply_all(params["heads"], head_in).astype(jnp.float32)  # [B, heads, 1 or 3]
    steer_all = raw[..., 0]

    mask = commands_lib.command_one_hot(commands)  # [B, heads]
    out = {"steer": jnp.sum(steer_all * mask, axis=-1), "steer_all": steer_all}
    if spec.controls == "steer_throttle_brake":
        for i, name in ((1, "throttle"), (2, "brake")):
            out[f"{name}_all"] = jax.nn.sigmoid(raw[..., i])
            out[name] = jnp.sum(out[f"{name}_all"] * mask, axis=-1)
    elif spec.controls == "steer_target_speed":
        out["target_speed_all"] = raw[..., 1] * spec.speed_scale  # km/h, linear (the closed loop clips at 0)
        out["target_speed"] = jnp.sum(out["target_speed_all"] * mask, axis=-1)
    if spec.brakes:
        branch = heads.apply_mlp(params["speed_branch"], perception.astype(jnp.float32))
        out["speed_pred"] = branch[:, 0] * spec.speed_scale
    if alpha is None:
        out["attention"] = out["attention_all"] = None
    else:
        out["attention"] = jnp.sum(alpha * mask[..., None], axis=1)
        out["attention_all"] = alpha
    return out


def region_terms(spec, params, images, speed=None):
    """Each region's additive share of the attention logits and of the heads' first layer.

    Both are linear in the regions: logit_j = sum_i r_i W_a[i, j] + b_a[j] and
    the first layer reads sum_i alpha_i r_i W_1. Computed once per frame, they
    let `steer_from_region_terms` run thousands of masked variants of the
    frame without the backbone or the 48 x 1024 x 48 logit product.
    Returns a dict: regions [B, R, F]; logit_terms [B, heads, R, R] (region i's
    term in logit j); hidden_terms [B, heads, R, N1] (r_i W_1 per head);
    speed_terms [B, heads, N1], the measured speed's share of the first layer
    (zeros for a model that reads no speed; `speed` as `apply`'s).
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
    w_1 = params["heads"][0]["w"]
    f = regions.shape[-1]
    hidden_terms = jnp.einsum("brf,hfn->bhrn", regions, w_1[:, :f])
    measured = speed_embedding(spec, params, speed, features.shape[0])
    if measured is None:
        speed_terms = jnp.zeros((features.shape[0], *w_1.shape[::2]), jnp.float32)
    else:
        speed_terms = jnp.einsum("bm,hmn->bhn", measured.astype(jnp.float32), w_1[:, f:])
    return {
        "regions": regions,
        "logit_terms": logit_terms,
        "hidden_terms": hidden_terms,
        "speed_terms": speed_terms,
    }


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
    first = params["heads"][0]["b"].astype(jnp.float32) + terms["speed_terms"][:, None]
    x = jax.nn.relu(jnp.einsum("bkhr,bhrn->bkhn", alpha * mask, hidden_terms) + first)
    x = x.reshape(batch * shape[1], n, -1)
    for p in params["heads"][1:-1]:
        x = jax.nn.relu(layers.stacked_dense(p, x))
    steer_all = layers.stacked_dense(params["heads"][-1], x)[..., 0]
    return steer_all.reshape(batch, shape[1], n), alpha
