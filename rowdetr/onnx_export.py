"""A checkpoint's network as an ONNX file of standard operators, for ONNX Runtime (`rowdetr.onnx_predictor`).

The graph takes (B, H, W, 3) RGB uint8 images at the model's input size, any B, and returns what the
predictor reads from a forward pass: the last decoder layer's curves (B, M, 2, k+1) and scores (B, M)
(sigmoid of the logits). The ImageNet normalization is part of the graph. Deformable attention and the
PolySampler are plain bilinear `grid_sample` calls in the model, so they become ONNX GridSample nodes
(opset 16 and later): no custom kernels, and any ONNX runtime can run the file.

The file carries the checkpoint's model version, weights digest and config in its metadata, so it runs
without the checkpoint and a file that belongs to another checkpoint is told apart. Exported on first use,
a checkpoint's file is cached under `cache_root()/onnx`, named by a key over the weights, the config, the
model's source code and the exporter, so a changed model never runs from a stale file.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from rowdetr.checkpoint import load_checkpoint, weights_digest
from rowdetr.inspect.viewer_assets import cache_root
from rowdetr.model import IMAGENET_MEAN, IMAGENET_STD, RowDetr, RowDetrConfig
from rowdetr.model.fusion import fuse_for_inference

OPSET = 18  # GridSample needs 16; 18 is the exporter's own default
INPUT_NAME = "images"
OUTPUT_NAMES = ("curves", "scores")
MODEL_SOURCE = Path(__file__).resolve().parent / "model"
#: metadata keys of an exported file
VERSION_KEY, DIGEST_KEY, CONFIG_KEY = "rowdetr.model_version", "rowdetr.weights_sha256", "rowdetr.config"
QUANTIZATION_KEY = "rowdetr.quantization"  # only in a file `rowdetr quantize` wrote: how it was calibrated


class ExportedNetwork(nn.Module):
    """The network as the exported graph computes it: uint8 images in, the last layer's curves and scores out.

    The images are normalized channels last, as they come, against the mean and deviation repeated along an
    image row: `normalize_images`' arithmetic in its order. ONNX Runtime's layout passes move the normalization
    channels last whichever way the graph has it, and there a 3-element constant on the innermost axis is a
    broadcast it computes slowly; a constant as long as the row is not.
    """

    def __init__(self, model: RowDetr, width: int):
        super().__init__()
        self.model = model
        self.register_buffer("row_mean", torch.tensor(IMAGENET_MEAN).repeat(width), persistent=False)
        self.register_buffer("row_std", torch.tensor(IMAGENET_STD).repeat(width), persistent=False)

    def forward(self, images: Tensor) -> tuple[Tensor, Tensor]:
        """images (B, H, W, 3) RGB uint8 -> curves (B, M, 2, k+1), scores (B, M)."""
        batch, height, width, channels = images.shape
        rows = images.to(torch.float32).reshape(batch, height, width * channels)
        normalized = ((rows / 255.0 - self.row_mean) / self.row_std).reshape(batch, height, width, channels)
        output = self.model(normalized.permute(0, 3, 1, 2))
        return output.curves, output.scores


@dataclass(frozen=True)
class ExportedModel:
    """What an exported file says about itself (its metadata)."""

    path: Path
    model_version: str
    weights_sha256: str
    config: RowDetrConfig
    quantization: str | None = None  # how an int8 file was quantized (`rowdetr.quantize`); None: fp32


def export_model(model: RowDetr, config: RowDetrConfig, model_version: str, out: Path | str) -> ExportedModel:
    """Write `model` to `out` as ONNX. The model is fused for inference in place: pass one you only predict with.

    Written to a temporary file first and then renamed, so a reader never sees half a file.
    """
    out = Path(out)
    digest = weights_digest(model.state_dict())
    network = ExportedNetwork(fuse_for_inference(model), config.input_width).eval()
    example = torch.zeros(2, config.input_height, config.input_width, 3, dtype=torch.uint8)
    batch = torch.export.Dim("batch", min=1, max=4096)
    exporter_log = logging.getLogger("torch.onnx")
    level = exporter_log.level
    # The exporter warns about torchvision operators this network never uses, and about its own internals.
    exporter_log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            program = torch.onnx.export(network, (example,), dynamo=True, opset_version=OPSET, verbose=False,
                                        input_names=[INPUT_NAME], output_names=list(OUTPUT_NAMES),
                                        dynamic_shapes={"images": {0: batch}})
    finally:
        exporter_log.setLevel(level)
    program.model.metadata_props.update({VERSION_KEY: model_version, DIGEST_KEY: digest,
                                         CONFIG_KEY: json.dumps(config.to_dict(), sort_keys=True)})
    out.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    os.close(handle)
    try:
        program.save(temporary, external_data=False)
        os.replace(temporary, out)
    finally:
        Path(temporary).unlink(missing_ok=True)
    return ExportedModel(out, model_version, digest, config)


def export_checkpoint(checkpoint: Path | str, out: Path | str) -> ExportedModel:
    """`rowdetr export-onnx CKPT OUT.onnx`: the checkpoint's network as an ONNX file."""
    loaded = load_checkpoint(checkpoint)
    return export_model(loaded.model, loaded.config, loaded.model_version, out)


def read_metadata(path: Path | str, metadata: dict[str, str]) -> ExportedModel:
    """An exported file's description from its metadata map (as ONNX Runtime reads it); ValueError if it has none."""
    missing = [key for key in (VERSION_KEY, DIGEST_KEY, CONFIG_KEY) if key not in metadata]
    if missing:
        raise ValueError(f"{path}: not written by `rowdetr export-onnx` (its metadata lacks {', '.join(missing)})")
    config = RowDetrConfig.from_dict(json.loads(metadata[CONFIG_KEY]))
    return ExportedModel(Path(path), metadata[VERSION_KEY], metadata[DIGEST_KEY], config,
                         metadata.get(QUANTIZATION_KEY))


def source_digest() -> str:
    """A digest of the model's code and of this exporter: a change to either makes cached files stale."""
    digest = hashlib.sha256()
    for path in sorted(MODEL_SOURCE.glob("*.py")) + [Path(__file__).resolve()]:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def cache_key(weights_sha256: str, config: RowDetrConfig) -> str:
    """The name of a network's cached ONNX file: its weights, its config, the model's code, the exporter."""
    parts = [weights_sha256, json.dumps(config.to_dict(), sort_keys=True), source_digest(), str(OPSET),
             torch.__version__]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:24]


def cached_export(checkpoint: Path | str, cache_dir: Path | None = None) -> Path:
    """The ONNX file of `checkpoint`'s network, exported into the cache folder on first use (seconds)."""
    loaded = load_checkpoint(checkpoint)
    digest = weights_digest(loaded.model.state_dict())
    path = (cache_dir or cache_root() / "onnx") / f"{cache_key(digest, loaded.config)}.onnx"
    if not path.is_file():
        export_model(loaded.model, loaded.config, loaded.model_version, path)
    return path


__all__ = ["OPSET", "QUANTIZATION_KEY", "ExportedModel", "ExportedNetwork", "cached_export", "export_checkpoint",
           "export_model", "read_metadata"]
