"""The set criterion: what RowDetr is trained to minimize.

For each set of predictions (every decoder layer, the encoder's top-M proposals, and every
decoder layer's denoising queries), three named terms:

- `poly`: PolyOptLoss of each matched (or, for denoising, assigned) pair;
- `endpoint`: L1 distance of the λ = 0 endpoints of those pairs;
- `class`: sigmoid focal loss over *all* queries, matched ones labelled 1.

Every term is a sum divided by the number of target rows in the whole batch (times the number
of denoising groups for DN terms), never a per-image mean: an image with many rows weighs more,
an image with none adds only classification loss, and the scale does not depend on how the
batch was split (the reference code mixed sums and means).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor

from rowdetr.losses import poly_opt_loss
from rowdetr.matcher import FOCAL_ALPHA, FOCAL_GAMMA, MatchCosts, match
from rowdetr.model import RowDetrOutput


@dataclass(frozen=True)
class LossWeights:
    poly: float = 5.0
    endpoint: float = 2.0
    classification: float = 1.0


@dataclass
class LossBreakdown:
    """The weighted total to back-propagate and every unweighted term, by name, for logging."""

    total: Tensor
    terms: dict[str, float] = field(default_factory=dict)


def sigmoid_focal_loss(logits: Tensor, labels: Tensor) -> Tensor:
    """Summed focal loss (α = 0.25, γ = 2): easy negatives, the many empty queries, count little."""
    prob = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, labels, reduction="none")
    p_t = prob * labels + (1 - prob) * (1 - labels)
    alpha_t = FOCAL_ALPHA * labels + (1 - FOCAL_ALPHA) * (1 - labels)
    return (alpha_t * (1 - p_t) ** FOCAL_GAMMA * ce).sum()


class SetCriterion:
    def __init__(self, weights: LossWeights | None = None, costs: MatchCosts | None = None):
        self.weights = weights or LossWeights()
        self.costs = costs or MatchCosts()

    def assigned_terms(
        self,
        curves: Tensor,
        logits: Tensor,
        targets: list[Tensor],
        assignment: list[tuple[Tensor, Tensor]],
        normalizer: float,
    ) -> dict[str, Tensor]:
        """Terms for one prediction set given query↔target pairs: curves (B, Q, 2, k+1)."""
        labels = torch.zeros_like(logits)
        pred_parts, target_parts = [], []
        for b, (query_index, target_index) in enumerate(assignment):
            labels[b, query_index] = 1.0
            pred_parts.append(curves[b, query_index])
            target_parts.append(targets[b][target_index].to(curves))
        pred = torch.cat(pred_parts)  # (n_pairs, 2, k+1)
        target = torch.cat(target_parts)
        return {
            "class": sigmoid_focal_loss(logits.float(), labels.float()) / normalizer,
            "poly": poly_opt_loss(pred.float(), target.float()).sum() / normalizer,
            "endpoint": (pred[..., -1] - target[..., -1]).abs().sum().float() / normalizer,
        }

    def matched_terms(
        self, curves: Tensor, logits: Tensor, targets: list[Tensor], normalizer: float
    ) -> dict[str, Tensor]:
        assignment = match(curves.detach(), logits.detach(), targets, self.costs)
        return self.assigned_terms(curves, logits, targets, assignment, normalizer)

    def __call__(self, output: RowDetrOutput, targets: list[Tensor]) -> LossBreakdown:
        """targets: per image (T_b, 2, k+1) normalized curves, as passed to the model."""
        num_targets = float(max(sum(len(t) for t in targets), 1))
        sets: dict[str, dict[str, Tensor]] = {}
        last = len(output.layer_curves) - 1
        for i, (curves, logits) in enumerate(zip(output.layer_curves, output.layer_logits, strict=True)):
            name = "final" if i == last else f"layer_{i}"
            sets[name] = self.matched_terms(curves, logits, targets, num_targets)
        sets["encoder"] = self.matched_terms(output.encoder_curves, output.encoder_logits, targets, num_targets)
        if output.dn_meta is not None and output.dn_layer_curves is not None:
            meta = output.dn_meta
            assignment = list(zip(meta.positive_index, meta.target_index, strict=True))
            dn_normalizer = num_targets * meta.num_groups
            for i, (curves, logits) in enumerate(
                zip(output.dn_layer_curves, output.dn_layer_logits, strict=True)
            ):
                sets[f"dn_{i}"] = self.assigned_terms(curves, logits, targets, assignment, dn_normalizer)

        w = self.weights
        weight = {"class": w.classification, "poly": w.poly, "endpoint": w.endpoint}
        total = sum(weight[term] * value for terms in sets.values() for term, value in terms.items())
        logged = {f"{name}/{term}": float(v.detach()) for name, terms in sets.items() for term, v in terms.items()}
        logged["total"] = float(total.detach())
        return LossBreakdown(total=total, terms=logged)
