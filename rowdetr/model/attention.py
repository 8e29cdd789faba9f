"""Multi-head attention from plain Linear layers (no fused kernels: exports and quantizes cleanly)."""

from __future__ import annotations

import math

from torch import Tensor, nn


class MultiHeadAttention(nn.Module):
    """Scaled dot-product attention with separate q/k/v/out projections.

    ``attn_mask`` is boolean, True where attention is NOT allowed, shape (Lq, Lk) or (B, Lq, Lk).
    Every query must be allowed at least one key.
    """

    def __init__(self, d_model: int, num_heads: int, dropout: float = 0.0):
        super().__init__()
        if d_model % num_heads:
            raise ValueError(f"d_model ({d_model}) must be divisible by num_heads ({num_heads})")
        self.num_heads = num_heads
        self.head_dim = d_model // num_heads
        self.q_proj = nn.Linear(d_model, d_model)
        self.k_proj = nn.Linear(d_model, d_model)
        self.v_proj = nn.Linear(d_model, d_model)
        self.out_proj = nn.Linear(d_model, d_model)
        self.dropout = nn.Dropout(dropout)
        for lin in (self.q_proj, self.k_proj, self.v_proj, self.out_proj):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)

    def forward(self, query: Tensor, key: Tensor, value: Tensor, attn_mask: Tensor | None = None) -> Tensor:
        B, Lq, d = query.shape
        Lk = key.shape[1]
        H, hd = self.num_heads, self.head_dim
        q = self.q_proj(query).view(B, Lq, H, hd).transpose(1, 2)  # (B, H, Lq, hd)
        k = self.k_proj(key).view(B, Lk, H, hd).transpose(1, 2)  # (B, H, Lk, hd)
        v = self.v_proj(value).view(B, Lk, H, hd).transpose(1, 2)  # (B, H, Lk, hd)
        scores = (q @ k.transpose(-2, -1)) * (1.0 / math.sqrt(hd))  # (B, H, Lq, Lk)
        if attn_mask is not None:
            mask = attn_mask if attn_mask.dim() == 2 else attn_mask[:, None]  # (Lq, Lk) | (B, 1, Lq, Lk)
            scores = scores.masked_fill(mask, float("-inf"))
        attn = self.dropout(scores.softmax(dim=-1))  # (B, H, Lq, Lk)
        out = (attn @ v).transpose(1, 2).reshape(B, Lq, d)  # (B, Lq, d)
        return self.out_proj(out)
