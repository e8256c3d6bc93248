"""The paper's Table 1 (docs/design.md): the backbone's output size after every layer, for 264 x 600."""

import jax
import jax.numpy as jnp
import pytest

from jaxdrive.models import backbone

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
