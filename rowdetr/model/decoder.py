"""The decoder: per layer, self-attention -> PolySampler + deformable cross-attention -> FFN.

Iterative refinement (the reference code never updated its curves between layers): layer i starts
from curve c_i, predicts a coefficient delta and outputs c_i + delta_i, which layer i+1 starts from.
Every c_i is detached, in the supervised output as well as in the layer's input (Deformable DETR's
iterative refinement, "look forward once" in DINO's terms): layer i's curve head is trained by layer
i's loss alone, learning to correct the curve it is handed, and a later layer's loss reaches earlier
layers only through the content queries, never through the curves they passed on. RT-DETR (v1 and
v2) differs here: in training it supervises layer i >= 1 with delta_i plus the previous layer's
undetached curve ("look forward twice"), so that loss trains the earlier curve heads too.
Layer 0 starts from the encoder's (detached) top-M proposals. Each layer has its own PolySampler,
curve head (delta, last layer zero-initialized) and logit head; the query position embedding, an
MLP over the flattened (2*(k+1)) input coefficients, is shared by all layers.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch.nn.functional as F
from torch import Tensor, nn

from .attention import MultiHeadAttention
from .config import RowDetrConfig
from .deformable_attention import MSDeformableAttention
from .mlp import MLP
from .poly_sampler import PolySampler
from .query_selection import classification_bias


class DecoderLayer(nn.Module):
    """Post-norm: self-attention (masked), deformable cross-attention, FFN."""

    def __init__(self, config: RowDetrConfig):
        super().__init__()
        d, p = config.d_model, config.dropout
        self.self_attn = MultiHeadAttention(d, config.decoder_heads, p)
        self.dropout1 = nn.Dropout(p)
        self.norm1 = nn.LayerNorm(d)
        self.cross_attn = MSDeformableAttention(d, config.decoder_heads, config.num_levels,
                                                config.num_reference_points, config.deform_points)
        self.dropout2 = nn.Dropout(p)
        self.norm2 = nn.LayerNorm(d)
        self.linear1 = nn.Linear(d, config.decoder_ffn)
        self.linear2 = nn.Linear(config.decoder_ffn, d)
        self.dropout3 = nn.Dropout(p)
        self.dropout4 = nn.Dropout(p)
        self.norm3 = nn.LayerNorm(d)

    def forward(self, tgt: Tensor, query_pos: Tensor, reference_points: Tensor, maps: list[Tensor],
                attn_mask: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """tgt, query_pos (B, Q, d); reference_points (B, Q, R, 2); maps L x (B, d, h_l, w_l).

        Returns tgt (B, Q, d), sampling locations (B, Q, H, L, P, 2), attention weights (B, Q, H, L, P).
        """
        q = k = tgt + query_pos
        tgt = self.norm1(tgt + self.dropout1(self.self_attn(q, k, tgt, attn_mask)))
        cross, locations, weights = self.cross_attn(tgt + query_pos, reference_points, maps)
        tgt = self.norm2(tgt + self.dropout2(cross))
        ffn = self.linear2(self.dropout3(F.relu(self.linear1(tgt))))
        return self.norm3(tgt + self.dropout4(ffn)), locations, weights


@dataclass
class DecoderOutput:
    """Per-layer lists (index 0 = first decoder layer), each entry over all Q decoder queries."""

    layer_curves: list[Tensor]  # (B, Q, 2, k+1): layer i's refined curve
    layer_logits: list[Tensor]  # (B, Q)
    # only with return_intermediates (else None):
    layer_input_curves: list[Tensor] | None = None  # (B, Q, 2, k+1): the curve layer i started from
    sampler_points: list[Tensor] | None = None  # (B, Q, S_p, 2)
    sampler_offsets: list[Tensor] | None = None  # (B, Q, S_p, N_p, 2)
    reference_points: list[Tensor] | None = None  # (B, Q, S_p*N_p, 2)
    attention_locations: list[Tensor] | None = None  # (B, Q, H, L, P, 2)
    attention_weights: list[Tensor] | None = None  # (B, Q, H, L, P)


class RowDecoder(nn.Module):
    def __init__(self, config: RowDetrConfig):
        super().__init__()
        d, k1 = config.d_model, config.num_coeffs
        self.num_coeffs = k1
        self.layers = nn.ModuleList(DecoderLayer(config) for _ in range(config.decoder_layers))
        self.samplers = nn.ModuleList(
            PolySampler(d, config.num_sample_points, config.num_offsets, config.offset_scale)
            for _ in range(config.decoder_layers)
        )
        self.query_pos_head = MLP(2 * k1, 2 * d, d, 2)
        self.curve_heads = nn.ModuleList(MLP(d, d, 2 * k1, 3) for _ in range(config.decoder_layers))
        self.score_heads = nn.ModuleList(nn.Linear(d, 1) for _ in range(config.decoder_layers))
        for head in self.curve_heads:
            head.zero_last()  # deltas start at exactly zero: layer outputs = the on-image proposals
        for head in self.score_heads:
            nn.init.constant_(head.bias, classification_bias())

    def forward(self, tgt: Tensor, curves: Tensor, level: Tensor, maps: list[Tensor],
                attn_mask: Tensor | None = None, return_intermediates: bool = False) -> DecoderOutput:
        """tgt (B, Q, d) content queries; curves (B, Q, 2, k+1) initial curves; level (B, Q) long;
        maps L x (B, d, h_l, w_l) the encoder features (for the PolySampler and deformable attention);
        attn_mask (Q, Q) bool, True = blocked."""
        B, Q = tgt.shape[:2]
        out = DecoderOutput(layer_curves=[], layer_logits=[])
        if return_intermediates:
            out.layer_input_curves, out.sampler_points, out.sampler_offsets = [], [], []
            out.reference_points, out.attention_locations, out.attention_weights = [], [], []
        current = curves.detach()  # (B, Q, 2, k+1)
        for i, layer in enumerate(self.layers):
            query_pos = self.query_pos_head(current.flatten(2))  # (B, Q, d)
            sampled = self.samplers[i](current, level, maps)
            tgt, locations, weights = layer(tgt, query_pos, sampled.reference_points, maps, attn_mask)
            delta = self.curve_heads[i](tgt).view(B, Q, 2, self.num_coeffs)  # (B, Q, 2, k+1)
            refined = current + delta  # (B, Q, 2, k+1)
            out.layer_curves.append(refined)
            out.layer_logits.append(self.score_heads[i](tgt).squeeze(-1))  # (B, Q)
            if return_intermediates:
                out.layer_input_curves.append(current)
                out.sampler_points.append(sampled.sample_points)
                out.sampler_offsets.append(sampled.offsets)
                out.reference_points.append(sampled.reference_points)
                out.attention_locations.append(locations)
                out.attention_weights.append(weights)
            current = refined.detach()
        return out
