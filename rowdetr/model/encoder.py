"""The hybrid encoder (RT-DETR): projections, AIFI on the stride-32 map, FPN + PAN fusion.

    C3, C4, C5 --1x1 conv+BN--> P3, P4, P5 (d_model each)
    P5 --AIFI (one transformer encoder layer with a 2-D sin-cos position embedding)--> P5'
    top-down FPN:  P5' -> lateral -> up + P4 -> CSP -> F4;  F4 -> lateral -> up + P3 -> CSP -> N3
    bottom-up PAN: N3 -> 3x3 s2 -> + F4 lateral -> CSP -> N4;  N4 -> 3x3 s2 -> + P5 lateral -> CSP -> N5
    returns [N3, N4, N5]: (B, d, H/8, W/8), (B, d, H/16, W/16), (B, d, H/32, W/32)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .attention import MultiHeadAttention
from .config import RowDetrConfig
from .position_encoding import sincos_position_embedding_2d


class ConvNormLayer(nn.Module):
    """Conv (no bias) + BatchNorm + optional activation."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int = 1, act: bool = True):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel, stride, (kernel - 1) // 2, bias=False)
        self.norm = nn.BatchNorm2d(cout)
        self.act = nn.SiLU(inplace=True) if act else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.norm(self.conv(x)))


class RepVggBlock(nn.Module):
    """RepVGG-style block: 3x3 conv-BN + 1x1 conv-BN, summed, SiLU (trained in this two-branch form)."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv1 = ConvNormLayer(channels, channels, 3, act=False)
        self.conv2 = ConvNormLayer(channels, channels, 1, act=False)
        self.act = nn.SiLU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.conv1(x) + self.conv2(x))


class CSPRepLayer(nn.Module):
    """CSP block: two 1x1 branches, one through `num_blocks` RepVGG blocks, summed (+1x1 if needed)."""

    def __init__(self, cin: int, cout: int, num_blocks: int = 3, expansion: float = 1.0):
        super().__init__()
        hidden = max(1, int(cout * expansion))
        self.conv1 = ConvNormLayer(cin, hidden, 1)
        self.conv2 = ConvNormLayer(cin, hidden, 1)
        self.bottlenecks = nn.Sequential(*[RepVggBlock(hidden) for _ in range(num_blocks)])
        self.conv3 = ConvNormLayer(hidden, cout, 1) if hidden != cout else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        return self.conv3(self.bottlenecks(self.conv1(x)) + self.conv2(x))


class TransformerEncoderLayer(nn.Module):
    """Post-norm transformer encoder layer (AIFI); position added to queries and keys only."""

    def __init__(self, d_model: int, num_heads: int, ffn_dim: int, dropout: float = 0.1):
        super().__init__()
        self.self_attn = MultiHeadAttention(d_model, num_heads, dropout)
        self.dropout1 = nn.Dropout(dropout)
        self.norm1 = nn.LayerNorm(d_model)
        self.linear1 = nn.Linear(d_model, ffn_dim)
        self.linear2 = nn.Linear(ffn_dim, d_model)
        self.dropout2 = nn.Dropout(dropout)
        self.dropout3 = nn.Dropout(dropout)
        self.norm2 = nn.LayerNorm(d_model)

    def forward(self, src: Tensor, pos: Tensor) -> Tensor:
        """src (B, N, d), pos (N, d) or (B, N, d) -> (B, N, d)."""
        q = k = src + pos
        src = self.norm1(src + self.dropout1(self.self_attn(q, k, src)))
        ffn = self.linear2(self.dropout2(F.gelu(self.linear1(src))))
        return self.norm2(src + self.dropout3(ffn))


class HybridEncoder(nn.Module):
    def __init__(self, in_channels: list[int], config: RowDetrConfig):
        super().__init__()
        d = config.d_model
        self.d_model = d
        self.input_proj = nn.ModuleList(
            nn.Sequential(nn.Conv2d(c, d, 1, bias=False), nn.BatchNorm2d(d)) for c in in_channels
        )
        self.aifi = TransformerEncoderLayer(d, config.encoder_heads, config.encoder_ffn, config.dropout)

        def csp() -> CSPRepLayer:
            return CSPRepLayer(2 * d, d, config.csp_blocks, config.csp_expansion)

        # top-down: index 0 acts on P5' (-> joins P4), index 1 on F4 (-> joins P3)
        self.lateral_convs = nn.ModuleList(ConvNormLayer(d, d, 1) for _ in range(2))
        self.fpn_blocks = nn.ModuleList(csp() for _ in range(2))
        # bottom-up: index 0 N3 -> joins F4, index 1 N4 -> joins P5'
        self.downsample_convs = nn.ModuleList(ConvNormLayer(d, d, 3, stride=2) for _ in range(2))
        self.pan_blocks = nn.ModuleList(csp() for _ in range(2))

    def forward(self, feats: list[Tensor]) -> list[Tensor]:
        """feats [C3, C4, C5] -> three (B, d, h_l, w_l) maps at strides 8, 16, 32."""
        proj = [p(f) for p, f in zip(self.input_proj, feats, strict=True)]  # 3 x (B, d, h_l, w_l)

        B, d, h, w = proj[2].shape
        src = proj[2].flatten(2).transpose(1, 2)  # (B, h*w, d), row-major tokens
        pos = sincos_position_embedding_2d(h, w, d, device=src.device, dtype=src.dtype)  # (h*w, d)
        proj[2] = self.aifi(src, pos).transpose(1, 2).reshape(B, d, h, w)  # (B, d, H/32, W/32)

        # top-down FPN
        inner = [proj[2]]  # coarsest first; inner[0] is the current top
        for i, low_idx in enumerate((1, 0)):
            high = self.lateral_convs[i](inner[0])  # (B, d, h_high, w_high)
            inner[0] = high
            low = proj[low_idx]  # (B, d, h_low, w_low) = 2x the high map
            up = F.interpolate(high, size=low.shape[-2:], mode="nearest")
            inner.insert(0, self.fpn_blocks[i](torch.cat([up, low], dim=1)))  # (B, d, h_low, w_low)
        # inner = [N3, F4 (after lateral), P5' (after lateral)]

        # bottom-up PAN
        outs = [inner[0]]
        for i in range(2):
            down = self.downsample_convs[i](outs[-1])  # (B, d, h/2, w/2)
            outs.append(self.pan_blocks[i](torch.cat([down, inner[i + 1]], dim=1)))
        return outs  # [(B, d, H/8, W/8), (B, d, H/16, W/16), (B, d, H/32, W/32)]
