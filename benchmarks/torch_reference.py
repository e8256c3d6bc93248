"""The paper's model in PyTorch, parameter for parameter the JAX one (for `make bench` only).

Same backbone (five VALID convs, ReLU), same fixed 48-box RoI max pool with
torchvision `roi_pool` semantics (bin edges from the static grid, range maxima
as in the JAX `roi_max_pool`), same per-command joint attention and
stacked Dense 512-128-50-10-1 heads, same one-hot head selection. Regions are
flattened as (bin_h, bin_w, C) like the JAX model, so `load_jax_params` copies
a JAX parameter pytree in and the two give the same steering.

It is written to be a fair rival, as a PyTorch user would tune it: the bench
runs it channels_last (oneDNN's fast convolution layout, x1.6-1.8 over NCHW
here), and the pool is a few tensor ops with indexed backward kernels (the
first version, one slice per bin, made training 35% slower).

PyTorch is an optional `bench` dependency; the library never imports this file.
"""

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from jaxdrive import commands as commands_lib
from jaxdrive.models import backbone as jax_backbone
from jaxdrive.models import roi as jax_roi

NUM_HEADS = commands_lib.NUM_HEADS


class StaticRoIPool(nn.Module):
    """RoI max pool over fixed boxes: the JAX `roi_max_pool` algorithm, in PyTorch ops.

    Range maxima by doubling windows (a sparse table), first along W per
    distinct column range, then along H per (box, bin_h, bin_w): each range
    [lo, hi) is max(M_k[lo], M_k[hi - 2^k]). Every max is a `max_pool2d`
    (kernel 2, dilated for the windows; stride 2 over gathered pairs for the
    lookups), whose backward is one indexed scatter: `torch.maximum` instead
    costs several masked full-size passes in backward, and one slice per bin
    hundreds of tiny autograd nodes. Without autograd (inference) the maxima
    are `torch.maximum`, which is faster there. Both give the same values.
    """

    def __init__(self, boxes_feature, feature_hw, output_size=(4, 4)):
        super().__init__()
        h, w = jax_roi.bin_edges(boxes_feature, feature_hw, output_size)
        # As the JAX pool: an empty bin (small maps, e.g. 88 x 200 frames) reads one valid
        # cell and is zeroed at the end.
        empty = (h[:, :, None, 1] <= h[:, :, None, 0]) | (w[:, None, :, 1] <= w[:, None, :, 0])
        self.empty = torch.as_tensor(empty.reshape(len(h), -1)) if empty.any() else None
        h, w = jax_roi._nonempty(h, feature_hw[0]), jax_roi._nonempty(w, feature_hw[1])
        r, bins_h, bins_w = len(h), output_size[0], output_size[1]
        w_ranges, w_index = np.unique(w.reshape(-1, 2), axis=0, return_inverse=True)
        self.n_cols = len(w_ranges)
        self.w_plan = self._plan(w_ranges[:, 0], w_ranges[:, 1])
        lo = np.broadcast_to(h[:, :, None, 0], (r, bins_h, bins_w)).ravel()
        hi = np.broadcast_to(h[:, :, None, 1], (r, bins_h, bins_w)).ravel()
        qw = np.broadcast_to(w_index.reshape(r, 1, bins_w), (r, bins_h, bins_w)).ravel()
        self.h_plan = self._plan(lo, hi, offset=qw, stride=self.n_cols)
        self.shape = (r, bins_h * bins_w)

    @staticmethod
    def _plan(lo, hi, offset=0, stride=1):
        """The JAX pool's lookups (`roi.range_max_plan`), each group's pairs interleaved."""
        groups, order = jax_roi.range_max_plan(lo, hi, stride, offset)
        pairs = [(level, torch.as_tensor(np.stack([first, second], -1).ravel()))
                 for level, first, second in groups]  # fmt: skip
        return pairs, torch.as_tensor(order), max(level for level, _, _ in groups)

    @staticmethod
    def _range_max(x, plan, along_w):
        """Range maxima of x [B, C, H, W] -> [B, C, H, Q] along W, or [B, C, Q] along H (flat H * W)."""
        groups, order, max_level = plan
        dim = 3 if along_w else 2
        grad = torch.is_grad_enabled()
        levels = [x]
        for k in range(max_level):
            prev, step = levels[-1], 2**k
            if grad:
                kernel, dilation = ((1, 2), (1, step)) if along_w else ((2, 1), (step, 1))
                levels.append(F.max_pool2d(prev, kernel, stride=1, dilation=dilation))
            else:
                n = prev.shape[dim]
                levels.append(torch.maximum(prev.narrow(dim, 0, n - step), prev.narrow(dim, step, n - step)))
        parts = []
        for level, pairs in groups:
            table = levels[level] if along_w else levels[level].flatten(2)
            picked = table.index_select(dim, pairs.to(x.device))  # [..., 2Q]: (first, second) pairs
            if grad:
                parts.append(F.max_pool1d(picked.flatten(0, -2), 2).reshape(*picked.shape[:-1], -1))
            else:
                parts.append(picked[..., 0::2].maximum(picked[..., 1::2]))
        return torch.cat(parts, dim=dim).index_select(dim, order.to(x.device))

    def forward(self, x):
        """x [B, C, H, W] -> [B, R, bins_h * bins_w * C], flattened (bin_h, bin_w, C)."""
        batch, channels = x.shape[:2]
        cols = self._range_max(x, self.w_plan, along_w=True)  # [B, C, H, Qw]
        pooled = self._range_max(cols, self.h_plan, along_w=False)  # [B, C, R * bins]
        r, bins = self.shape
        pooled = pooled.reshape(batch, channels, r, bins)
        if self.empty is not None:
            pooled = pooled.masked_fill(self.empty.to(x.device), 0.0)
        return pooled.permute(0, 2, 3, 1).reshape(batch, r, -1)


class StackedDense(nn.Module):
    """One dense layer per head: x [B, S, in] -> [B, S, out]."""

    def __init__(self, stacks, n_in, n_out):
        super().__init__()
        self.w = nn.Parameter(torch.randn(stacks, n_in, n_out) / np.sqrt(n_in))
        self.b = nn.Parameter(torch.zeros(stacks, n_out))

    def forward(self, x):
        return torch.einsum("bsi,sio->bso", x, self.w) + self.b


class DrivingModel(nn.Module):
    """The 'attention' variant; forward(images [B, 3, H, W], commands [B] codes)."""

    def __init__(self, spec):
        super().__init__()
        self.spec = spec
        convs, c = [], 3
        for kernel, stride, out in jax_backbone.LAYERS:
            convs.append(nn.Conv2d(c, out, kernel, stride))
            c = out
        self.convs = nn.ModuleList(convs)
        self.strides = [s for _, s, _ in jax_backbone.LAYERS]
        self.pool = StaticRoIPool(spec.boxes_feature, spec.feature_hw, spec.pool_size)
        r, f = spec.num_regions, spec.region_features
        self.attention = StackedDense(NUM_HEADS, r * f, r)
        sizes = (f, *spec.head_sizes, 1)
        self.heads = nn.ModuleList(
            StackedDense(NUM_HEADS, a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True)
        )
        lookup = np.full(max(commands_lib.VALID_CODES) + 1, -1, np.int64)
        for code, head in commands_lib.COMMAND_TO_HEAD.items():
            lookup[code] = head
        self.register_buffer("lookup", torch.as_tensor(lookup), persistent=False)

    def forward(self, images, commands):
        x = images
        for conv in self.convs:
            x = F.relu(conv(x))
        regions = self.pool(x)  # [B, R, F]
        batch = regions.shape[0]
        logits = torch.einsum("bf,hfr->bhr", regions.reshape(batch, -1), self.attention.w)
        alpha = torch.softmax(logits + self.attention.b, dim=-1)  # [B, heads, R]
        h = torch.einsum("bhr,brf->bhf", alpha, regions)
        for layer in self.heads[:-1]:
            h = F.relu(layer(h))
        steer_all = self.heads[-1](h)[..., 0]  # [B, heads]
        mask = F.one_hot(self.lookup[commands], NUM_HEADS).to(steer_all.dtype)
        return (steer_all * mask).sum(-1), (alpha * mask[..., None]).sum(1)


def load_jax_params(model, params):
    """Copies a JAX parameter pytree (HWIO convs, stacked dense) into `model`."""

    def t(a):
        return torch.from_numpy(np.array(a, np.float32))

    with torch.no_grad():
        for conv, p in zip(model.convs, params["backbone"], strict=True):
            conv.weight.copy_(t(p["w"]).permute(3, 2, 0, 1))  # HWIO -> OIHW
            conv.bias.copy_(t(p["b"]))
        model.attention.w.copy_(t(params["attention"]["w"]))
        model.attention.b.copy_(t(params["attention"]["b"]))
        for layer, p in zip(model.heads, params["heads"], strict=True):
            layer.w.copy_(t(p["w"]))
            layer.b.copy_(t(p["b"]))
    return model
