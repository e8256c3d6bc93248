"""The paper's model in PyTorch, parameter for parameter the JAX one (for `make bench` only).

Same backbone (five VALID convs, ReLU), same fixed 48-box RoI max pool with
torchvision `roi_pool` semantics (bin edges precomputed from the static grid,
so the pool is slices and maxima), same per-command joint attention and
stacked Dense 512-128-50-10-1 heads, same one-hot head selection. Regions are
flattened as (bin_h, bin_w, C) like the JAX model, so `load_jax_params` copies
a JAX parameter pytree in and the two give the same steering.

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
    """RoI max pool over fixed boxes: max along W per distinct range, then along H per box."""

    def __init__(self, boxes_feature, feature_hw, output_size=(4, 4)):
        super().__init__()
        h, w = jax_roi.static_bin_edges(boxes_feature, feature_hw, output_size)
        if (h[..., 1] <= h[..., 0]).any() or (w[..., 1] <= w[..., 0]).any():
            raise ValueError("empty RoI bins are not supported by the static reference pool")
        self.w_ranges = sorted({tuple(r) for r in w.reshape(-1, 2).tolist()})
        index = {r: i for i, r in enumerate(self.w_ranges)}
        self.w_index = [[index[tuple(r)] for r in box] for box in w.tolist()]
        self.h_ranges = h.tolist()

    def forward(self, x):
        """x [B, C, H, W] -> [B, R, bins_h * bins_w * C], flattened (bin_h, bin_w, C)."""
        cols = torch.stack([x[..., lo:hi].amax(dim=-1) for lo, hi in self.w_ranges], dim=-1)
        boxes = []
        for h_bins, w_idx in zip(self.h_ranges, self.w_index, strict=True):
            c = cols[..., w_idx]  # [B, C, H, bw]
            rows = torch.stack([c[:, :, lo:hi].amax(dim=2) for lo, hi in h_bins], dim=2)
            boxes.append(rows)  # [B, C, bh, bw]
        pooled = torch.stack(boxes, dim=1)  # [B, R, C, bh, bw]
        return pooled.permute(0, 1, 3, 4, 2).reshape(x.shape[0], len(boxes), -1)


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
