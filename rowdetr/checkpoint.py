"""Checkpoint files: the model config, the weights, a model_version, and (while training) the rest.

A checkpoint is a `torch.save`d dict:

    {"format": "rowdetr-checkpoint/1", "model_version": "demo-3f9c2a1b", "config": {...},
     "weights": state_dict, "weights_sha256": "...", "training": {...} | absent}

`weights` are the weights to predict with (the EMA weights when training used EMA).
`model_version` names the model everywhere predictions are stored (the server caches
predictions per model_version), so it is derived from the weights' digest: two different
models never share a version, retraining never silently reuses one. Loading checks the format,
the config (unknown keys are an error), the digest (a truncated or edited file is refused),
and that the weights fit the architecture exactly.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from rowdetr.model import RowDetr, RowDetrConfig, build_model

FORMAT = "rowdetr-checkpoint/1"


class CheckpointError(ValueError):
    def __init__(self, path: Path | str, reason: str):
        self.path = Path(path)
        super().__init__(f"{path}: {reason}")


def weights_digest(state_dict: dict[str, torch.Tensor]) -> str:
    digest = hashlib.sha256()
    for name in sorted(state_dict):
        tensor = state_dict[name].detach().cpu().contiguous()
        digest.update(name.encode())
        digest.update(str(tuple(tensor.shape)).encode())
        digest.update(tensor.view(-1).view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


@dataclass
class LoadedCheckpoint:
    model: RowDetr
    config: RowDetrConfig
    model_version: str
    training: dict[str, Any] | None


def save_checkpoint(
    path: Path | str,
    model: torch.nn.Module,
    config: RowDetrConfig,
    name: str,
    training: dict[str, Any] | None = None,
) -> str:
    """Write atomically (temp file, then rename: a crash mid-save keeps the previous file)."""
    path = Path(path)
    weights = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    digest = weights_digest(weights)
    version = f"{name}-{digest[:8]}"
    payload: dict[str, Any] = {
        "format": FORMAT,
        "model_version": version,
        "config": config.to_dict(),
        "weights": weights,
        "weights_sha256": digest,
    }
    if training is not None:
        payload["training"] = training
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return version


def read_checkpoint(path: Path | str) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "no such checkpoint file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:  # noqa: BLE001 - any unpickling failure means the same to a user
        raise CheckpointError(path, f"not a readable checkpoint ({type(error).__name__}: {error})") from error
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(path, f"not a RowDetr checkpoint (expected format {FORMAT!r})")
    for key in ("model_version", "config", "weights", "weights_sha256"):
        if key not in payload:
            raise CheckpointError(path, f"checkpoint lacks {key!r}")
    if not isinstance(payload["model_version"], str) or not payload["model_version"]:
        raise CheckpointError(path, "model_version must be a non-empty string")
    return payload


def load_checkpoint(path: Path | str, device: str | torch.device = "cpu") -> LoadedCheckpoint:
    payload = read_checkpoint(path)
    try:
        config = RowDetrConfig.from_dict(payload["config"])
    except (TypeError, ValueError) as error:
        raise CheckpointError(path, f"invalid model config: {error}") from error
    if weights_digest(payload["weights"]) != payload["weights_sha256"]:
        raise CheckpointError(path, "weights do not match their recorded sha256 (corrupted or edited file)")
    model = build_model(config)
    try:
        missing, unexpected = model.load_state_dict(payload["weights"], strict=False)
    except RuntimeError as error:  # shape mismatches
        raise CheckpointError(path, f"weights do not fit the config: {error}") from error
    if missing or unexpected:
        raise CheckpointError(
            path, f"weights do not fit the config: missing {sorted(missing)[:5]}, unexpected {sorted(unexpected)[:5]}"
        )
    model.to(device).eval()
    return LoadedCheckpoint(model, config, payload["model_version"], payload.get("training"))
