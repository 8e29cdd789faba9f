"""PolyOptLoss is the exact integral of the squared curve distance, and differentiable."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rowdetr.losses import pairwise_poly_opt_loss, poly_opt_loss


def quadrature(pred: np.ndarray, target: np.ndarray) -> float:
    """∫₀¹ |P̂(λ) − P(λ)|² dλ by 64-point Gauss–Legendre (exact beyond double precision here)."""
    nodes, weights = np.polynomial.legendre.leggauss(64)
    lam, weights = (nodes + 1) / 2, weights / 2
    diff = np.stack([np.polyval(pred[c] - target[c], lam) for c in range(2)])
    return float(np.sum(weights * np.sum(diff**2, axis=0)))


@pytest.mark.parametrize("degree", [1, 2, 3, 5])
def test_matches_numerical_quadrature_on_random_curves(degree):
    generator = torch.Generator().manual_seed(degree)
    pred = torch.randn(50, 2, degree + 1, generator=generator, dtype=torch.float64)
    target = torch.randn(50, 2, degree + 1, generator=generator, dtype=torch.float64)
    loss = poly_opt_loss(pred, target)
    expected = [quadrature(p.numpy(), t.numpy()) for p, t in zip(pred, target, strict=True)]
    np.testing.assert_allclose(loss.numpy(), expected, rtol=1e-10)


def test_a_constant_offset_costs_its_square_and_a_tilt_a_third():
    target = torch.tensor([[0.0, 0.0, 0.5], [0.0, -0.5, 0.9]])
    shifted = target.clone()
    shifted[0, -1] += 0.1  # the whole row moved right by 0.1
    assert poly_opt_loss(shifted, target).item() == pytest.approx(0.01, rel=1e-6)
    tilted = target.clone()
    tilted[0, -2] += 0.3  # error 0.3·λ: ∫ 0.09 λ² = 0.03
    assert poly_opt_loss(tilted, target).item() == pytest.approx(0.03, rel=1e-6)
    assert poly_opt_loss(target, target).item() == 0.0


def test_gradient_is_exact():
    generator = torch.Generator().manual_seed(0)
    pred = torch.randn(4, 2, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    target = torch.randn(4, 2, 3, generator=generator, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda p: poly_opt_loss(p, target), (pred,))
    poly_opt_loss(pred, target).sum().backward()
    assert torch.all(pred.grad.abs().sum(dim=(1, 2)) > 0)


def test_pairwise_form_is_the_cost_matrix():
    generator = torch.Generator().manual_seed(1)
    pred = torch.randn(7, 2, 3, generator=generator, dtype=torch.float64)
    target = torch.randn(4, 2, 3, generator=generator, dtype=torch.float64)
    cost = pairwise_poly_opt_loss(pred, target)
    assert cost.shape == (7, 4)
    for q in range(7):
        for t in range(4):
            assert cost[q, t].item() == pytest.approx(quadrature(pred[q].numpy(), target[t].numpy()), rel=1e-10)


def test_batched_leading_dimensions_and_bad_shapes():
    pred = torch.zeros(2, 3, 5, 2, 3)
    assert poly_opt_loss(pred, torch.ones(2, 3, 5, 2, 3)).shape == (2, 3, 5)
    with pytest.raises(ValueError, match="2, k\\+1"):
        poly_opt_loss(torch.zeros(4, 2, 3), torch.zeros(4, 2, 4))
