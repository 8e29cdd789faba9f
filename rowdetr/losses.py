"""PolyOptLoss: the exact integral of the squared distance between two curves.

For curves P̂(λ) = (Û, V̂) and P(λ) = (U, V) of degree k on λ ∈ [0, 1],

    L = Σ_{c ∈ {u, v}} ∫₀¹ (P̂_c(λ) − P_c(λ))² dλ = Σ_c e_cᵀ A e_c,

with e_c the coefficient difference and A_ij = ∫₀¹ λ^{p_i} λ^{p_j} dλ = 1 / (p_i + p_j + 1),
p the power of each term (highest first). We use D² itself, not the paper's E = ½ D², so the
loss equals the mean squared distance between the curves over λ and MPD-style numbers read
the same. Because A is positive definite the loss is zero only for identical curves and its
gradient never vanishes elsewhere, unlike a loss on sampled points.
"""

from __future__ import annotations

import torch


def gram_matrix(degree: int, dtype: torch.dtype = torch.float32, device=None) -> torch.Tensor:
    """A (k+1, k+1) with A_ij = 1 / (p_i + p_j + 1), powers highest first."""
    powers = torch.arange(degree, -1, -1, dtype=dtype, device=device)
    return 1.0 / (powers[:, None] + powers[None, :] + 1.0)


def poly_opt_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """∫₀¹ |P̂(λ) − P(λ)|² dλ for batched curves (..., 2, k+1) → (...).

    Shapes broadcast, so a (Q, 1, 2, k+1) prediction against (1, T, 2, k+1) targets gives the
    (Q, T) cost matrix; `pairwise_poly_opt_loss` does exactly that.
    """
    if pred.shape[-2] != 2 or target.shape[-2] != 2 or pred.shape[-1] != target.shape[-1]:
        raise ValueError(f"curves must be (..., 2, k+1) of one degree, got {pred.shape} and {target.shape}")
    error = pred - target  # (..., 2, k+1)
    gram = gram_matrix(pred.shape[-1] - 1, dtype=error.dtype, device=error.device)
    return torch.einsum("...ci,ij,...cj->...", error, gram, error)


def pairwise_poly_opt_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Cost matrix between predictions (Q, 2, k+1) and targets (T, 2, k+1) → (Q, T)."""
    return poly_opt_loss(pred[:, None], target[None, :])
