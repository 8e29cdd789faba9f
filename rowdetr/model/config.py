"""Every size of the RowDetr network, in one dataclass.

`RowDetrConfig` is what a checkpoint stores (`to_dict()` / `from_dict()`), and what `build_model`
turns into a network. Four presets:

- ``"tiny"``: for unit tests (a few milliseconds per forward on a CPU, 160x96 input).
- ``"demo"``: small enough to train on a CPU at 320x192 (the shipped demo model).
- ``"full"``: the paper's RowDetr[resnet18] at 640x384.
- ``"fast"``: the paper's layout with a slimmer encoder and decoder (d_model 96, one RepVGG block per
  CSP layer at half width), sized for bench/model.py's target: on a CPU they may add at most 30 % to
  the backbone's own latency, where the paper's sizes add more than the backbone itself costs.

Conventions used everywhere in `rowdetr.model`:

- Images are (B, 3, H, W), ImageNet-normalized (see `rowdetr.model.rowdetr.normalize_images`).
  H and W must be multiples of 32 (the backbone's largest stride); any such size works with any
  config, `input_width` / `input_height` are the size the model is trained and exported at.
- A curve is (2, k+1) normalized polynomial coefficients, highest power first: row 0 is u(λ) = x/W,
  row 1 is v(λ) = y/H, λ in [0, 1], λ = 0 the end nearest the camera (bottom of the image).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

BACKBONES = ("resnet18", "resnet34", "resnet50", "tiny")
STRIDES = (8, 16, 32)


@dataclass
class RowDetrConfig:
    # Backbone ----------------------------------------------------------------------------------
    backbone: str = "resnet18"  # one of BACKBONES
    backbone_frozen_bn: bool = False  # FrozenBatchNorm2d in the backbone (for pretrained weights)
    tiny_channels: tuple[int, int, int] = (32, 64, 128)  # "tiny" backbone: C3, C4, C5 channels
    tiny_depth: int = 1  # "tiny" backbone: extra stride-1 convs per stage
    input_width: int = 640  # W, multiple of 32
    input_height: int = 384  # H, multiple of 32
    # Hybrid encoder ----------------------------------------------------------------------------
    d_model: int = 256
    encoder_heads: int = 8
    encoder_ffn: int = 1024
    dropout: float = 0.1  # encoder (AIFI) and decoder layers
    csp_blocks: int = 3  # RepVGG blocks per CSP block of the FPN/PAN
    csp_expansion: float = 1.0  # CSP hidden channels = expansion * d_model
    # Query selection ---------------------------------------------------------------------------
    num_queries: int = 100  # M
    prior_half_length: float = 0.25  # token prior: vertical segment of length 2*this (in v)
    # PolySampler -------------------------------------------------------------------------------
    num_sample_points: int = 3  # S_p, points at equidistant λ on each curve
    num_offsets: int = 2  # N_p, offset reference points per sample point
    offset_scale: float = 0.035  # s in s*tanh(.), normalized image units
    # Decoder -----------------------------------------------------------------------------------
    decoder_layers: int = 3
    decoder_heads: int = 8
    decoder_ffn: int = 1024
    deform_points: int = 1  # deformable sampling points per reference point, per head and level
    num_levels: int = 3  # feature levels (strides 8/16/32); only 3 is supported
    degree: int = 2  # k: polynomial degree of u(λ) and v(λ)
    # Denoising (training only) -----------------------------------------------------------------
    dn_groups: int = 5  # 0 switches denoising off
    dn_noise: float = 0.25  # σ of positives = dn_noise * (row half-extent), per coefficient
    dn_negative_ratio: float = 1.0  # negative slots per group = ratio * max targets per image

    def __post_init__(self) -> None:
        self.tiny_channels = tuple(int(c) for c in self.tiny_channels)
        self.validate()

    # ------------------------------------------------------------------------------------------
    @property
    def num_coeffs(self) -> int:
        """k + 1, the number of coefficients per coordinate."""
        return self.degree + 1

    @property
    def num_reference_points(self) -> int:
        """R = S_p * N_p reference points per query."""
        return self.num_sample_points * self.num_offsets

    def num_tokens(self, width: int | None = None, height: int | None = None) -> int:
        """Encoder tokens over the three levels (5040 at 640x384)."""
        w = self.input_width if width is None else width
        h = self.input_height if height is None else height
        return sum((w // s) * (h // s) for s in STRIDES)

    def validate(self) -> None:
        """Raise ValueError with a clear message for any inconsistent size."""

        def bad(msg: str) -> None:
            raise ValueError(f"RowDetrConfig: {msg}")

        if self.backbone not in BACKBONES:
            bad(f"backbone {self.backbone!r} is not one of {', '.join(BACKBONES)}")
        check_image_size(self.input_width, self.input_height, what="input_width x input_height")
        for name in ("d_model", "encoder_heads", "encoder_ffn", "csp_blocks", "num_queries",
                     "num_sample_points", "num_offsets", "decoder_layers", "decoder_heads",
                     "decoder_ffn", "deform_points", "degree", "tiny_depth"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < (0 if name == "tiny_depth" else 1):
                bad(f"{name} must be a positive integer, got {value!r}")
        if self.d_model % 4:
            bad(f"d_model must be divisible by 4 (2-D sin-cos embedding), got {self.d_model}")
        for name in ("encoder_heads", "decoder_heads"):
            if self.d_model % getattr(self, name):
                bad(f"d_model ({self.d_model}) must be divisible by {name} ({getattr(self, name)})")
        if self.num_levels != 3:
            bad(f"num_levels must be 3 (strides 8/16/32), got {self.num_levels}")
        if not 0.0 <= self.dropout < 1.0:
            bad(f"dropout must be in [0, 1), got {self.dropout}")
        if self.csp_expansion <= 0:
            bad(f"csp_expansion must be > 0, got {self.csp_expansion}")
        if not 0.0 < self.prior_half_length <= 0.5:
            bad(f"prior_half_length must be in (0, 0.5], got {self.prior_half_length}")
        if self.offset_scale < 0:
            bad(f"offset_scale must be >= 0, got {self.offset_scale}")
        if self.num_queries > self.num_tokens():
            bad(f"num_queries ({self.num_queries}) exceeds the {self.num_tokens()} encoder tokens "
                f"of a {self.input_width}x{self.input_height} image")
        if not isinstance(self.dn_groups, int) or self.dn_groups < 0:
            bad(f"dn_groups must be an integer >= 0, got {self.dn_groups!r}")
        if self.dn_noise < 0 or self.dn_negative_ratio < 0:
            bad("dn_noise and dn_negative_ratio must be >= 0")
        if len(self.tiny_channels) != 3 or min(self.tiny_channels) < 1:
            bad(f"tiny_channels must be three positive channel counts, got {self.tiny_channels}")

    # ------------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RowDetrConfig:
        """Inverse of `to_dict`. Unknown keys are an error (a checkpoint from another version)."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"RowDetrConfig.from_dict: unknown key(s) {unknown}; "
                             f"known keys are {sorted(known)}")
        return cls(**data)

    def replace(self, **changes: Any) -> RowDetrConfig:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


def check_image_size(width: int, height: int, what: str = "image") -> None:
    """Raise ValueError unless both sides are positive multiples of 32."""
    if width <= 0 or height <= 0 or width % 32 or height % 32:
        raise ValueError(f"{what} is {width}x{height} (W x H): both sides must be positive multiples "
                         f"of 32, the backbone's largest stride (e.g. 640x384, 320x192)")


def tiny_config(**overrides: Any) -> RowDetrConfig:
    """A few-millisecond model for tests: tiny backbone, d_model 32, 2 decoder layers, 160x96."""
    base = dict(backbone="tiny", tiny_channels=(16, 32, 64), tiny_depth=0, input_width=160,
                input_height=96, d_model=32, encoder_heads=4, encoder_ffn=64, dropout=0.0,
                csp_blocks=1, num_queries=12, decoder_layers=2, decoder_heads=4, decoder_ffn=64,
                dn_groups=2)
    base.update(overrides)
    return RowDetrConfig(**base)


def demo_config(**overrides: Any) -> RowDetrConfig:
    """Small enough to train on a CPU: tiny backbone, d_model 64, 320x192."""
    base = dict(backbone="tiny", tiny_channels=(48, 96, 192), tiny_depth=1, input_width=320,
                input_height=192, d_model=64, encoder_heads=4, encoder_ffn=256, dropout=0.0,
                csp_blocks=1, num_queries=30, decoder_layers=3, decoder_heads=4, decoder_ffn=256,
                dn_groups=3)
    base.update(overrides)
    return RowDetrConfig(**base)


def full_config(**overrides: Any) -> RowDetrConfig:
    """The paper's sizes: RowDetr[resnet18] at 640x384 (other backbones via backbone=...)."""
    return RowDetrConfig(**overrides)


def fast_config(**overrides: Any) -> RowDetrConfig:
    """RowDetr[resnet18] at 640x384 with a CPU-friendly encoder/decoder (bench/model.py's target)."""
    base = dict(d_model=96, encoder_heads=4, encoder_ffn=384, csp_blocks=1, csp_expansion=0.5,
                decoder_heads=4, decoder_ffn=384)
    base.update(overrides)
    return RowDetrConfig(**base)


PRESETS = {"tiny": tiny_config, "demo": demo_config, "full": full_config, "fast": fast_config}


def get_config(name: str, **overrides: Any) -> RowDetrConfig:
    """A preset by name ("tiny", "demo", "full", "fast"), with fields overridden."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name](**overrides)
