"""Checkpoint files into and out of the model registry, for `POST /api/models` and `rowdetr models`.

An imported file is copied into the registry's folder first and loaded from there, so what is checked
is exactly what is kept: a truncated, edited or foreign file (rowdetr.checkpoint's checks) is refused
and leaves nothing behind. An exported file is the registered one, checked against the SHA-256 the
registry recorded, so a copy never passes a file that changed on disk for the model it names.
"""

from __future__ import annotations

import shutil
import uuid
from pathlib import Path
from typing import BinaryIO

from .registry import ModelInfo, ModelRegistry, ModelSource, file_sha256


class ModelFileRefused(ValueError):  # noqa: N818
    """A checkpoint that cannot be imported, or a registered file that cannot be exported; the message names it."""


def import_checkpoint(registry: ModelRegistry, data: BinaryIO, name: str, created_by: str | None) -> ModelInfo:
    """Register the checkpoint read from `data` (`name`: what the messages call it, e.g. the upload's file name).

    It is kept as <models_dir>/<model_version>.pt; a model already registered is answered with its record.
    """
    from rowdetr.checkpoint import CheckpointError, load_checkpoint  # torch: only an import needs it

    registry.models_dir.mkdir(parents=True, exist_ok=True)
    upload = registry.models_dir / f"upload-{uuid.uuid4().hex}.part"
    try:
        with open(upload, "wb") as handle:
            shutil.copyfileobj(data, handle, 1 << 20)
        try:
            loaded = load_checkpoint(upload)
        except CheckpointError as error:
            raise ModelFileRefused(f"{name}: {str(error).removeprefix(f'{error.path}: ')}") from None
        parent = (loaded.training or {}).get("initialized_from")
        destination = registry.models_dir / f"{loaded.model_version}.pt"
        if not destination.exists():
            upload.replace(destination)
        return registry.register(destination, loaded.model_version, ModelSource.imported, parent_version=parent,
                                 created_by=created_by)
    finally:
        upload.unlink(missing_ok=True)


def export_checkpoint(registry: ModelRegistry, model_version: str, out: Path) -> Path:
    """Copy a registered model's checkpoint to `out` (a folder: <out>/<model_version>.pt); the path written.

    NotFound for an unknown version; ModelFileRefused for a file that is missing or no longer the one
    registered, and for an `out` that exists (nothing is overwritten).
    """
    info = registry.get(model_version)
    source = registry.path_of(model_version)
    target = out / f"{model_version}.pt" if out.is_dir() else out
    if target.exists():
        raise ModelFileRefused(f"{target}: already exists (nothing was overwritten)")
    if not source.is_file():
        raise ModelFileRefused(f"{model_version}: its checkpoint {source} is missing")
    partial = target.with_name(f"{target.name}.part")
    try:
        shutil.copyfile(source, partial)
        if file_sha256(partial) != info.sha256:
            raise ModelFileRefused(f"{model_version}: {source} is not the file that was registered "
                                   f"(its SHA-256 differs from {info.sha256})")
        partial.replace(target)
    finally:
        partial.unlink(missing_ok=True)
    return target
