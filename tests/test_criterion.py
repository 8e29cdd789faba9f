"""Matcher and set criterion on hand-built predictions."""

from __future__ import annotations

import torch

from rowdetr.criterion import SetCriterion
from rowdetr.matcher import match
from rowdetr.model import RowDetrOutput


def line(u0: float, u1: float) -> torch.Tensor:
    """A straight row from (u0, 0.95) at λ = 0 to (u1, 0.2) at λ = 1: (2, 3) coefficients."""
    return torch.tensor([[0.0, u1 - u0, u0], [0.0, 0.2 - 0.95, 0.95]])


TARGETS = torch.stack([line(0.2, 0.4), line(0.5, 0.5), line(0.8, 0.6)])  # (3, 2, 3)


def output_from(curves: torch.Tensor, logits: torch.Tensor) -> RowDetrOutput:
    """A one-layer output whose decoder, encoder and final predictions are the given ones."""
    return RowDetrOutput(
        curves=curves,
        logits=logits,
        layer_curves=[curves],
        layer_logits=[logits],
        encoder_curves=curves,
        encoder_logits=logits,
        encoder_token_index=torch.zeros(logits.shape, dtype=torch.long),
        encoder_level=torch.zeros(logits.shape, dtype=torch.long),
        image_size=(640, 384),
    )


def predictions_with_targets_at(slots: list[int], num_queries: int = 6) -> tuple[torch.Tensor, torch.Tensor]:
    curves = torch.stack([line(0.05 + 0.02 * q, 0.05) for q in range(num_queries)])  # far-off fillers
    logits = torch.full((num_queries,), -4.0)
    for target, slot in enumerate(slots):
        curves[slot] = TARGETS[target]
        logits[slot] = 4.0
    return curves[None], logits[None]


def test_perfect_prediction_matches_with_zero_geometric_loss():
    curves, logits = predictions_with_targets_at([1, 3, 4])
    (queries, targets), = match(curves, logits, [TARGETS])
    assert dict(zip(queries.tolist(), targets.tolist(), strict=True)) == {1: 0, 3: 1, 4: 2}
    loss = SetCriterion()(output_from(curves, logits), [TARGETS])
    for name in ("final", "encoder"):
        assert loss.terms[f"{name}/poly"] == 0.0
        assert loss.terms[f"{name}/endpoint"] == 0.0
        assert loss.terms[f"{name}/class"] < 0.01


def test_permuting_predictions_permutes_the_matching():
    curves, logits = predictions_with_targets_at([0, 2, 5])
    permutation = torch.tensor([4, 0, 5, 1, 3, 2])  # new query i is old query permutation[i]
    (q1, t1), = match(curves, logits, [TARGETS])
    (q2, t2), = match(curves[:, permutation], logits[:, permutation], [TARGETS])
    old_for_target = dict(zip(t1.tolist(), q1.tolist(), strict=True))
    new_for_target = dict(zip(t2.tolist(), permutation[q2].tolist(), strict=True))
    assert old_for_target == new_for_target


def test_a_shifted_prediction_costs_its_poly_opt_distance_normalized_by_target_count():
    curves, logits = predictions_with_targets_at([0, 1, 2])
    curves[0, 0, 0, -1] += 0.1  # first row shifted right by 0.1: ∫ 0.1² = 0.01, endpoint error 0.1
    loss = SetCriterion()(output_from(curves, logits), [TARGETS])
    assert abs(loss.terms["final/poly"] - 0.01 / 3) < 1e-6
    assert abs(loss.terms["final/endpoint"] - 0.1 / 3) < 1e-6


def test_an_image_without_rows_trains_only_the_classification_term():
    curves, logits = predictions_with_targets_at([])
    curves.requires_grad_(True)
    logits.requires_grad_(True)
    loss = SetCriterion()(output_from(curves, logits), [torch.zeros(0, 2, 3)])
    loss.total.backward()
    assert loss.terms["final/poly"] == 0.0 and loss.terms["final/endpoint"] == 0.0
    assert loss.terms["final/class"] > 0
    assert torch.all(curves.grad == 0)
    assert torch.all(logits.grad > 0)  # every query is pushed towards "no row"


def test_loss_is_normalized_by_rows_in_the_batch_not_per_image():
    curves, logits = predictions_with_targets_at([0, 1, 2])
    shifted = curves.clone()
    shifted[0, 0, 0, -1] += 0.1
    empty_curves, empty_logits = predictions_with_targets_at([])
    both = SetCriterion()(
        output_from(torch.cat([shifted, empty_curves]), torch.cat([logits, empty_logits])),
        [TARGETS, torch.zeros(0, 2, 3)],
    )
    alone = SetCriterion()(output_from(shifted, logits), [TARGETS])
    # Adding an image without rows adds no geometric loss and does not dilute it.
    assert abs(both.terms["final/poly"] - alone.terms["final/poly"]) < 1e-9
