"""PolySampler and offset network: reference points for deformable attention from each query's curve.

1. S_p points at equidistant λ on the query's current curve (λ = 0, 0.5, 1 for S_p = 3).
2. Bilinear features there from the query's OWN feature level (the level of the encoder token it
   came from; the reference code gathered the level along the wrong axis).
3. An offset MLP (2 layers, tanh hidden) maps each point's feature to N_p offsets,
   s * tanh(.) in normalized image units, giving S_p * N_p reference points ordered r = i * N_p + n
   (sample point i, offset n).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .curves import equidistant_lambdas, evaluate_curves
from .mlp import MLP


def sample_own_level(maps: list[Tensor], points: Tensor, level: Tensor) -> Tensor:
    """Bilinear features of each query's own level at its points.

    maps: L x (B, d, h_l, w_l); points: (B, Q, S, 2) normalized (u, v); level: (B, Q) long.
    Returns (B, Q, S, d): for query q, features from maps[level[b, q]] only.
    """
    B, Q, S, _ = points.shape
    d = maps[0].shape[1]
    grid = 2.0 * points - 1.0  # (B, Q, S, 2)
    per_level = [F.grid_sample(m, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
                 for m in maps]  # L x (B, d, Q, S)
    stacked = torch.stack(per_level, dim=1).permute(0, 1, 3, 4, 2)  # (B, L, Q, S, d)
    index = level[:, None, :, None, None].expand(B, 1, Q, S, d)  # gather along the LEVEL axis
    return stacked.gather(1, index).squeeze(1)  # (B, Q, S, d)


@dataclass
class PolySamplerOutput:
    sample_points: Tensor  # (B, Q, S_p, 2) points on the curve, normalized (u, v)
    offsets: Tensor  # (B, Q, S_p, N_p, 2) normalized offsets, |.| <= offset_scale
    reference_points: Tensor  # (B, Q, S_p * N_p, 2) = sample point + offset, r = i * N_p + n


class PolySampler(nn.Module):
    def __init__(self, d_model: int, num_sample_points: int, num_offsets: int, offset_scale: float):
        super().__init__()
        self.num_sample_points = num_sample_points
        self.num_offsets = num_offsets
        self.offset_scale = offset_scale
        self.offset_mlp = MLP(d_model, d_model, 2 * num_offsets, 2, activation=nn.Tanh)

    def forward(self, curves: Tensor, level: Tensor, maps: list[Tensor]) -> PolySamplerOutput:
        """curves (B, Q, 2, k+1), level (B, Q) long, maps L x (B, d, h_l, w_l)."""
        B, Q = curves.shape[:2]
        S, Np = self.num_sample_points, self.num_offsets
        lam = equidistant_lambdas(S, device=curves.device, dtype=curves.dtype)  # (S,)
        points = evaluate_curves(curves, lam)  # (B, Q, S, 2)
        feats = sample_own_level(maps, points, level)  # (B, Q, S, d)
        offsets = self.offset_scale * torch.tanh(self.offset_mlp(feats)).view(B, Q, S, Np, 2)
        reference = (points[:, :, :, None, :] + offsets).reshape(B, Q, S * Np, 2)  # (B, Q, S*Np, 2)
        return PolySamplerOutput(points, offsets, reference)
