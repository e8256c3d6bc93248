"""Measures of where each attention head looks, checkable against the simulator's ground truth.

Pure NumPy over arrays: attention weights alpha [N, R] of one head on N
frames, the boxes' centres in the frame (x, y in [0, 1], x to the right, y
down), and, where the simulator gives them, per-box hits of a target and the
next junction's position in the frame. docs/design.md ("What the attention
shows") states each measure and each claim's pass line; `claims` applies them.

- entropy: mean per-frame entropy H(alpha) in nats (log 48 = 3.87 is uniform);
- input_dependence: H(mean alpha) - mean H(alpha), the mutual information
  between the frame and the attended box: 0 when every frame gets the same
  weights, whatever their sharpness;
- top_share: the share of frames whose top box is the head's most common top box;
- centroid (x, y) and spread: the alpha-weighted mean of the box centres per
  frame, and the alpha-weighted standard deviation around it (the size of the
  attended area, in frame widths/heights);
- pointing: the share of frames whose top box hits the target, beside chance
  (the share of boxes that hit, per frame) and the best constant box (the one
  box that hits most often over the same frames), and the attention's hit
  rate on the frames where that best constant box misses.
"""

import numpy as np

from jaxdrive.evaluation.frame_stats import mean_ci


def entropy(alpha):
    """Per-row entropy of weights [..., R] in nats: [...]."""
    a = np.asarray(alpha, np.float64)
    return -np.sum(a * np.log(np.maximum(a, 1e-12)), axis=-1)


def box_centres(boxes_image, image_hw):
    """[R, 2] (x, y) centres of boxes [R, 4] (x0, y0, x1, y1 in px of an image_hw image), in [0, 1]."""
    b = np.asarray(boxes_image, np.float64)
    h, w = image_hw
    return np.stack([(b[:, 0] + b[:, 2]) / 2 / w, (b[:, 1] + b[:, 3]) / 2 / h], -1)


def centroid_and_spread(alpha, centres):
    """alpha [N, R], centres [R, 2] -> (centroid [N, 2], spread [N]): weighted mean and std of the centres."""
    a = np.asarray(alpha, np.float64)
    a = a / a.sum(-1, keepdims=True)
    centroid = a @ centres
    d2 = ((centres[None] - centroid[:, None]) ** 2).sum(-1)
    return centroid, np.sqrt((a * d2).sum(-1))


def top_boxes(alpha):
    """[N] index of each frame's most attended box (the first on a tie)."""
    return np.argmax(np.asarray(alpha), axis=-1)


def head_summary(alpha, centres):
    """The scene-free measures of one head on N frames: a JSON-ready dict (see the module docstring)."""
    alpha = np.asarray(alpha, np.float64)
    n = len(alpha)
    if n == 0:
        return {"frames": 0}
    h = entropy(alpha)
    top = top_boxes(alpha)
    counts = np.bincount(top, minlength=alpha.shape[-1])
    centroid, spread = centroid_and_spread(alpha, centres)
    return {
        "frames": int(n),
        "entropy": mean_ci(h),
        "input_dependence": float(entropy(alpha.mean(0)) - h.mean()),
        "top_share": float(counts.max() / n),
        "most_common_top_box": int(counts.argmax()),
        "boxes_on_top": int((counts > 0).sum()),
        "centroid_x": mean_ci(centroid[:, 0]),
        "centroid_y": mean_ci(centroid[:, 1]),
        "centroid_x_std": float(centroid[:, 0].std()),
        "centroid_y_std": float(centroid[:, 1].std()),
        "spread": mean_ci(spread),
    }


def pointing(top, hits, valid):
    """The pointing game of one head: top [N] boxes, hits bool [N, R], valid bool [N] frames that count.

    Returns {frames, attention, chance, best_constant_box, best_constant,
    constant_misses (frames where the best constant box misses),
    attention_where_constant_misses}, rates as mean_ci dicts.
    """
    hits = np.asarray(hits, bool)[valid]
    top = np.asarray(top)[valid]
    if len(top) == 0:
        return {"frames": 0}
    hit = hits[np.arange(len(top)), top].astype(np.float64)
    per_box = hits.mean(0)
    best = int(per_box.argmax())
    misses = ~hits[:, best]
    return {
        "frames": int(len(top)),
        "attention": mean_ci(hit),
        "chance": mean_ci(hits.mean(-1)),
        "best_constant_box": best,
        "best_constant": mean_ci(hits[:, best].astype(np.float64)),
        "constant_misses": int(misses.sum()),
        "attention_where_constant_misses": mean_ci(hit[misses]) if misses.any() else None,
    }


def mass_on(alpha, box_mask):
    """[N] the share of each frame's attention on the boxes of box_mask bool [N, R]."""
    return (np.asarray(alpha, np.float64) * box_mask).sum(-1)


def correlation(x, y):
    """Pearson correlation of two [N] arrays, with a 95% interval by Fisher's z (None below 4 points)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    n = len(x)
    if n < 4 or x.std() == 0 or y.std() == 0:
        return {"r": None if n < 4 else 0.0, "ci95": None, "n": int(n)}
    r = float(np.clip(np.corrcoef(x, y)[0, 1], -0.999999, 0.999999))
    z, half = np.arctanh(r), 1.96 / np.sqrt(n - 3)
    return {"r": r, "ci95": [float(np.tanh(z - half)), float(np.tanh(z + half))], "n": int(n)}


def slope(y, x):
    """The least-squares slope of y on x ([N] each): how far y moves per unit of x (0 below 2 points)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 2 or x.var() == 0:
        return 0.0
    return float(((x - x.mean()) * (y - y.mean())).mean() / x.var())
