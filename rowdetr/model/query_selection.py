"""Query selection: every encoder token proposes a curve; the top-M by score become the queries.

Tokens are the three encoder maps flattened level by level (stride 8, 16, 32), each row-major:
token index t < h0*w0 is level 0 at (t // w0, t % w0), and so on (5040 tokens at 640x384).

Per-token prior curve (what a token proposes before any learning): a vertical segment through the
token's own location, of length 2*h (h = `prior_half_length`, default 0.25 of the image height),
pointing from the bottom (λ = 0, nearest the camera, larger v) towards the top (λ = 1). Its centre
is the token's v clamped to [h, 1-h], so the segment always lies inside the image and contains the
token's location. The polynomial head predicts a delta added to this prior; its last layer starts at
zero, so a fresh model's proposals are exactly these on-image segments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .config import RowDetrConfig
from .curves import line_curves
from .mlp import MLP


def classification_bias(prior_prob: float = 0.01) -> float:
    """Logit bias giving sigmoid = prior_prob (a classification bias; curves get no such bias)."""
    return -math.log((1.0 - prior_prob) / prior_prob)


def flatten_maps(maps: list[Tensor]) -> tuple[Tensor, list[tuple[int, int]], Tensor]:
    """maps [(B, d, h_l, w_l)] -> tokens (B, N, d), spatial shapes [(h_l, w_l)], token level (N,)."""
    tokens = torch.cat([m.flatten(2).transpose(1, 2) for m in maps], dim=1)  # (B, N, d)
    shapes = [(int(m.shape[2]), int(m.shape[3])) for m in maps]
    levels = torch.cat([torch.full((h * w,), lvl, dtype=torch.long, device=tokens.device)
                        for lvl, (h, w) in enumerate(shapes)])  # (N,)
    return tokens, shapes, levels


def token_centers(shapes: list[tuple[int, int]], device: torch.device, dtype: torch.dtype) -> Tensor:
    """Normalized (u, v) of every token's cell centre, ((col+0.5)/w, (row+0.5)/h): (N, 2)."""
    centers = []
    for h, w in shapes:
        v = (torch.arange(h, device=device, dtype=dtype) + 0.5) / h  # (h,)
        u = (torch.arange(w, device=device, dtype=dtype) + 0.5) / w  # (w,)
        vv, uu = torch.meshgrid(v, u, indexing="ij")  # (h, w)
        centers.append(torch.stack([uu, vv], dim=-1).reshape(-1, 2))  # (h*w, 2)
    return torch.cat(centers, dim=0)  # (N, 2)


def prior_curves(centers: Tensor, half_length: float, degree: int) -> Tensor:
    """Vertical on-image segments through `centers` (N, 2), bottom end at λ=0: (N, 2, k+1)."""
    u = centers[:, 0]
    mid = centers[:, 1].clamp(half_length, 1.0 - half_length)  # (N,)
    start = torch.stack([u, mid + half_length], dim=-1)  # (N, 2) bottom, λ = 0
    end = torch.stack([u, mid - half_length], dim=-1)  # (N, 2) top, λ = 1
    return line_curves(start, end, degree)


@dataclass
class QuerySelectionOutput:
    features: Tensor  # (B, M, d) detached: the decoder's initial content queries
    curves: Tensor  # (B, M, 2, k+1) detached: the decoder's initial curves
    proposal_curves: Tensor  # (B, M, 2, k+1) with gradient: supervised as the encoder's proposals
    proposal_logits: Tensor  # (B, M) with gradient
    token_index: Tensor  # (B, M) long, index into the N flattened tokens
    level: Tensor  # (B, M) long, feature level (0: stride 8, 1: 16, 2: 32) of each query


class QuerySelection(nn.Module):
    def __init__(self, config: RowDetrConfig):
        super().__init__()
        d = config.d_model
        self.num_queries = config.num_queries
        self.degree = config.degree
        self.prior_half_length = config.prior_half_length
        self.enc_output = nn.Sequential(nn.Linear(d, d), nn.LayerNorm(d))
        self.score_head = nn.Linear(d, 1)
        self.poly_head = MLP(d, d, 2 * config.num_coeffs, 3)
        nn.init.constant_(self.score_head.bias, classification_bias())
        self.poly_head.zero_last()

    def forward(self, memory: Tensor, shapes: list[tuple[int, int]], token_level: Tensor
                ) -> QuerySelectionOutput:
        """memory (B, N, d) flattened encoder tokens, shapes [(h_l, w_l)], token_level (N,)."""
        B, N, d = memory.shape
        M = self.num_queries
        if M > N:
            raise ValueError(f"num_queries ({M}) exceeds the {N} encoder tokens of this image size")
        k1 = self.degree + 1
        out = self.enc_output(memory)  # (B, N, d)
        logits = self.score_head(out).squeeze(-1)  # (B, N)
        top = logits.topk(M, dim=1).indices  # (B, M)
        proposal_logits = logits.gather(1, top)  # (B, M)
        features = out.gather(1, top[:, :, None].expand(B, M, d))  # (B, M, d)
        # The polynomial head runs on the M selected tokens only: the other N - M proposals are never
        # used, and running the head on all N would be a large part of the encoder side's cost on a CPU.
        prior = prior_curves(token_centers(shapes, memory.device, memory.dtype),
                             self.prior_half_length, self.degree)  # (N, 2, k+1)
        proposal_curves = prior[top] + self.poly_head(features).view(B, M, 2, k1)  # (B, M, 2, k+1)
        return QuerySelectionOutput(
            features=features.detach(),
            curves=proposal_curves.detach(),
            proposal_curves=proposal_curves,
            proposal_logits=proposal_logits,
            token_index=top,
            level=token_level[top],  # (B, M)
        )
