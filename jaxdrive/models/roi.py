"""The fixed multi-scale RoI grid (paper §3.4) and Fast R-CNN RoI max pooling (§3.3).

`roi_grid` places the 48 boxes of SPEC §1 in image pixels; `roi_max_pool` pools
them from a feature map with the semantics of torchvision's `ops.roi_pool`
(spatial_scale=1): box ends rounded half away from zero, the box split into
bins with floor/ceil edges, each bin clipped to the map, max over each bin,
0 for an empty bin.

The pooling is vectorised over boxes and bins and has no Python loop at run
time: a bin's max over a range [a, b) is read from a sparse table (range-max
query), max(M_k[a], M_k[b - 2^k]) with k = floor(log2(b - a)), where M_k holds
maxima over windows of 2^k cells. Done along W, then along H; exact, because
max is idempotent.
"""

import numpy as np
import jax.numpy as jnp

BOX_TYPES = ("big_v", "big_h", "medium", "small")

# (height fraction, width fraction, rows, columns) of each box type on the image.
_BOX_LAYOUT = {
    "big_v": (1.0, 0.5, 1, 2),
    "big_h": (0.5, 1.0, 6, 1),
    "medium": (0.5, 0.5, 2, 4),
    "small": (0.5, 0.25, 2, 16),
}


def check_box_types(box_types):
    box_types = tuple(box_types)
    if not box_types:
        raise ValueError(f"box_types is empty: expected a non-empty subset of {BOX_TYPES}")
    unknown = [t for t in box_types if t not in BOX_TYPES]
    if unknown or len(set(box_types)) != len(box_types):
        raise ValueError(
            f"box_types {box_types}: expected distinct names from {BOX_TYPES}"
            + (f", unknown {unknown}" if unknown else "")
        )
    return box_types


def roi_grid(image_hw=(264, 600), box_types=BOX_TYPES):
    """The fixed grid of boxes, float [R, 4] as (x0, y0, x1, y1) in image pixels.

    Types come in the canonical order big_v, big_h, medium, small (whatever the
    order of `box_types`), and row-major (y, then x) within a type. Each type's
    boxes are spaced evenly over the room it has (SPEC §1 [decided]); on a
    264 x 600 image this puts the small boxes on a 30 px stride.
    """
    box_types = check_box_types(box_types)
    height, width = image_hw
    boxes = []
    for name in BOX_TYPES:
        if name not in box_types:
            continue
        fh, fw, rows, cols = _BOX_LAYOUT[name]
        bh, bw = height * fh, width * fw
        ys = np.linspace(0.0, height - bh, rows) if rows > 1 else np.zeros(1)
        xs = np.linspace(0.0, width - bw, cols) if cols > 1 else np.zeros(1)
        boxes += [(x, y, x + bw, y + bh) for y in ys for x in xs]
    return np.asarray(boxes, dtype=np.float32)


def boxes_type_index(box_types=BOX_TYPES):
    """int [R]: the index in BOX_TYPES of each box of `roi_grid(..., box_types)`."""
    box_types = check_box_types(box_types)
    return np.concatenate(
        [np.full(_BOX_LAYOUT[t][2] * _BOX_LAYOUT[t][3], i) for i, t in enumerate(BOX_TYPES)
         if t in box_types]
    )  # fmt: skip


def image_to_feature_boxes(boxes, image_hw, feature_hw):
    """Scales image-pixel boxes [R, 4] to feature-map cells, each axis by feature/image size."""
    sy, sx = feature_hw[0] / image_hw[0], feature_hw[1] / image_hw[1]
    return np.asarray(boxes, np.float32) * np.asarray([sx, sy, sx, sy], np.float32)


def _round_half_away(x):
    return jnp.sign(x) * jnp.floor(jnp.abs(x) + 0.5)


def _bin_edges(start, end, size, bins):
    """Integer bin ranges [lo, hi) per box and bin, clipped to [0, size]: [R, bins] each."""
    start = _round_half_away(start).astype(jnp.int32)
    end = _round_half_away(end).astype(jnp.int32)
    length = jnp.maximum(end - start + 1, 1).astype(jnp.float32)
    bin_size = length / bins
    p = jnp.arange(bins, dtype=jnp.float32)
    lo = jnp.floor(p[None] * bin_size[:, None]).astype(jnp.int32) + start[:, None]
    hi = jnp.ceil((p[None] + 1) * bin_size[:, None]).astype(jnp.int32) + start[:, None]
    return jnp.clip(lo, 0, size), jnp.clip(hi, 0, size)


def _sparse_table(x, axis):
    """Range-max tables along `axis`: [K, ...x.shape], level k = max over 2^k cells."""
    size = x.shape[axis]
    levels = [x]
    width = 1
    while 2 * width <= size:
        prev = levels[-1]
        shifted = jnp.concatenate(
            [jnp.take(prev, jnp.arange(width, size), axis=axis),
             jnp.take(prev, jnp.arange(size - width, size), axis=axis)],
            axis=axis,
        )  # fmt: skip
        levels.append(jnp.maximum(prev, shifted))
        width *= 2
    return jnp.stack(levels)


def _range_level(lo, hi):
    """(k, second start) for range-max queries over [lo, hi); length clamped to >= 1."""
    n = jnp.maximum(hi - lo, 1)
    k = jnp.floor(jnp.log2(n.astype(jnp.float32))).astype(jnp.int32)
    # log2 in float can land a hair below an exact power of two.
    k = jnp.where((2 ** (k + 1)) <= n, k + 1, k)
    return k, jnp.maximum(lo + n - 2**k, lo)


def roi_max_pool(features, boxes, output_size=(4, 4)):
    """Fast R-CNN RoI max pooling.

    Args:
      features: [B, H, W, C] feature map.
      boxes: [R, 4] boxes (x0, y0, x1, y1) in feature-map cells (spatial_scale 1).
      output_size: (bins along H, bins along W).
    Returns:
      [B, R, bins_h, bins_w, C]; 0 in bins that fall outside the map.
    """
    features = jnp.asarray(features)
    boxes = jnp.asarray(boxes, jnp.float32)
    _, height, width, _ = features.shape
    bins_h, bins_w = output_size
    r = boxes.shape[0]
    w_lo, w_hi = _bin_edges(boxes[:, 0], boxes[:, 2], width, bins_w)  # [R, bins_w]
    h_lo, h_hi = _bin_edges(boxes[:, 1], boxes[:, 3], height, bins_h)  # [R, bins_h]

    # Along W: [B, H, R * bins_w, C].
    table_w = _sparse_table(features, axis=2)  # [Kw, B, H, W, C]
    k, second = _range_level(w_lo.ravel(), w_hi.ravel())
    cols = jnp.maximum(table_w[k, :, :, w_lo.ravel()], table_w[k, :, :, second])  # [Q, B, H, C]
    cols = jnp.moveaxis(cols, 0, 2).reshape(features.shape[0], height, r, bins_w, -1)

    # Along H, each box with its own rows: [B, R, bins_h, bins_w, C].
    table_h = _sparse_table(cols, axis=1)  # [Kh, B, H, R, bins_w, C]
    k, second = _range_level(h_lo, h_hi)  # [R, bins_h]
    box = jnp.arange(r)[:, None]
    pooled = jnp.maximum(table_h[k, :, h_lo, box], table_h[k, :, second, box])  # [R, bh, B, bw, C]
    pooled = jnp.moveaxis(pooled, 2, 0)

    empty = (h_hi <= h_lo)[:, :, None] | (w_hi <= w_lo)[:, None, :]  # [R, bins_h, bins_w]
    return jnp.where(empty[None, :, :, :, None], jnp.zeros((), pooled.dtype), pooled)
