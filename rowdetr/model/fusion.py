"""Inference-time fusion: fold BatchNorm into convolutions and merge RepVGG branches.

In eval mode a BatchNorm is an affine map per channel, so conv → BN is one conv with a bias;
a RepVGG block's 3×3 and 1×1 branches (each conv → BN) are one 3×3 conv, which is why the
hybrid encoder is built from them (RT-DETR trains the two-branch form and deploys the fused
one). `fuse_for_inference` does both in place and returns the model; the outputs are the same
up to float rounding, the work per image is lower. Training checkpoints keep the unfused form:
fuse a copy you only predict with (the `Predictor` does).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .backbone import FrozenBatchNorm2d
from .encoder import ConvNormLayer, RepVggBlock

Norm = nn.BatchNorm2d | FrozenBatchNorm2d


def _norm_affine(norm: Norm) -> tuple[Tensor, Tensor]:
    """(scale, shift) with norm(x) = scale · x + shift per channel (eval mode)."""
    scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
    return scale, norm.bias - norm.running_mean * scale


@torch.no_grad()
def fold_conv_norm(conv: nn.Conv2d, norm: Norm) -> nn.Conv2d:
    """One conv (with bias) that computes norm(conv(x))."""
    scale, shift = _norm_affine(norm)
    fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding,
                      conv.dilation, conv.groups, bias=True).to(conv.weight)
    fused.weight.copy_(conv.weight * scale[:, None, None, None])
    bias = conv.bias if conv.bias is not None else torch.zeros_like(shift)
    fused.bias.copy_(bias * scale + shift)
    return fused


class FusedRepVgg(nn.Module):
    """A RepVGG block after re-parameterization: one 3×3 conv with bias, then SiLU."""

    def __init__(self, block: RepVggBlock):
        super().__init__()
        three = fold_conv_norm(block.conv1.conv, block.conv1.norm)
        one = fold_conv_norm(block.conv2.conv, block.conv2.norm)
        with torch.no_grad():
            three.weight.add_(F.pad(one.weight, [1, 1, 1, 1]))  # a 1×1 kernel is the centre of a 3×3
            three.bias.add_(one.bias)
        self.conv = three
        self.act = block.act

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.conv(x))


def _is_norm(module: nn.Module) -> bool:
    return isinstance(module, nn.BatchNorm2d | FrozenBatchNorm2d)


@torch.no_grad()
def fuse_for_inference(model: nn.Module) -> nn.Module:
    """Fuse every conv → norm pair and every RepVGG block of `model`, in place (eval mode)."""
    model.eval()
    for module in list(model.modules()):
        for name, child in list(module.named_children()):
            if isinstance(child, RepVggBlock):
                setattr(module, name, FusedRepVgg(child))
        if isinstance(module, ConvNormLayer) and _is_norm(module.norm):
            module.conv, module.norm = fold_conv_norm(module.conv, module.norm), nn.Identity()
        elif isinstance(module, nn.Sequential):
            children = list(module)
            for i in range(len(children) - 1):
                if isinstance(children[i], nn.Conv2d) and _is_norm(children[i + 1]):
                    module[i], module[i + 1] = fold_conv_norm(children[i], children[i + 1]), nn.Identity()
        else:  # ResNet style: convN followed by bnN
            for index in range(1, 4):
                conv, norm = getattr(module, f"conv{index}", None), getattr(module, f"bn{index}", None)
                if isinstance(conv, nn.Conv2d) and norm is not None and _is_norm(norm):
                    setattr(module, f"conv{index}", fold_conv_norm(conv, norm))
                    setattr(module, f"bn{index}", nn.Identity())
    return model
