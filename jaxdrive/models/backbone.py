"""The shared convolutional backbone (paper Table 1): five VALID convs, ReLU after each."""

import jax

from jaxdrive.models import layers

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


def apply(params, images):
    """images [B, H, W, 3] -> features [B, H', W', 64] (26 x 68 for 264 x 600)."""
    x = images
    for p, (_, stride, _) in zip(params, LAYERS, strict=False):
        x = jax.nn.relu(layers.conv(p, x, stride))
    return x
