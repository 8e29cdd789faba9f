"""2-D sin-cos position embedding for a feature map of any (h, w).

The map is flattened row-major, like ``x.flatten(2)`` of a (B, C, h, w) tensor: token t is at row
t // w and column t % w. The embedding of token (row, col) is::

    [sin(col * ω), cos(col * ω), sin(row * ω), cos(row * ω)],   ω_i = 1 / temperature^(i / (d/4))

with i = 0 .. d/4 - 1, so the first half encodes the column (x) and the second half the row (y).
It is computed for the actual map size at every call: non-square maps and sizes other than the
training size are the normal case.
"""

from __future__ import annotations

import torch
from torch import Tensor


def sincos_position_embedding_2d(h: int, w: int, dim: int, temperature: float = 10000.0,
                                 device: torch.device | None = None,
                                 dtype: torch.dtype = torch.float32) -> Tensor:
    """Return (h * w, dim) embeddings of a row-major flattened h x w map; dim divisible by 4."""
    if dim % 4:
        raise ValueError(f"the 2-D sin-cos embedding needs dim divisible by 4, got {dim}")
    rows = torch.arange(h, device=device, dtype=torch.float32)  # (h,)
    cols = torch.arange(w, device=device, dtype=torch.float32)  # (w,)
    row, col = torch.meshgrid(rows, cols, indexing="ij")  # (h, w) each: row index, column index
    quarter = dim // 4
    omega = 1.0 / temperature ** (torch.arange(quarter, device=device, dtype=torch.float32) / quarter)
    col_angle = col.reshape(-1, 1) * omega  # (h*w, d/4)
    row_angle = row.reshape(-1, 1) * omega  # (h*w, d/4)
    emb = torch.cat([col_angle.sin(), col_angle.cos(), row_angle.sin(), row_angle.cos()], dim=1)
    return emb.to(dtype)  # (h*w, dim)
