"""Small helpers on curve tensors (..., 2, k+1): normalized coefficients, highest power first."""

from __future__ import annotations

import torch
from torch import Tensor


def evaluate_curves(curves: Tensor, lam: Tensor) -> Tensor:
    """Points of `curves` (..., 2, k+1) at parameters `lam` (S,): returns (..., S, 2) as (u, v)."""
    k = curves.shape[-1] - 1
    powers = torch.arange(k, -1, -1, device=lam.device, dtype=lam.dtype)  # (k+1,): k .. 0
    basis = lam[:, None] ** powers  # (S, k+1)
    # the basis times the curves' transpose, not the transpose of their product: a runtime folds the transpose
    # into the product (ONNX Runtime's FusedMatMul) instead of copying the small result element by element
    return basis @ curves.transpose(-1, -2)  # (..., S, 2)


def line_curves(start: Tensor, end: Tensor, degree: int) -> Tensor:
    """Straight segments as degree-k curves: start (..., 2) at λ=0, end (..., 2) at λ=1 -> (..., 2, k+1)."""
    curves = start.new_zeros(*start.shape[:-1], 2, degree + 1)  # (..., 2, k+1)
    curves[..., degree - 1] = end - start  # coefficient of λ^1
    curves[..., degree] = start  # constant term
    return curves


def equidistant_lambdas(n: int, device: torch.device | None = None, dtype: torch.dtype = torch.float32
                        ) -> Tensor:
    """n equidistant λ in [0, 1] (both ends included); λ = 0.5 when n == 1. Shape (n,)."""
    if n == 1:
        return torch.full((1,), 0.5, device=device, dtype=dtype)
    return torch.linspace(0.0, 1.0, n, device=device, dtype=dtype)
