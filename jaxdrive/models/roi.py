"""The fixed multi-scale RoI grid (paper §3.4) and Fast R-CNN RoI max pooling (§3.3).

`roi_grid` places the 48 boxes of docs/design.md ("The RoI grid") in image pixels; `roi_max_pool` pools
them from a feature map with the semantics of torchvision's `ops.roi_pool`
(spatial_scale=1): box ends rounded half away from zero, the box split into
bins with floor/ceil edges, each bin clipped to the map, max over each bin,
0 for an empty bin.

The boxes are fixed, so the bin edges are computed once in NumPy (`bin_edges`)
and the pool is static slices and gathers: a bin's max over a range [a, b) is
max(M_k[a], M_k[b - 2^k]) with k = floor(log2(b - a)), where M_k holds maxima
over windows of 2^k cells (a range-max query). Done along W, then along H;
exact, because max is idempotent.

Its gradient (`grad`, `model.roi_grad`): 'autodiff' differentiates those max
trees (JAX's max splits a tie evenly); 'argmax' carries each window's argmax
cell through the same trees in the forward pass and, backward, adds each bin's
gradient to its one argmax cell (torchvision's and Fast R-CNN's rule), one
scatter into the map instead of a pad and select per tree level: the same
gradient where a bin's maximum is unique, x1.4 faster at 264 x 600.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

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
    boxes are spaced evenly over the room it has (where the paper is silent: docs/design.md); on a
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


GRADS = ("autodiff", "argmax")


def roi_max_pool(features, boxes, output_size=(4, 4), grad="autodiff"):
    """Fast R-CNN RoI max pooling over fixed boxes.

    Args:
      features: [B, H, W, C] feature map.
      boxes: [R, 4] boxes (x0, y0, x1, y1) in feature-map cells (spatial_scale 1),
        concrete (a NumPy array): the bins are planned when tracing.
      output_size: (bins along H, bins along W).
      grad: how the gradient is taken, one of GRADS (module docstring).
    Returns:
      [B, R, bins_h, bins_w, C]; 0 in bins that fall outside the map.
    """
    if isinstance(boxes, jax.core.Tracer):
        raise TypeError("roi_max_pool: boxes must be concrete (NumPy), not traced")
    if grad not in GRADS:
        raise ValueError(f"roi_max_pool: grad={grad!r}: expected one of {GRADS}")
    plan = _Plan(np.asarray(boxes, np.float32), features.shape, tuple(output_size))
    if grad == "autodiff":
        return _pool(plan, features)[0]
    return _pool_argmax(plan, features)


class _Plan:
    """The static bins of `boxes` on a map of `shape`: hashable, for custom_vjp."""

    def __init__(self, boxes, shape, output_size):
        self.boxes, self.shape, self.output_size = boxes, tuple(shape), output_size
        self._key = (boxes.tobytes(), self.shape, output_size)

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, _Plan) and self._key == other._key


def _pool(plan, features, with_index=False):
    """(pooled [B, R, bins_h, bins_w, C], argmax cell h * W + w [R * bins_h * bins_w, B, C] or None).

    The argmax cell is -1 for an empty bin; among tied cells it is one of them.
    """
    boxes, output_size = plan.boxes, plan.output_size
    batch, height, width, channels = features.shape
    h_edges, w_edges = bin_edges(boxes, (height, width), output_size)
    r, bins_h, bins_w = len(boxes), output_size[0], output_size[1]
    empty = (h_edges[:, :, None, 1] <= h_edges[:, :, None, 0]) | (
        w_edges[:, None, :, 1] <= w_edges[:, None, :, 0]
    )  # [R, bins_h, bins_w]
    # An empty bin reads one valid cell here and is zeroed at the end.
    h_edges = _nonempty(h_edges, height)
    w_edges = _nonempty(w_edges, width)

    # The map as [H, W, B, C], so every gather moves whole [B, C] planes.
    x = jnp.transpose(features, (1, 2, 0, 3))
    cell = None
    if with_index:
        cell = np.arange(height * width, dtype=np.int32).reshape(height, width, 1, 1)
        cell = jnp.broadcast_to(jnp.asarray(cell), x.shape)
    # Along W, once per distinct column range: [H, Qw, B, C].
    w_ranges, w_index = np.unique(w_edges.reshape(-1, 2), axis=0, return_inverse=True)
    w_len = w_ranges[:, 1] - w_ranges[:, 0]
    levels = _window_maxima((x, cell), 1, int(np.floor(np.log2(w_len.max()))))
    cols, cols_cell = _range_max(levels, w_ranges[:, 0], w_ranges[:, 1], axis=1)

    # Along H, per (box, bin_h, bin_w): rows of (box, bin_h) in column (box, bin_w).
    qw = np.broadcast_to(w_index.reshape(r, 1, bins_w), (r, bins_h, bins_w)).ravel()
    lo = np.broadcast_to(h_edges[:, :, None, 0], (r, bins_h, bins_w)).ravel()
    hi = np.broadcast_to(h_edges[:, :, None, 1], (r, bins_h, bins_w)).ravel()
    levels = _window_maxima((cols, cols_cell), 0, int(np.floor(np.log2((hi - lo).max()))))
    n_cols = cols.shape[1]

    def flat(t):
        return None if t is None else t.reshape(t.shape[0] * n_cols, batch, channels)

    levels = [(flat(v), flat(i)) for v, i in levels]
    pooled, index = _range_max(levels, lo, hi, axis=0, stride=n_cols, offset=qw)
    if empty.any():
        where_empty = jnp.asarray(empty.reshape(-1))[:, None, None]
        pooled = jnp.where(where_empty, jnp.zeros((), pooled.dtype), pooled)
        if index is not None:
            index = jnp.where(where_empty, -1, index)
    pooled = pooled.reshape(r, bins_h, bins_w, batch, channels)
    return jnp.transpose(pooled, (3, 0, 1, 2, 4)), index


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _pool_argmax(plan, features):
    return _pool(plan, features)[0]


def _pool_argmax_fwd(plan, features):
    pooled, index = _pool(plan, features, with_index=True)
    return pooled, index


def _pool_argmax_bwd(plan, index, g):
    """Each bin's gradient added to its argmax cell: one scatter into the NHWC map."""
    batch, height, width, channels = plan.shape
    g = jnp.transpose(g, (1, 2, 3, 0, 4)).reshape(index.shape)  # [bins, B, C], as `index`
    b = jnp.arange(batch, dtype=jnp.int32)[None, :, None]
    c = jnp.arange(channels, dtype=jnp.int32)[None, None, :]
    size = batch * height * width * channels
    target = jnp.where(index >= 0, (b * (height * width) + index) * channels + c, size)  # empty: dropped
    grad = jnp.zeros(size, g.dtype).at[target.reshape(-1)].add(g.reshape(-1), mode="drop")
    return (grad.reshape(plan.shape),)


_pool_argmax.defvjp(_pool_argmax_fwd, _pool_argmax_bwd)


def bin_edges(boxes, feature_hw, output_size=(4, 4)):
    """The bins of each box: (h [R, bins_h, 2], w [R, bins_w, 2]) int32 [lo, hi) cell ranges.

    Clipped to the map, exactly as torchvision's roi_pool computes them in
    float32. NumPy, not XLA: XLA's CPU division is not correctly rounded
    (7 / 3 comes out one ulp high), which would move some edges by a cell.
    """
    boxes = np.asarray(boxes, np.float32)
    height, width = feature_hw

    def edges(start, end, size, bins):
        start = (np.sign(start) * np.floor(np.abs(start) + np.float32(0.5))).astype(np.int32)
        end = (np.sign(end) * np.floor(np.abs(end) + np.float32(0.5))).astype(np.int32)
        bin_size = np.maximum(end - start + 1, 1).astype(np.float32) / np.float32(bins)
        p = np.arange(bins, dtype=np.float32)
        lo = np.floor(p[None] * bin_size[:, None]).astype(np.int32) + start[:, None]
        hi = np.ceil((p[None] + 1) * bin_size[:, None]).astype(np.int32) + start[:, None]
        return np.stack([np.clip(lo, 0, size), np.clip(hi, 0, size)], axis=-1)

    bins_h, bins_w = output_size
    return (
        edges(boxes[:, 1], boxes[:, 3], height, bins_h),
        edges(boxes[:, 0], boxes[:, 2], width, bins_w),
    )


def range_max_plan(lo, hi, stride=1, offset=0):
    """The lookups of static range maxima [lo, hi) (int [Q], hi > lo) in a doubling-window table.

    Range q is max(M_k[lo], M_k[hi - 2^k]), k = floor(log2(hi - lo)); the
    queries are grouped by k. Returns ([(k, first [n], second [n])] with the
    table indices i * stride + offset, and `order` [Q]: where each query lands
    in the concatenated groups, to put them back in order). Shared with the
    PyTorch reference of `make bench`.
    """
    offset = np.broadcast_to(offset, lo.shape)
    k = np.floor(np.log2(hi - lo)).astype(np.int64)
    groups, order, done = [], np.empty(len(lo), np.int64), 0
    for level in np.unique(k):
        sel = np.nonzero(k == level)[0]
        first = lo[sel] * stride + offset[sel]
        second = (hi[sel] - 2**level) * stride + offset[sel]
        groups.append((int(level), first, second))
        order[sel] = np.arange(done, done + len(sel))
        done += len(sel)
    return groups, order


def _nonempty(edges, size):
    lo = np.minimum(edges[..., 0], size - 1)
    return np.stack([lo, np.maximum(edges[..., 1], lo + 1)], axis=-1)


def _max(a, b):
    """Elementwise max of (value, cell-or-None) pairs; a tie keeps a's cell."""
    (va, ia), (vb, ib) = a, b
    if ia is None:
        return jnp.maximum(va, vb), None
    keep = va >= vb
    return jnp.where(keep, va, vb), jnp.where(keep, ia, ib)


def _window_maxima(x, axis, max_level):
    """[M_0, ..., M_L]: M_k[i] = max of x[i : i + 2^k] along `axis`, by static slices.

    x and each M_k are (value, argmax cell or None) pairs.
    """
    levels = [x]
    for k in range(max_level):
        prev, step = levels[-1], 2**k
        n = prev[0].shape[axis]

        def part(lo, hi, prev=prev):
            return tuple(None if t is None else lax.slice_in_dim(t, lo, hi, axis=axis) for t in prev)

        levels.append(_max(part(0, n - step), part(step, n)))
    return levels


def _range_max(levels, lo, hi, axis, stride=1, offset=0):
    """Max over static ranges [lo, hi) (int [Q], hi > lo) along `axis`, stacked there.

    Each range is two lookups in one level of `levels` (see range_max_plan).
    With `stride` and `offset` (int [Q]) the table is read at i * stride + offset
    (a [rows * columns] flattened table, one column per query). Levels and the
    result are (value, argmax cell or None) pairs.
    """
    groups, order = range_max_plan(lo, hi, stride, offset)

    def take(pair, index):
        return tuple(None if t is None else jnp.take(t, index, axis=axis) for t in pair)

    def stack(parts):
        return jnp.concatenate(parts, axis=axis) if len(parts) > 1 else parts[0]

    parts = [_max(take(levels[level], first), take(levels[level], second)) for level, first, second in groups]
    out = [stack([p[0] for p in parts]), None if parts[0][1] is None else stack([p[1] for p in parts])]
    if (order != np.arange(len(order))).any():
        out = list(take(out, order))
    return tuple(out)


def box_coverage(boxes_image, image_hw, boxes_hw=None):
    """bool [R, H, W]: pixel (y, x) is covered by box (x0, y0, x1, y1) when its centre is inside.

    image_hw: the (H, W) grid of pixels (or cells); boxes_hw: the (height, width) of the
    image the boxes are given in, when it is not that grid (they are scaled onto it).
    """
    height, width = image_hw
    if boxes_hw is not None:
        boxes_image = np.asarray(boxes_image) * np.asarray([width / boxes_hw[1], height / boxes_hw[0]] * 2)
    ys = np.arange(height)[None, :, None] + 0.5
    xs = np.arange(width)[None, None, :] + 0.5
    b = np.asarray(boxes_image, np.float64)[:, :, None, None]
    return (xs >= b[:, 0]) & (xs < b[:, 2]) & (ys >= b[:, 1]) & (ys < b[:, 3])
