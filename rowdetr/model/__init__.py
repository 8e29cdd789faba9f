"""The RowDetr network (RT-DETR-style, rows as polynomial curves).

    from rowdetr.model import build_model, get_config, normalize_images
    model = build_model(get_config("demo"))
    out = model(normalize_images(uint8_images))          # RowDetrOutput
    out.curves  # (B, M, 2, k+1) normalized coefficients, highest power first; out.logits (B, M)
"""

from .backbone import BackboneLoadReport, ResNet, TinyBackbone, build_backbone, load_backbone_weights
from .config import PRESETS, RowDetrConfig, demo_config, fast_config, full_config, get_config, tiny_config
from .curves import evaluate_curves
from .deformable_attention import MSDeformableAttention
from .denoising import DenoisingMeta, dn_attention_mask
from .poly_sampler import PolySampler
from .rowdetr import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    RowDetr,
    RowDetrOutput,
    build_model,
    count_parameters,
    normalize_images,
)

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "PRESETS",
    "BackboneLoadReport",
    "DenoisingMeta",
    "MSDeformableAttention",
    "PolySampler",
    "ResNet",
    "RowDetr",
    "RowDetrConfig",
    "RowDetrOutput",
    "TinyBackbone",
    "build_backbone",
    "build_model",
    "count_parameters",
    "demo_config",
    "dn_attention_mask",
    "evaluate_curves",
    "fast_config",
    "full_config",
    "get_config",
    "load_backbone_weights",
    "normalize_images",
    "tiny_config",
]
