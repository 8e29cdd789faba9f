"""RowDetr: backbone -> hybrid encoder -> query selection -> (DN +) decoder, and its typed output.

Input: (B, 3, H, W) float images, H and W multiples of 32, normalized with the ImageNet mean and
std (`normalize_images` does it from uint8 or [0, 1] images). Output: `RowDetrOutput`, curves as
(2, k+1) normalized coefficients (u = x/W, v = y/H, highest power first, λ = 0 nearest the camera)
and one logit per curve (sigmoid = probability that the curve is a row).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .backbone import build_backbone
from .config import RowDetrConfig, check_image_size, get_config
from .decoder import RowDecoder
from .denoising import DenoisingGenerator, DenoisingMeta
from .encoder import HybridEncoder
from .query_selection import QuerySelection, flatten_maps

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def normalize_images(images: Tensor) -> Tensor:
    """uint8 (0..255) or float ([0, 1]) images, (3, H, W) or (B, 3, H, W), RGB -> ImageNet-normalized float.

    A 3-D input gets a batch dimension of 1.
    """
    if images.dim() == 3:
        images = images[None]
    if images.dim() != 4 or images.shape[1] != 3:
        raise ValueError(f"expected (B, 3, H, W) or (3, H, W) RGB images, got shape {tuple(images.shape)}")
    # One new tensor, the same arithmetic in place: each fresh full-size tensor costs page faults, which
    # weigh on a predictor as much as the arithmetic does.
    x = images.to(torch.float32, copy=True)
    if images.dtype == torch.uint8:
        x.div_(255.0)
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 3, 1, 1)
    return x.sub_(mean).div_(std)


@dataclass
class RowDetrOutput:
    """Everything a forward pass gives. B images, M = num_queries, k = degree, L = 3 levels,
    H_a = decoder heads, P = deformable points per head and level (S_p * N_p * deform_points)."""

    curves: Tensor  # (B, M, 2, k+1): last decoder layer
    logits: Tensor  # (B, M)
    layer_curves: list[Tensor]  # per decoder layer, (B, M, 2, k+1); [-1] is `curves`
    layer_logits: list[Tensor]  # per decoder layer, (B, M)
    encoder_curves: Tensor  # (B, M, 2, k+1): the top-M encoder proposals (with gradient)
    encoder_logits: Tensor  # (B, M)
    encoder_token_index: Tensor  # (B, M) long: index into the flattened tokens (level-major, row-major)
    encoder_level: Tensor  # (B, M) long: 0 (stride 8), 1 (16), 2 (32)
    image_size: tuple[int, int]  # (W, H) of the input tensor
    # Denoising (training with targets, and at least one target in the batch; else None):
    dn_layer_curves: list[Tensor] | None = None  # per decoder layer, (B, Ndn, 2, k+1)
    dn_layer_logits: list[Tensor] | None = None  # per decoder layer, (B, Ndn)
    dn_meta: DenoisingMeta | None = None
    # Only with return_intermediates=True (else None); lists over decoder layers, [-1] = last layer,
    # matching queries only:
    layer_input_curves: list[Tensor] | None = None  # (B, M, 2, k+1): curve layer i started from
    sampler_points: list[Tensor] | None = None  # (B, M, S_p, 2) normalized (u, v)
    sampler_offsets: list[Tensor] | None = None  # (B, M, S_p, N_p, 2) normalized
    reference_points: list[Tensor] | None = None  # (B, M, S_p*N_p, 2) normalized
    attention_locations: list[Tensor] | None = None  # (B, M, H_a, L, P, 2) normalized (u, v)
    attention_weights: list[Tensor] | None = None  # (B, M, H_a, L, P), sum over (L, P) = 1

    @property
    def scores(self) -> Tensor:
        """(B, M) probabilities, sigmoid of `logits`."""
        return self.logits.sigmoid()


class RowDetr(nn.Module):
    def __init__(self, config: RowDetrConfig):
        super().__init__()
        config.validate()
        self.config = config
        self.backbone = build_backbone(config)
        self.encoder = HybridEncoder(self.backbone.out_channels, config)
        self.query_selection = QuerySelection(config)
        self.denoising = DenoisingGenerator(config)
        self.decoder = RowDecoder(config)

    def forward(self, images: Tensor, targets: list[Tensor] | None = None,
                return_intermediates: bool = False) -> RowDetrOutput:
        """images (B, 3, H, W) normalized; targets (training): one (n_b, 2, k+1) tensor per image.

        Denoising queries are added only in training mode with targets; in eval mode targets are
        ignored. Intermediates cost nothing unless asked for.
        """
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"expected (B, 3, H, W) images, got shape {tuple(images.shape)}")
        B, _, H, W = images.shape
        check_image_size(int(W), int(H), what="input image")
        if targets is not None and len(targets) != B:
            raise ValueError(f"got {len(targets)} target tensors for {B} images")

        maps = self.encoder(self.backbone(images))  # 3 x (B, d, H/s, W/s), s = 8, 16, 32
        memory, shapes, token_level = flatten_maps(maps)  # (B, N, d), [(h, w)], (N,)
        sel = self.query_selection(memory, shapes, token_level)
        M = sel.features.shape[1]

        dn = None
        if self.training and targets is not None:
            dn = self.denoising(targets, M)
        if dn is None:
            tgt, curves, level, mask, num_dn = sel.features, sel.curves, sel.level, None, 0
        else:
            tgt = torch.cat([dn.features, sel.features], dim=1)  # (B, Ndn + M, d)
            curves = torch.cat([dn.curves, sel.curves], dim=1)  # (B, Ndn + M, 2, k+1)
            level = torch.cat([dn.level, sel.level], dim=1)  # (B, Ndn + M)
            mask, num_dn = dn.attn_mask, dn.meta.num_dn_queries

        dec = self.decoder(tgt, curves, level, maps, mask, return_intermediates)

        def matching(xs: list[Tensor] | None) -> list[Tensor] | None:
            return None if xs is None else [x[:, num_dn:] for x in xs]

        out = RowDetrOutput(
            curves=dec.layer_curves[-1][:, num_dn:],
            logits=dec.layer_logits[-1][:, num_dn:],
            layer_curves=matching(dec.layer_curves),
            layer_logits=matching(dec.layer_logits),
            encoder_curves=sel.proposal_curves,
            encoder_logits=sel.proposal_logits,
            encoder_token_index=sel.token_index,
            encoder_level=sel.level,
            image_size=(int(W), int(H)),
        )
        if dn is not None:
            out.dn_layer_curves = [x[:, :num_dn] for x in dec.layer_curves]
            out.dn_layer_logits = [x[:, :num_dn] for x in dec.layer_logits]
            out.dn_meta = dn.meta
        if return_intermediates:
            out.layer_input_curves = matching(dec.layer_input_curves)
            out.sampler_points = matching(dec.sampler_points)
            out.sampler_offsets = matching(dec.sampler_offsets)
            out.reference_points = matching(dec.reference_points)
            out.attention_locations = matching(dec.attention_locations)
            out.attention_weights = matching(dec.attention_weights)
        return out


def build_model(config: RowDetrConfig | str = "full") -> RowDetr:
    """A RowDetr from a config, or from a preset name ("tiny", "demo", "full", "fast")."""
    if isinstance(config, str):
        config = get_config(config)
    return RowDetr(config)


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)
