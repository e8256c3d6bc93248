"""The shared convolutional backbone (paper Table 1): five VALID convs, ReLU after each.

A lever, `layer_pads`: the last two (3 x 3, stride 1) may pad to keep layer 3's grid.
"""

import jax
import jax.numpy as jnp

from jaxdrive.models import layers
from jaxdrive.ops import conv

# (kernel, stride, output channels) per layer, paper Table 1.
LAYERS = ((5, 2, 24), (5, 2, 36), (5, 2, 48), (3, 1, 64), (3, 1, 64))
OUT_CHANNELS = LAYERS[-1][2]


TAIL_PADDINGS = ("valid", "same")


def layer_pads(tail_padding="valid"):
    """Zero padding (cells on each side) before each layer: none for 'valid' (the paper's
    VALID convolutions), or for 'same' (k - 1) // 2 before the stride-1 layers 4 and 5, which
    then keep layer 3's grid (8 x 22 at 88 x 200, against 4 x 18)."""
    if tail_padding not in TAIL_PADDINGS:
        raise ValueError(f"config.model.tail_padding={tail_padding!r}: expected one of {TAIL_PADDINGS}")
    same = tail_padding == "same"
    return tuple((kernel - 1) // 2 if same and stride == 1 else 0 for kernel, stride, _ in LAYERS)


def _pads(pads):
    return layer_pads() if pads is None else tuple(pads)


def pad_cells(x, pad):
    """x [B, H, W, C] with `pad` zero cells on each side of H and W (as it is for pad 0)."""
    return jnp.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0))) if pad else x


def layer_output_hw(image_hw, pads=None):
    """[(H, W)] after each layer for an input of `image_hw` (VALID, after `layer_pads`' padding)."""
    h, w = image_hw
    sizes = []
    for (kernel, stride, _), pad in zip(LAYERS, _pads(pads), strict=True):
        h, w = (h + 2 * pad - kernel) // stride + 1, (w + 2 * pad - kernel) // stride + 1
        sizes.append((h, w))
    return sizes


def layer_shapes(image_hw, in_channels=3, pads=None):
    """[conv.LayerShape] of the five layers for an input of `image_hw` (each its padded input)."""
    shapes, hw, c = [], tuple(image_hw), in_channels
    pads = _pads(pads)
    sizes = layer_output_hw(image_hw, pads)
    for i, ((kernel, stride, out), out_hw, pad) in enumerate(zip(LAYERS, sizes, pads, strict=True)):
        padded = (hw[0] + 2 * pad, hw[1] + 2 * pad)
        shapes.append(conv.LayerShape(padded, c, kernel, stride, out, input_grad=i > 0))
        hw, c = out_hw, out
    return shapes


def output_hw(image_hw, pads=None):
    """Feature-map size (H, W); a clear error when the image is too small for the backbone."""
    sizes = layer_output_hw(image_hw, pads)
    if min(min(s) for s in sizes) < 1:
        raise ValueError(
            f"model.image_hw={tuple(image_hw)} is too small for the backbone "
            f"(layer sizes {sizes}); expected at least 61 x 61 pixels, the paper uses (264, 600)"
        )
    return sizes[-1]


def init(key, in_channels=3):
    keys = jax.random.split(key, len(LAYERS))
    params, c = [], in_channels
    for k, (kernel, _, out) in zip(keys, LAYERS, strict=False):
        params.append(layers.init_conv(k, kernel, c, out))
        c = out
    return params


def apply(params, images, conv_impl=None, pads=None):
    """images [B, H, W, 3] -> features [B, H', W', 64] (26 x 68 for 264 x 600).

    conv_impl: one `conv.ALGORITHMS` name per layer; None is 'xla' for all.
    pads: `layer_pads`, zero padding before each layer; None is none (the paper).
    """
    x = images
    conv_impl = conv_impl or ("xla",) * len(LAYERS)
    for p, (_, stride, _), name, pad in zip(params, LAYERS, conv_impl, _pads(pads), strict=False):
        x = conv.conv_relu(p, pad_cells(x, pad), stride, name)
    return x
