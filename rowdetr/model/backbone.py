"""Backbones giving the stride 8/16/32 maps C3, C4, C5.

`ResNet` (18/34/50) uses torchvision's parameter names (``conv1``, ``bn1``, ``layer1``..``layer4``,
blocks with ``conv1/bn1/conv2/bn2(/conv3/bn3)`` and ``downsample.0/downsample.1``), so an ImageNet
state dict saved from torchvision or timm loads with `load_backbone_weights` (no ``fc``: the
classifier is not built). `TinyBackbone` is a few conv-BN-ReLU stages for CPU demos and tests.

Every backbone has ``out_channels`` (C3, C4, C5 channel counts) and returns ``[C3, C4, C5]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor, nn

from .config import RowDetrConfig


class FrozenBatchNorm2d(nn.Module):
    """BatchNorm2d with fixed statistics and affine parameters (buffers, same names as BatchNorm2d)."""

    def __init__(self, num_features: int, eps: float = 1e-5):
        super().__init__()
        self.eps = eps
        self.register_buffer("weight", torch.ones(num_features))
        self.register_buffer("bias", torch.zeros(num_features))
        self.register_buffer("running_mean", torch.zeros(num_features))
        self.register_buffer("running_var", torch.ones(num_features))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        state_dict.pop(prefix + "num_batches_tracked", None)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self, x: Tensor) -> Tensor:
        scale = self.weight * (self.running_var + self.eps).rsqrt()  # (C,)
        shift = self.bias - self.running_mean * scale  # (C,)
        return x * scale[None, :, None, None] + shift[None, :, None, None]


def _norm(frozen: bool):
    return FrozenBatchNorm2d if frozen else nn.BatchNorm2d


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None,
                 frozen_bn: bool = False):
        super().__init__()
        norm = _norm(frozen_bn)
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = norm(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = norm(planes)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """torchvision's ResNet v1.5 bottleneck (stride on the 3x3 conv)."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None,
                 frozen_bn: bool = False):
        super().__init__()
        norm = _norm(frozen_bn)
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = norm(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
        self.bn2 = norm(planes)
        self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
        self.bn3 = norm(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


RESNET_SPECS = {
    "resnet18": (BasicBlock, (2, 2, 2, 2)),
    "resnet34": (BasicBlock, (3, 4, 6, 3)),
    "resnet50": (Bottleneck, (3, 4, 6, 3)),
}


class ResNet(nn.Module):
    """ResNet without its classifier; forward returns [C3, C4, C5] (layer2, layer3, layer4)."""

    def __init__(self, name: str = "resnet18", frozen_bn: bool = False):
        super().__init__()
        if name not in RESNET_SPECS:
            raise ValueError(f"unknown ResNet {name!r}; choose one of {', '.join(RESNET_SPECS)}")
        block, layers = RESNET_SPECS[name]
        self.name = name
        self.frozen_bn = frozen_bn
        self.inplanes = 64
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = _norm(frozen_bn)(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = self._make_layer(block, 64, layers[0], 1)
        self.layer2 = self._make_layer(block, 128, layers[1], 2)
        self.layer3 = self._make_layer(block, 256, layers[2], 2)
        self.layer4 = self._make_layer(block, 512, layers[3], 2)
        self.out_channels = [128 * block.expansion, 256 * block.expansion, 512 * block.expansion]
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def _make_layer(self, block: type, planes: int, blocks: int, stride: int) -> nn.Sequential:
        downsample = None
        if stride != 1 or self.inplanes != planes * block.expansion:
            downsample = nn.Sequential(
                nn.Conv2d(self.inplanes, planes * block.expansion, 1, stride, bias=False),
                _norm(self.frozen_bn)(planes * block.expansion),
            )
        layers = [block(self.inplanes, planes, stride, downsample, self.frozen_bn)]
        self.inplanes = planes * block.expansion
        layers += [block(self.inplanes, planes, frozen_bn=self.frozen_bn) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))  # (B, 64, H/4, W/4)
        x = self.layer1(x)  # (B, 64|256, H/4, W/4)
        c3 = self.layer2(x)  # (B, 128|512, H/8, W/8)
        c4 = self.layer3(c3)  # (B, 256|1024, H/16, W/16)
        c5 = self.layer4(c4)  # (B, 512|2048, H/32, W/32)
        return [c3, c4, c5]


def _conv_bn_relu(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class TinyBackbone(nn.Module):
    """Five stride-2 conv-BN-ReLU stages (each with `depth` extra stride-1 convs): C3, C4, C5."""

    def __init__(self, channels: tuple[int, int, int] = (32, 64, 128), depth: int = 1):
        super().__init__()
        c3, c4, c5 = channels
        c2 = max(8, c3 // 2)

        def stage(cin: int, cout: int) -> nn.Sequential:
            extra = [_conv_bn_relu(cout, cout, 1) for _ in range(depth)]
            return nn.Sequential(_conv_bn_relu(cin, cout, 2), *extra)

        c1 = max(8, c2 // 2)
        self.stem = nn.Sequential(_conv_bn_relu(3, c1, 2), _conv_bn_relu(c1, c2, 2))
        self.stage3 = stage(c2, c3)
        self.stage4 = stage(c3, c4)
        self.stage5 = stage(c4, c5)
        self.out_channels = [c3, c4, c5]

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.stem(x)  # (B, c2, H/4, W/4)
        c3 = self.stage3(x)  # (B, c3, H/8, W/8)
        c4 = self.stage4(c3)  # (B, c4, H/16, W/16)
        c5 = self.stage5(c4)  # (B, c5, H/32, W/32)
        return [c3, c4, c5]


def build_backbone(config: RowDetrConfig) -> nn.Module:
    if config.backbone == "tiny":
        return TinyBackbone(config.tiny_channels, config.tiny_depth)
    return ResNet(config.backbone, frozen_bn=config.backbone_frozen_bn)


# ----------------------------------------------------------------------------------------------
# Loading ImageNet weights from a file

STRIP_PREFIXES = ("module.", "backbone.", "body.", "model.", "_orig_mod.")
IGNORED_PREFIXES = ("fc.",)  # the ImageNet classifier


@dataclass
class BackboneLoadReport:
    """What `load_backbone_weights` did: key names in the backbone's naming."""

    loaded: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)  # in the backbone, not in the file
    unexpected: list[str] = field(default_factory=list)  # in the file, not in the backbone
    ignored: list[str] = field(default_factory=list)  # fc.* and num_batches_tracked

    def summary(self) -> str:
        def few(keys: list[str]) -> str:
            return ", ".join(keys[:8]) + (f", ... ({len(keys)} in all)" if len(keys) > 8 else "")

        lines = [f"loaded {len(self.loaded)} tensors, ignored {len(self.ignored)}"]
        if self.missing:
            lines.append(f"missing from the file ({len(self.missing)}): {few(self.missing)}")
        if self.unexpected:
            lines.append(f"not used from the file ({len(self.unexpected)}): {few(self.unexpected)}")
        return "; ".join(lines)


def _strip(key: str) -> str:
    changed = True
    while changed:
        changed = False
        for prefix in STRIP_PREFIXES:
            if key.startswith(prefix):
                key, changed = key[len(prefix):], True
    return key


def load_backbone_weights(backbone: nn.Module, path: str | Path | dict, strict: bool = True
                          ) -> BackboneLoadReport:
    """Load a torchvision/timm ImageNet state dict (a file, or a dict) into `backbone`, offline.

    The file may hold the state dict itself or wrap it under "state_dict" or "model". Prefixes
    "module.", "backbone.", "body.", "model." are stripped; "fc.*" and "num_batches_tracked" are
    ignored. A tensor whose shape differs raises ValueError naming the key (nothing is loaded then).
    With `strict`, keys the backbone needs but the file lacks raise ValueError; otherwise they are
    only reported. Keys of the file that the backbone does not have are always only reported.
    """
    if isinstance(path, dict):
        state = path
    else:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"backbone weights file not found: {path}")
        state = torch.load(path, map_location="cpu", weights_only=True)
    for wrapper in ("state_dict", "model"):
        if isinstance(state, dict) and isinstance(state.get(wrapper), dict):
            state = state[wrapper]
    if not isinstance(state, dict):
        raise ValueError(f"{path}: expected a state dict (a dict of tensors), got {type(state).__name__}")

    own = backbone.state_dict()
    report = BackboneLoadReport()
    to_load: dict[str, Tensor] = {}
    for raw_key, value in state.items():
        key = _strip(raw_key)
        if key.startswith(IGNORED_PREFIXES) or key.endswith("num_batches_tracked"):
            report.ignored.append(key)
            continue
        if key not in own or not isinstance(value, Tensor):
            report.unexpected.append(key)
            continue
        if tuple(value.shape) != tuple(own[key].shape):
            raise ValueError(f"backbone weights {path if not isinstance(path, dict) else '(dict)'}: "
                             f"shape mismatch for {key!r}: file has {tuple(value.shape)}, "
                             f"the backbone expects {tuple(own[key].shape)} (a different architecture?)")
        to_load[key] = value
    report.missing = [k for k in own if k not in to_load and not k.endswith("num_batches_tracked")]
    if strict and report.missing:
        raise ValueError(f"backbone weights do not cover the backbone: {report.summary()}")
    backbone.load_state_dict(to_load, strict=False)
    report.loaded = sorted(to_load)
    return report
