"""Multi-scale deformable attention (Deformable DETR) in plain torch: one F.grid_sample per level.

Reference points -> sampling points. A query has R reference points (R = S_p * N_p, from the
PolySampler). For every head and every level, each reference point r gets K = `points_per_reference`
sampling points (config `deform_points`, default 1), so a query has P = R * K points per head and
level, ordered p = r * K + j. Sampling point p of head h at level l is::

    location[h, l, p] = reference[r] + offset[h, l, p] / (w_l, h_l)

i.e. offsets are predicted from the query in units of that level's feature-map cells, and locations
are normalized image coordinates (u, v) in [0, 1] (cell centres at (i + 0.5) / w_l: grid_sample with
align_corners=False, zero padding outside). The attention weights are a softmax over the L * P
(level, point) pairs of each head. With zero offsets, every location equals its reference point.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class MSDeformableAttention(nn.Module):
    def __init__(self, d_model: int, num_heads: int, num_levels: int, num_reference_points: int,
                 points_per_reference: int = 1):
        super().__init__()
        if d_model % num_heads:
            raise ValueError(f"d_model ({d_model}) must be divisible by num_heads ({num_heads})")
        self.d_model = d_model
        self.num_heads = num_heads
        self.head_dim = d_model // num_heads
        self.num_levels = num_levels
        self.num_reference_points = num_reference_points
        self.points_per_reference = points_per_reference
        self.num_points = num_reference_points * points_per_reference  # P
        H, L, P = num_heads, num_levels, self.num_points
        self.sampling_offsets = nn.Linear(d_model, H * L * P * 2)
        self.attention_weights = nn.Linear(d_model, H * L * P)
        self.value_proj = nn.Linear(d_model, d_model)
        self.output_proj = nn.Linear(d_model, d_model)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Deformable DETR's init: each head looks (j+1) cells away in its own direction; uniform weights."""
        H, L, R, K = self.num_heads, self.num_levels, self.num_reference_points, self.points_per_reference
        nn.init.zeros_(self.sampling_offsets.weight)
        theta = torch.arange(H, dtype=torch.float32) * (2.0 * math.pi / H)  # (H,)
        grid = torch.stack([theta.cos(), theta.sin()], dim=-1)  # (H, 2)
        grid = grid / grid.abs().max(dim=-1, keepdim=True).values
        scale = torch.arange(1, K + 1, dtype=torch.float32).repeat(R)  # (P,): j + 1 for p = r*K + j
        bias = grid[:, None, None, :] * scale[None, None, :, None]  # (H, 1, P, 2)
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(bias.expand(H, L, R * K, 2).reshape(-1))
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def forward(self, query: Tensor, reference_points: Tensor, maps: list[Tensor]
                ) -> tuple[Tensor, Tensor, Tensor]:
        """Attend from each query to P points per head and level around its reference points.

        query: (B, Q, d) (content + position); reference_points: (B, Q, R, 2) normalized (u, v);
        maps: L x (B, d, h_l, w_l) the encoder's feature maps.
        Returns output (B, Q, d), sampling locations (B, Q, H, L, P, 2) normalized (u, v), and
        attention weights (B, Q, H, L, P) (each head's L*P weights sum to 1).
        """
        B, Q, _ = query.shape
        H, L, P, hd = self.num_heads, self.num_levels, self.num_points, self.head_dim
        R, K = self.num_reference_points, self.points_per_reference
        if reference_points.shape[2] != R:
            raise ValueError(f"expected {R} reference points per query, got {reference_points.shape[2]}")

        spatial_shapes = [(m.shape[2], m.shape[3]) for m in maps]
        offsets = self.sampling_offsets(query).view(B, Q, H, L, P, 2)
        weights = self.attention_weights(query).view(B, Q, H, L * P).softmax(-1).view(B, Q, H, L, P)

        # (L*P*2,): (w_l, h_l) of each offset's level, to turn cell offsets into normalized offsets; divided along
        # the flattened last axes, where a runtime broadcasts quickly, rather than across the levels' axis
        wh = torch.tensor([[w, h] for h, w in spatial_shapes], dtype=query.dtype, device=query.device)
        wh = wh[:, None, :].expand(L, P, 2).reshape(L * P * 2)
        ref = reference_points.repeat_interleave(K, dim=2)  # (B, Q, P, 2): point p = r*K + j uses ref r
        normalized = (offsets.reshape(B, Q, H, L * P * 2) / wh).view(B, Q, H, L, P, 2)
        locations = ref[:, :, None, None] + normalized  # (B, Q, H, L, P, 2)

        grids = 2.0 * locations - 1.0  # grid_sample's [-1, 1] coordinates
        # value_proj as a 1x1 convolution of each map: the same weights as on flattened tokens, but the maps
        # stay in grid_sample's (channels, h, w) layout, with no transposes, and an int8 runtime quantizes it
        # as a convolution of the encoder's int8 output
        kernel = self.value_proj.weight[:, :, None, None]  # (d, d, 1, 1)
        sampled = []
        for lvl, (feature, (h, w)) in enumerate(zip(maps, spatial_shapes, strict=True)):
            v = F.conv2d(feature, kernel, self.value_proj.bias).reshape(B * H, hd, h, w)  # (B*H, hd, h, w)
            g = grids[:, :, :, lvl].permute(0, 2, 1, 3, 4).reshape(B * H, Q, P, 2)  # (B*H, Q, P, 2)
            sampled.append(F.grid_sample(v, g, mode="bilinear", padding_mode="zeros",
                                         align_corners=False))  # (B*H, hd, Q, P)
        sampled_all = torch.stack(sampled, dim=-2)  # (B*H, hd, Q, L, P)
        w_all = weights.permute(0, 2, 1, 3, 4).reshape(B * H, 1, Q, L, P)  # (B*H, 1, Q, L, P)
        out = (sampled_all * w_all).sum(dim=(-1, -2))  # (B*H, hd, Q)
        out = out.view(B, H * hd, Q).transpose(1, 2)  # (B, Q, d)
        return self.output_proj(out), locations, weights
