"""The model registry: every model the server can predict with, and which one each project uses.

A model is known by its model_version (derived from its weights, so two models never share one) and
kept as a checkpoint file the registry names with its SHA-256. Each record says where the model came
from (shipped with the server, imported, or trained from a project), its parent, the exact training
snapshot (image ids and annotation versions) and its metrics on the project's held-out labeled images,
so that a model can be traced and reproduced. A project's active model is a column of its row: setting
it is a single write every server process sees at its next predict.
"""

from __future__ import annotations

import hashlib
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict
from sqlalchemy import select
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import sessionmaker

from .db import WRITE_OPTION, ModelRecord, ProjectRecord
from .store import NotFound


class ModelSource(StrEnum):
    shipped = "shipped"  # the model the server was started with
    imported = "imported"  # a checkpoint file an admin uploaded
    trained = "trained"  # made by a training job from a project's labeled images


class SnapshotImage(BaseModel):
    model_config = ConfigDict(extra="forbid")

    image_id: int
    version: int  # the annotation version it was trained on


class TrainingSnapshot(BaseModel):
    """Exactly what a model was trained on: with the store's revisions, the training data can be rebuilt."""

    model_config = ConfigDict(extra="forbid")

    project_id: int
    images: list[SnapshotImage]


class ModelInfo(BaseModel):
    model_config = ConfigDict(extra="forbid", protected_namespaces=())

    model_version: str
    parent_version: str | None = None
    source: ModelSource
    sha256: str
    created_at: datetime
    created_by: str | None = None
    snapshot: TrainingSnapshot | None = None
    # {"before": {...}, "after": {...}}: the parent's and this model's metrics on the held-out labeled
    # images of the project it was trained on (rowdetr.train.validate's keys); None where unknown.
    metrics: dict[str, Any] | None = None


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


class ModelRegistry:
    def __init__(self, engine: Engine, models_dir: Path):
        """`models_dir`: where imported and trained checkpoints are kept (the shipped one stays where it is)."""
        self.models_dir = Path(models_dir)
        self._read = sessionmaker(engine, expire_on_commit=False)
        self._write = sessionmaker(engine.execution_options(**{WRITE_OPTION: True}), expire_on_commit=False)

    def register(self, path: Path, model_version: str, source: ModelSource, *, parent_version: str | None = None,
                 snapshot: TrainingSnapshot | None = None, metrics: dict[str, Any] | None = None,
                 created_by: str | None = None) -> ModelInfo:
        """Record a model whose checkpoint is `path`; a version already known is returned as it is.

        The same version always means the same weights, so registering it twice (an import repeated, a
        server restarted) must neither fail nor change its history.
        """
        try:
            with self._write.begin() as s:
                known = s.scalar(select(ModelRecord).where(ModelRecord.model_version == model_version))
                if known is not None:
                    return _info(known)
                record = ModelRecord(model_version=model_version, parent_version=parent_version, source=source.value,
                                     path=str(Path(path).resolve()), sha256=file_sha256(path),
                                     snapshot=None if snapshot is None else snapshot.model_dump(mode="json"),
                                     metrics=metrics, created_by=created_by, created_at=datetime.now(UTC))
                s.add(record)
                s.flush()
                return _info(record)
        except IntegrityError:  # another process registered it first
            return self.get(model_version)

    def list(self) -> list[ModelInfo]:
        """Every model, oldest first."""
        with self._read() as s:
            return [_info(r) for r in s.scalars(select(ModelRecord).order_by(ModelRecord.id))]

    def get(self, model_version: str) -> ModelInfo:
        with self._read() as s:
            return _info(self._record(s, model_version))

    def path_of(self, model_version: str) -> Path:
        """The checkpoint file of a registered model (what the model thread loads)."""
        with self._read() as s:
            return Path(self._record(s, model_version).path)

    def active_version(self, pid: int) -> str | None:
        """The project's active model; None: the server's own model."""
        with self._read() as s:
            return s.scalar(select(ProjectRecord.model_version).where(ProjectRecord.id == pid))

    def set_active(self, pid: int, model_version: str) -> None:
        """Make a registered model the project's; NotFound for an unknown project or model."""
        with self._write.begin() as s:
            self._record(s, model_version)
            project = s.get(ProjectRecord, pid)
            if project is None:
                raise NotFound(f"project {pid} does not exist")
            project.model_version = model_version

    @staticmethod
    def _record(s, model_version: str) -> ModelRecord:
        record = s.scalar(select(ModelRecord).where(ModelRecord.model_version == model_version))
        if record is None:
            raise NotFound(f"model_version: {model_version!r} is not a registered model (GET /api/models lists them)")
        return record


def _info(record: ModelRecord) -> ModelInfo:
    return ModelInfo(model_version=record.model_version, parent_version=record.parent_version,
                     source=ModelSource(record.source), sha256=record.sha256, created_at=record.created_at,
                     created_by=record.created_by,
                     snapshot=None if record.snapshot is None else TrainingSnapshot.model_validate(record.snapshot),
                     metrics=record.metrics)
