"""Contrastive denoising (DN) queries for training (DINO / RT-DETR style, for curves of any degree).

Layout. With n_b targets in image b and n = max_b n_b, every image gets the same G = n + n_neg
queries per group (n_neg = round(dn_negative_ratio * n), at least 1 when the ratio is > 0), and
`dn_groups` groups: DN query g * G + j is slot j of group g. Slot j < n is positive for target j
when j < n_b; slots j >= n are negatives.

Curves (normalized coefficients, shape (2, k+1), k taken from the targets' shape, never hard-wired):
- positive: target + σ * ε, ε ~ N(0, I) on all 2(k+1) coefficients, σ = dn_noise * s, with
  s = the row's half-extent (max of its u- and v-ranges over λ in [0, 1], halved, at least 0.025),
  like DINO's noise relative to box size. The criterion supervises it with the target.
- negative: target (j mod n_b) + σ * r * sqrt(2(k+1)) * ε/|ε|, r ~ U(2, 3): at 2 to 3 times the
  typical positive noise norm (hard negatives, label "no row").
- padding (a positive slot j >= n_b, or any slot of an image with no targets): a random straight
  segment from the lower part of the image (v in [0.6, 1]) to the upper part (v in [0, 0.4]);
  label "no row". `DenoisingMeta.negative_index` lists negatives and padding together.

Content features: one learned embedding for every DN query (one class: its curve, through the
query position embedding and the PolySampler, is what distinguishes it). Feature level for the
PolySampler (DN queries come from no encoder token): DN query i uses level i mod 3.

Attention mask over [DN queries ; M matching queries] (True = blocked): matching queries see no DN
query, and a DN group sees no other group (it does see the matching queries, which carry no
ground truth).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .config import RowDetrConfig
from .curves import evaluate_curves, line_curves

NEGATIVE_RADIUS = (2.0, 3.0)  # negatives' noise norm, in units of the positives' expected norm


@dataclass
class DenoisingMeta:
    """Which DN query is which: indices into the DN part (0 .. num_dn_queries-1) of each image."""

    num_groups: int
    num_positive_slots: int  # n = max targets per image
    num_negative_slots: int
    positive_index: list[Tensor]  # per image b: (dn_groups * n_b,) long DN query indices
    target_index: list[Tensor]  # per image b: (dn_groups * n_b,) long, the target of each positive
    negative_index: list[Tensor]  # per image b: every other DN query index (label "no row")

    @property
    def group_size(self) -> int:
        return self.num_positive_slots + self.num_negative_slots

    @property
    def num_dn_queries(self) -> int:
        return self.num_groups * self.group_size


@dataclass
class DenoisingQueries:
    features: Tensor  # (B, Ndn, d) content queries
    curves: Tensor  # (B, Ndn, 2, k+1) noised curves
    level: Tensor  # (B, Ndn) long, PolySampler level
    attn_mask: Tensor  # (Ndn + M, Ndn + M) bool, True = blocked
    meta: DenoisingMeta


def dn_attention_mask(num_groups: int, group_size: int, num_queries: int, device: torch.device | None = None
                      ) -> Tensor:
    """(Ndn + M, Ndn + M) bool self-attention mask, DN queries first; True = not allowed to attend."""
    num_dn = num_groups * group_size
    total = num_dn + num_queries
    mask = torch.zeros(total, total, dtype=torch.bool, device=device)
    mask[num_dn:, :num_dn] = True  # matching queries never see denoising queries
    for g in range(num_groups):
        lo, hi = g * group_size, (g + 1) * group_size
        mask[lo:hi, :lo] = True  # nor does a group see the other groups
        mask[lo:hi, hi:num_dn] = True
    return mask


def row_half_extent(curves: Tensor) -> Tensor:
    """(n, 2, k+1) -> (n,): half the larger of each curve's u- and v-ranges over λ in [0, 1]."""
    lam = torch.linspace(0.0, 1.0, 16, device=curves.device, dtype=curves.dtype)
    pts = evaluate_curves(curves, lam)  # (n, 16, 2)
    extent = (pts.amax(dim=1) - pts.amin(dim=1)).amax(dim=-1)  # (n,)
    return (0.5 * extent).clamp(min=0.025)


def random_segments(n: int, degree: int, device: torch.device, dtype: torch.dtype) -> Tensor:
    """n random straight curves from the lower image part (λ=0) to the upper part (λ=1): (n, 2, k+1)."""
    r = torch.rand(n, 4, device=device, dtype=dtype)  # (n, 4)
    start = torch.stack([r[:, 0], 0.6 + 0.4 * r[:, 1]], dim=-1)  # (n, 2)
    end = torch.stack([r[:, 2], 0.4 * r[:, 3]], dim=-1)  # (n, 2)
    return line_curves(start, end, degree)


class DenoisingGenerator(nn.Module):
    """Builds DN queries from the targets of a batch (training only)."""

    def __init__(self, config: RowDetrConfig):
        super().__init__()
        self.num_groups = config.dn_groups
        self.noise = config.dn_noise
        self.negative_ratio = config.dn_negative_ratio
        self.degree = config.degree
        self.num_levels = config.num_levels
        self.embed = nn.Embedding(1, config.d_model)

    def forward(self, targets: list[Tensor], num_queries: int) -> DenoisingQueries | None:
        """targets: one (n_b, 2, k+1) tensor per image. None when no image has a target."""
        k1 = self.degree + 1
        device, dtype = self.embed.weight.device, self.embed.weight.dtype
        for b, t in enumerate(targets):
            if t.dim() != 3 or tuple(t.shape[1:]) != (2, k1):
                raise ValueError(f"targets[{b}] has shape {tuple(t.shape)}; expected (n, 2, {k1}) "
                                 f"normalized curves of degree {self.degree}")
        n = max((int(t.shape[0]) for t in targets), default=0)
        if self.num_groups == 0 or n == 0:
            return None
        n_neg = max(1, round(self.negative_ratio * n)) if self.negative_ratio > 0 else 0
        G, groups = n + n_neg, self.num_groups
        D = 2 * k1

        curves, pos_idx, tgt_idx, neg_idx = [], [], [], []
        slots = torch.arange(groups * G, device=device).view(groups, G)  # (groups, G)
        for t in targets:
            t = t.to(device=device, dtype=dtype)
            n_b = int(t.shape[0])
            parts = []
            if n_b:
                sigma = (self.noise * row_half_extent(t))[None, :, None, None]  # (1, n_b, 1, 1)
                parts.append(t[None] + sigma * torch.randn(groups, n_b, 2, k1, device=device, dtype=dtype))
            if n - n_b:
                parts.append(random_segments(groups * (n - n_b), self.degree, device, dtype).view(
                    groups, n - n_b, 2, k1))
            if n_neg and n_b:
                base = t[torch.arange(n_neg, device=device) % n_b]  # (n_neg, 2, k+1)
                sigma = (self.noise * row_half_extent(base))[None, :, None, None]  # (1, n_neg, 1, 1)
                eps = torch.randn(groups, n_neg, D, device=device, dtype=dtype)
                eps = eps / eps.norm(dim=-1, keepdim=True).clamp(min=1e-12)
                lo, hi = NEGATIVE_RADIUS
                radius = lo + (hi - lo) * torch.rand(groups, n_neg, 1, device=device, dtype=dtype)
                noise = (radius * D**0.5 * eps).view(groups, n_neg, 2, k1)
                parts.append(base[None] + sigma * noise)
            elif n_neg:
                parts.append(random_segments(groups * n_neg, self.degree, device, dtype).view(
                    groups, n_neg, 2, k1))
            curves.append(torch.cat(parts, dim=1).reshape(groups * G, 2, k1))  # (Ndn, 2, k+1)
            positive = torch.zeros(groups, G, dtype=torch.bool, device=device)
            positive[:, :n_b] = True
            pos_idx.append(slots[positive])  # (groups * n_b,), group-major
            tgt_idx.append(torch.arange(n_b, device=device).repeat(groups))
            neg_idx.append(slots[~positive])

        B, num_dn = len(targets), groups * G
        meta = DenoisingMeta(groups, n, n_neg, pos_idx, tgt_idx, neg_idx)
        return DenoisingQueries(
            features=self.embed.weight[None].expand(B, num_dn, -1),  # (B, Ndn, d)
            curves=torch.stack(curves),  # (B, Ndn, 2, k+1)
            level=(torch.arange(num_dn, device=device) % self.num_levels)[None].expand(B, num_dn),
            attn_mask=dn_attention_mask(groups, G, num_queries, device),
            meta=meta,
        )
