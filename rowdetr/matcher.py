"""Hungarian matching of predicted curves to target rows, per image.

cost = w_poly · PolyOpt(pred, target) + w_end · |endpoint at λ = 0|₁ + w_class · focal class cost

The endpoint at λ = 0 is the curve's constant term (the row's point nearest the camera): two
curves can be close on average and still start at different places, and where a row starts
matters to a robot. The class cost is the focal-loss difference used by Deformable DETR and
RT-DETR, so a confident query is cheaper to match than a doubtful one at the same place.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from rowdetr.losses import pairwise_poly_opt_loss

FOCAL_ALPHA = 0.25
FOCAL_GAMMA = 2.0


@dataclass(frozen=True)
class MatchCosts:
    poly: float = 1.0
    endpoint: float = 0.5
    classification: float = 0.25


def focal_class_cost(logits: Tensor) -> Tensor:
    """(Q,) logits → (Q,) cost of calling each query a row (negative = cheap)."""
    prob = logits.sigmoid()
    negative = (1 - FOCAL_ALPHA) * prob**FOCAL_GAMMA * -(1 - prob + 1e-8).log()
    positive = FOCAL_ALPHA * (1 - prob) ** FOCAL_GAMMA * -(prob + 1e-8).log()
    return positive - negative


def endpoint_l1(pred: Tensor, target: Tensor) -> Tensor:
    """|P̂(0) − P(0)|₁ pairwise: (Q, 2, k+1), (T, 2, k+1) → (Q, T)."""
    return torch.cdist(pred[..., -1], target[..., -1], p=1)


@torch.no_grad()
def match(
    curves: Tensor, logits: Tensor, targets: list[Tensor], costs: MatchCosts | None = None
) -> list[tuple[Tensor, Tensor]]:
    """curves (B, Q, 2, k+1), logits (B, Q), targets: per image (T_b, 2, k+1).

    Returns per image (query_index, target_index): two long tensors of length min(Q, T_b),
    ordered by query index.
    """
    costs = costs or MatchCosts()
    matches = []
    for b, target in enumerate(targets):
        if len(target) == 0:
            empty = torch.zeros(0, dtype=torch.long, device=curves.device)
            matches.append((empty, empty))
            continue
        pred = curves[b].float()
        target = target.to(pred)
        cost = (
            costs.poly * pairwise_poly_opt_loss(pred, target)
            + costs.endpoint * endpoint_l1(pred, target)
            + costs.classification * focal_class_cost(logits[b].float())[:, None]
        )  # (Q, T)
        rows, cols = linear_sum_assignment(np.nan_to_num(cost.cpu().numpy(), nan=1e6, posinf=1e6))
        matches.append(
            (
                torch.as_tensor(rows, dtype=torch.long, device=curves.device),
                torch.as_tensor(cols, dtype=torch.long, device=curves.device),
            )
        )
    return matches
