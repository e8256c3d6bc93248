"""The fixed RoI grid (docs/design.md) and RoI max pooling against a plain NumPy Fast R-CNN loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrive.models import roi

SIZES = {"big_v": (264, 300), "big_h": (132, 600), "medium": (132, 300), "small": (132, 150)}
COUNTS = {"big_v": 2, "big_h": 6, "medium": 8, "small": 32}


def test_grid_has_48_boxes_by_type_inside_the_image():
    boxes = roi.roi_grid()
    types = roi.boxes_type_index()
    assert boxes.shape == (48, 4)
    for i, name in enumerate(roi.BOX_TYPES):
        sel = boxes[types == i]
        assert len(sel) == COUNTS[name]
        np.testing.assert_allclose(sel[:, 3] - sel[:, 1], SIZES[name][0])
        np.testing.assert_allclose(sel[:, 2] - sel[:, 0], SIZES[name][1])
    assert (boxes[:, :2] >= 0).all() and (boxes[:, 2] <= 600).all() and (boxes[:, 3] <= 264).all()


def test_grid_placement_and_order():
    boxes = roi.roi_grid()
    np.testing.assert_allclose(boxes[:2], [[0, 0, 300, 264], [300, 0, 600, 264]])
    np.testing.assert_allclose(boxes[2:8, 1], np.linspace(0, 132, 6), rtol=1e-6)
    medium = boxes[8:16]
    np.testing.assert_allclose(medium[:, 0], [0, 100, 200, 300] * 2)
    np.testing.assert_allclose(medium[:, 1], [0] * 4 + [132] * 4)
    small = boxes[16:]
    np.testing.assert_allclose(small[:16, 0], np.arange(0, 451, 30))  # the paper's 30 px stride
    np.testing.assert_allclose(small[:, 1], [0] * 16 + [132] * 16)


@pytest.mark.parametrize("dropped", roi.BOX_TYPES)
def test_ablation_drops_exactly_its_type(dropped):
    kept = tuple(t for t in roi.BOX_TYPES if t != dropped)
    boxes = roi.roi_grid((264, 600), kept)
    full, types = roi.roi_grid(), roi.boxes_type_index()
    np.testing.assert_array_equal(boxes, full[types != roi.BOX_TYPES.index(dropped)])
    assert len(boxes) == 48 - COUNTS[dropped]


@pytest.mark.parametrize("box_types", [(), ("big", "small"), ("small", "small")])
def test_bad_box_types_are_clear_errors(box_types):
    with pytest.raises(ValueError, match="box_types"):
        roi.roi_grid((264, 600), box_types)


def _round_half_away(v):
    return int(np.sign(v) * np.floor(abs(v) + 0.5))


def reference_roi_pool(features, boxes, output_size=(4, 4)):
    """torchvision ops.roi_pool (CPU kernel), spatial_scale=1, written as plain loops."""
    b, height, width, c = features.shape
    ph_n, pw_n = output_size
    out = np.zeros((b, len(boxes), ph_n, pw_n, c), features.dtype)
    for i, (x0, y0, x1, y1) in enumerate(np.asarray(boxes, np.float32)):
        sw, sh, ew, eh = (_round_half_away(v) for v in (x0, y0, x1, y1))
        roi_w, roi_h = max(ew - sw + 1, 1), max(eh - sh + 1, 1)
        bin_h = np.float32(roi_h) / np.float32(ph_n)
        bin_w = np.float32(roi_w) / np.float32(pw_n)
        for ph in range(ph_n):
            for pw in range(pw_n):
                hs = min(max(int(np.floor(np.float32(ph) * bin_h)) + sh, 0), height)
                he = min(max(int(np.ceil(np.float32(ph + 1) * bin_h)) + sh, 0), height)
                ws = min(max(int(np.floor(np.float32(pw) * bin_w)) + sw, 0), width)
                we = min(max(int(np.ceil(np.float32(pw + 1) * bin_w)) + sw, 0), width)
                if he <= hs or we <= ws:
                    continue
                out[:, i, ph, pw] = features[:, hs:he, ws:we].max(axis=(1, 2))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_roi_max_pool_equals_reference_on_random_boxes(seed):
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(2, 26, 68, 3)).astype(np.float32)
    x = rng.uniform(-6, 74, (30, 2))
    y = rng.uniform(-4, 30, (30, 2))
    boxes = np.stack([x.min(1), y.min(1), x.max(1), y.max(1)], 1).astype(np.float32)
    boxes[:5, 2] = boxes[:5, 0] - 2  # malformed boxes: forced to one cell
    got = np.asarray(jax.jit(lambda f: roi.roi_max_pool(f, boxes))(features))
    np.testing.assert_array_equal(got, reference_roi_pool(features, boxes))


@pytest.mark.parametrize("seed", range(6))
def test_roi_max_pool_other_map_and_output_sizes(seed):
    # Bin edges are float32 arithmetic in torchvision; computed by XLA's CPU
    # division (not correctly rounded: 7 / 3 one ulp high) some would move a cell.
    rng = np.random.default_rng(100 + seed)
    height, width = (int(v) for v in rng.integers(5, 30, 2))
    output_size = (int(rng.integers(1, 6)), 3)  # a bin count that is no power of two
    features = rng.normal(size=(1, height, width, 2)).astype(np.float32)
    x = rng.uniform(-4, width + 4, (40, 2))
    y = rng.uniform(-4, height + 4, (40, 2))
    boxes = np.stack([x.min(1), y.min(1), x.max(1), y.max(1)], 1).astype(np.float32)
    expected = reference_roi_pool(features, boxes, output_size)
    got = roi.roi_max_pool(features, boxes, output_size)
    np.testing.assert_array_equal(np.asarray(got), expected)


def test_roi_max_pool_on_the_paper_grid():
    rng = np.random.default_rng(3)
    features = rng.normal(size=(1, 26, 68, 4)).astype(np.float32)
    boxes = roi.image_to_feature_boxes(roi.roi_grid(), (264, 600), (26, 68))
    got = np.asarray(roi.roi_max_pool(features, boxes))
    assert got.shape == (1, 48, 4, 4, 4)
    np.testing.assert_array_equal(got, reference_roi_pool(features, boxes))


@pytest.mark.parametrize("grad_rule", roi.GRADS)
def test_roi_max_pool_gradient_reaches_each_bins_maximum(grad_rule):
    rng = np.random.default_rng(4)
    features = rng.normal(size=(1, 9, 11, 2)).astype(np.float32)
    boxes = np.array([[0, 0, 10, 8], [2, 1, 6, 5]], np.float32)
    grad = jax.grad(lambda f: roi.roi_max_pool(f, boxes, (2, 2), grad_rule).sum())(features)
    h, w = roi.bin_edges(boxes, (9, 11), (2, 2))
    expected = np.zeros_like(features)
    for b in range(len(boxes)):
        for (h0, h1), (w0, w1) in ((hb, wb) for hb in h[b] for wb in w[b]):
            window = features[0, h0:h1, w0:w1]
            for c in range(2):
                i, j = np.unravel_index(np.argmax(window[..., c]), window.shape[:2])
                expected[0, h0 + i, w0 + j, c] += 1
    np.testing.assert_array_equal(np.asarray(grad), expected)


def test_traced_boxes_are_a_clear_error():
    features = np.zeros((1, 4, 4, 1), np.float32)
    with pytest.raises(TypeError, match="concrete"):
        jax.jit(roi.roi_max_pool)(features, np.zeros((1, 4), np.float32))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_argmax_gradient_equals_autodiff_where_maxima_are_unique(seed):
    # Random boxes (some malformed, some off the map: empty bins) on random maps.
    rng = np.random.default_rng(200 + seed)
    features = rng.normal(size=(3, 26, 68, 5)).astype(np.float32)
    x = rng.uniform(-6, 74, (30, 2))
    y = rng.uniform(-4, 30, (30, 2))
    boxes = np.stack([x.min(1), y.min(1), x.max(1), y.max(1)], 1).astype(np.float32)
    boxes[:5, 2] = boxes[:5, 0] - 2
    weights = rng.normal(size=(3, 30, 4, 4, 5)).astype(np.float32)

    def value_and_grad(rule):
        loss = lambda f: jnp.sum(roi.roi_max_pool(f, boxes, (4, 4), rule) * weights)  # noqa: E731
        return jax.jit(jax.value_and_grad(loss))(features)

    (v0, g0), (v1, g1) = value_and_grad("autodiff"), value_and_grad("argmax")
    assert v0 == v1
    g0, g1 = np.asarray(g0), np.asarray(g1)
    assert np.count_nonzero(g0) > 100
    np.testing.assert_allclose(g1, g0, rtol=0, atol=1e-5 * np.abs(g0).max())  # the sums' order differs


def test_argmax_gradient_gives_a_tied_bin_to_one_cell():
    features = np.zeros((1, 4, 4, 1), np.float32)
    features[0, 1:3, 1:3, 0] = 2.0  # four cells share the bin's maximum
    boxes = np.array([[0, 0, 3, 3]], np.float32)
    split = np.asarray(jax.grad(lambda f: roi.roi_max_pool(f, boxes, (1, 1)).sum())(features))
    one = np.asarray(jax.grad(lambda f: roi.roi_max_pool(f, boxes, (1, 1), "argmax").sum())(features))
    assert split.sum() == one.sum() == 1.0
    assert np.count_nonzero(split) == 4 and np.count_nonzero(one) == 1
    assert features[np.nonzero(one)] == 2.0


def test_unknown_grad_rule_is_a_clear_error():
    with pytest.raises(ValueError, match="grad='fast'"):
        roi.roi_max_pool(np.zeros((1, 4, 4, 1), np.float32), np.zeros((1, 4), np.float32), grad="fast")
