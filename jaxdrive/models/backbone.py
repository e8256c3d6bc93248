"""The shared convolutional backbone (paper Table 1): five VALID convs, ReLU after each."""

import jax

from jaxdrive.models import layers
from jaxdrive.ops import conv

# (kernel, stride, output channels) per layer, paper Table 1.
LAYERS = ((5, 2, 24), (5, 2, 36), (5, 2, 48), (3, 1, 64), (3, 1, 64))
OUT_CHANNELS = LAYERS[-1][2]


def layer_output_hw(image_hw):
    """[(H, W)] after each layer for an input of `image_hw` (VALID padding)."""
    h, w = image_hw
    sizes = []
    for kernel, stride, _ in LAYERS:
        h, w = (h - kernel) // stride + 1, (w - kernel) // stride + 1
        sizes.append((h, w))
    return sizes


def layer_shapes(image_hw, in_channels=3):
    """[conv.LayerShape] of the five layers for an input of `image_hw`."""
    shapes, hw, c = [], tuple(image_hw), in_channels
    for i, ((kernel, stride, out), out_hw) in enumerate(zip(LAYERS, layer_output_hw(image_hw), strict=True)):
        shapes.append(conv.LayerShape(hw, c, kernel, stride, out, input_grad=i > 0))
        hw, c = out_hw, out
    return shapes


def output_hw(image_hw):
    """Feature-map size (H, W); a clear error when the image is too small for the backbone."""
    sizes = layer_output_hw(image_hw)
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


def apply(params, images, conv_impl=None):
    """images [B, H, W, 3] -> features [B, H', W', 64] (26 x 68 for 264 x 600).

    conv_impl: one `conv.ALGORITHMS` name per layer; None is 'xla' for all.
    """
    x = images
    conv_impl = conv_impl or ("xla",) * len(LAYERS)
    for p, (_, stride, _), name in zip(params, LAYERS, conv_impl, strict=False):
        x = conv.conv_relu(p, x, stride, name)
    return x
