"""Saliency baselines for the attention, each pooled into the model's 48 boxes.

- gradient saliency: |d steer / d image| summed over the colour channels;
- Grad-CAM (Selvaraju et al. 2017) on the last conv layer, for the signed steer;
- VisualBackProp (Bojarski et al. 2016): each conv layer's channel-averaged
  map, from the deepest, scaled up by a deconvolution of ones with that
  layer's kernel and stride and multiplied point-wise into the layer below.

Maps are per head ([B, heads, H, W] at the model's input size); VisualBackProp
reads no gradient, so its map is the same for every head.
"""

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxdrive import commands as commands_lib
from jaxdrive.models import backbone, driving_model, roi
from jaxdrive.ops import xla_conv


def conv_activations(backbone_params, images, pads=None):
    """Every backbone layer's maps after its ReLU: [[B, h_l, w_l, C_l]] for the 5 layers.

    pads: the spec's `backbone_pads` (None: none, the paper's)."""
    x, out = images, []
    pads = pads or backbone.layer_pads()
    for p, (_, stride, _), pad in zip(backbone_params, backbone.LAYERS, pads, strict=True):
        x = jax.nn.relu(xla_conv.conv(p, backbone.pad_cells(x, pad), stride))
        out.append(x)
    return out


def _per_head_vjp(fn, x):
    """d steer_h / d x for every head h: [B, heads, *x.shape[1:]]."""
    steer_all, vjp = jax.vjp(fn, x)
    eye = jnp.eye(steer_all.shape[-1], dtype=steer_all.dtype)
    grads = jax.vmap(lambda e: vjp(jnp.broadcast_to(e, steer_all.shape))[0])(eye)
    return jnp.moveaxis(grads, 0, 1)


def gradient_saliency(spec, params, images):
    """|d steer_h / d image| summed over channels: [B, heads, H, W]."""
    commands = jnp.full(images.shape[:1], 2, jnp.int32)

    def steer_all(x):
        return driving_model.apply(spec, params, x, commands)["steer_all"]

    return jnp.abs(_per_head_vjp(steer_all, images)).sum(-1)


def grad_cam_maps(features, grads):
    """Grad-CAM from maps A [B, h, w, C] and d steer / d A [B, heads, h, w, C]: [B, heads, h, w].

    Channel weights are the spatial means of the gradient; the map is the
    ReLU of the weighted sum of the channels.
    """
    weights = grads.mean(axis=(2, 3))  # [B, heads, C]
    return jax.nn.relu(jnp.einsum("bhc,byxc->bhyx", weights, features))


def grad_cam(spec, params, images):
    """Grad-CAM on the last conv layer for each head's signed steer, at the input size [B, heads, H, W]."""
    commands = jnp.full(images.shape[:1], 2, jnp.int32)
    features = driving_model.backbone_features(spec, params, images).astype(jnp.float32)

    def steer_all(a):
        speed = driving_model.explain_speed(spec, a.shape[0])
        return driving_model.apply_from_features(spec, params, a, commands, speed=speed)["steer_all"]

    cams = grad_cam_maps(features, _per_head_vjp(steer_all, features))
    return jax.image.resize(cams, (*cams.shape[:2], *spec.image_hw), "bilinear")


def deconv_ones(x, kernel, stride, out_hw):
    """Transposed VALID conv with a k x k kernel of ones: [B, h, w] -> [B, *out_hw].

    Output (i * stride + a, j * stride + c) gets x[i, j] for a, c in [0, k);
    (h - 1) * stride + k rows and columns, zero-padded at the bottom and right
    up to the size the forward conv started from (VALID drops a remainder).
    """
    y = lax.conv_general_dilated(
        x[..., None],
        jnp.ones((kernel, kernel, 1, 1), x.dtype),
        (1, 1),
        [(kernel - 1, kernel - 1)] * 2,
        lhs_dilation=(stride, stride),
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
    )[..., 0]
    return jnp.pad(y, ((0, 0), (0, out_hw[0] - y.shape[1]), (0, out_hw[1] - y.shape[2])))


def visual_backprop_maps(activations, image_hw, layer_specs=backbone.LAYERS, pads=None):
    """VisualBackProp mask [B, H, W] in [0, 1] from the conv layers' maps (shallowest first).

    pads: the zero padding before each layer (None: none); a padded layer's
    deconvolution is cropped back to the layer's unpadded input."""
    averaged = [a.mean(-1) for a in activations]
    sizes = [tuple(image_hw)] + [a.shape[1:3] for a in averaged]
    pads = pads or (0,) * len(layer_specs)
    mask = averaged[-1]
    for level in range(len(averaged) - 1, -1, -1):
        kernel, stride, _ = layer_specs[level]
        pad, (h, w) = pads[level], sizes[level]
        mask = deconv_ones(mask, kernel, stride, (h + 2 * pad, w + 2 * pad))[:, pad : pad + h, pad : pad + w]
        if level > 0:
            mask = mask * averaged[level - 1]
    lo = mask.min(axis=(1, 2), keepdims=True)
    hi = mask.max(axis=(1, 2), keepdims=True)
    return (mask - lo) / jnp.maximum(hi - lo, 1e-12)


def visual_backprop(spec, params, images):
    """VisualBackProp of the backbone, the same map for every head: [B, heads, H, W]."""
    pads = spec.backbone_pads
    acts = conv_activations(params["backbone"], images.astype(jnp.dtype(spec.compute_dtype)), pads)
    mask = visual_backprop_maps([a.astype(jnp.float32) for a in acts], spec.image_hw, pads=pads)
    return jnp.broadcast_to(mask[:, None], (mask.shape[0], commands_lib.NUM_HEADS, *mask.shape[1:]))


def box_means(boxes_image, image_hw):
    """float32 [R, H, W]: each box's pixel indicator over its pixel count (roi.box_coverage)."""
    cover = roi.box_coverage(boxes_image, image_hw).astype(np.float32)
    return cover / np.maximum(cover.sum(axis=(1, 2), keepdims=True), 1.0)


def pool_to_boxes(maps, means):
    """maps [B, heads, H, W] -> [B, heads, R]: the mean of each map over each box's pixels."""
    return jnp.einsum("bhyx,ryx->bhr", maps, jnp.asarray(means))


def box_scores(spec, params, images, means):
    """Each baseline's map pooled into the boxes: {name: [B, heads, R]} (BASELINES).

    means: box_means(spec.boxes_image, spec.image_hw).
    """
    return {name: pool_to_boxes(fn(spec, params, images), means) for name, fn in BASELINES.items()}


BASELINES = {"gradient": gradient_saliency, "grad_cam": grad_cam, "visual_backprop": visual_backprop}
