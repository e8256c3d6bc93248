"""Attention maps and the picture of the paper's Figure 5."""

import numpy as np
import pytest

from experiments import default
from jaxdrive import models
from jaxdrive.evaluation import explain
from jaxdrive.models import roi

IMAGE_HW = (264, 600)


@pytest.mark.parametrize("box", [0, 5, 12, 30, 47])
def test_one_hot_alpha_maps_to_its_box(box):
    boxes = roi.roi_grid()
    alpha = np.zeros(len(boxes), np.float32)
    alpha[box] = 1.0
    amap = explain.attention_map(alpha, boxes, IMAGE_HW)
    x0, y0, x1, y1 = boxes[box]
    ys, xs = np.mgrid[0 : IMAGE_HW[0], 0 : IMAGE_HW[1]] + 0.5
    indicator = (xs >= x0) & (xs < x1) & (ys >= y0) & (ys < y1)
    np.testing.assert_array_equal(amap, indicator.astype(np.float32))


def test_map_sums_what_the_covering_boxes_carry():
    boxes = roi.roi_grid()
    alpha = np.random.default_rng(0).dirichlet(np.ones(len(boxes))).astype(np.float32)
    amap = explain.attention_map(alpha, boxes, IMAGE_HW)
    for y, x in [(0, 0), (131, 299), (132, 300), (263, 599), (60, 455), (200, 31)]:
        covering = [(x0 <= x + 0.5 < x1) and (y0 <= y + 0.5 < y1) for x0, y0, x1, y1 in boxes]
        np.testing.assert_allclose(amap[y, x], alpha[np.asarray(covering)].sum(), rtol=1e-5)
    # Every pixel is covered by exactly one big_v box, and by boxes of each other type too.
    assert (amap > 0).all()


def test_figure5_has_one_panel_per_scene_and_command():
    boxes = roi.roi_grid()
    frames = np.random.default_rng(1).integers(0, 255, (2, 88, 200, 3), dtype=np.uint8)
    alpha = np.random.default_rng(2).dirichlet(np.ones(48), size=(2, 4))
    fig = explain.figure5(frames, alpha, np.zeros((2, 4)), boxes, IMAGE_HW, scale=0.25)
    assert fig.size == (4 * 150, 18 + 2 * 66)


def test_unreadable_image_is_a_clear_error(tmp_path):
    bad = tmp_path / "frame.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(ValueError, match="frame.png: not a readable image"):
        explain.load_image_as_frame(bad)


def test_episode_gif_is_wide_enough_to_read_the_boxes(tmp_path):
    from PIL import Image

    spec = models.spec_from_config(default.get_config().model, measure_conv=False)
    frames = np.zeros((3, 88, 200, 3), np.uint8)
    alpha = np.full((3, spec.num_regions), 1.0 / spec.num_regions)
    alpha[:, 5] = 1.0
    path = explain.episode_gif(
        tmp_path / "drive.gif", frames, alpha, [2, 3, 4], [0.0, 0.1, -0.1], spec.boxes_image, spec.image_hw
    )
    with Image.open(path) as gif:
        assert gif.size == (400, 176) and gif.n_frames == 3
