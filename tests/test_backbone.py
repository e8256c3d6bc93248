"""The paper's Table 1 (docs/design.md): the backbone's output size after every layer, for 264 x 600."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive.models import backbone
from jaxdrive.ops import conv

# (W, H, C) per layer, as the paper's Table 1 writes them.
TABLE_1 = [(298, 130, 24), (147, 63, 36), (72, 30, 48), (70, 28, 64), (68, 26, 64)]


@pytest.mark.parametrize("layer", range(5))
def test_table_1_row(layer):
    params = backbone.init(jax.random.PRNGKey(0))
    images = jax.ShapeDtypeStruct((2, 264, 600, 3), jnp.float32)
    out = jax.eval_shape(lambda p, x: backbone.apply(p[: layer + 1], x), params, images)
    w, h, c = TABLE_1[layer]
    assert out.shape == (2, h, w, c)
    assert backbone.layer_output_hw((264, 600))[layer] == (h, w)


def test_too_small_image_is_a_clear_error():
    with pytest.raises(ValueError, match=r"image_hw=\(40, 40\) is too small"):
        backbone.output_hw((40, 40))


def test_same_tail_padding_keeps_layer_3s_grid_and_is_a_valid_conv_of_the_padded_input():
    pads = backbone.layer_pads("same")
    assert pads == (0, 0, 0, 1, 1) and backbone.layer_pads("valid") == (0,) * 5
    sizes = backbone.layer_output_hw((88, 200), pads)
    assert sizes[2] == sizes[3] == sizes[4] == (8, 22)
    assert backbone.layer_output_hw((88, 200))[-1] == (4, 18)
    assert [s.in_hw for s in backbone.layer_shapes((88, 200), pads=pads)][3:] == [(10, 24), (10, 24)]
    params = backbone.init(jax.random.PRNGKey(0))
    images = jax.random.uniform(jax.random.PRNGKey(1), (2, 88, 200, 3))
    out = backbone.apply(params, images, pads=pads)
    assert out.shape == (2, 8, 22, 64)
    x = backbone.apply(params[:3], images)
    for p in params[3:]:
        x = conv.conv_relu(p, jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0))), 1)
    np.testing.assert_allclose(out, x, rtol=1e-6)
    # The border cells see the zero padding, the inner ones what VALID sees.
    np.testing.assert_allclose(out[:, 2:-2, 2:-2], backbone.apply(params, images), rtol=1e-5, atol=1e-6)


def test_unknown_tail_padding_is_a_clear_error():
    with pytest.raises(ValueError, match=r"tail_padding='reflect'.*expected one of"):
        backbone.layer_pads("reflect")
