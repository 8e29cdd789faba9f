"""Training jobs in the database: what a project's training run was asked to do, how far it got, what it made.

A job's row is the whole truth about it (app.training only runs the child process), so a restarted server
finds every job that was running and a poll sees epoch, loss and the validation metrics of each epoch.
A project has at most one queued or running training job: a partial unique index decides between
concurrent requests. The snapshot of the labeled images (ids and annotation versions) is taken in the
same transaction that creates the job, so it is exactly what the run trains on, whatever is saved later.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator
from sqlalchemy import select
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from rowdetr.finetune import SettingError, parse_mix, trainable_presets

from .db import ACTIVE_JOB_STATUSES, WRITE_OPTION, ImageRecord, ProjectRecord, TrainJobRecord
from .leases import Leases
from .registry import SnapshotImage, TrainingSnapshot
from .schemas import JobStatus, Status
from .store import NotFound, StoreError

#: The annotations a model may learn from: a person finished them (a labeler submitted, a reviewer passed).
TRAINING_STATUSES = (Status.submitted, Status.reviewed)
#: Fewer labeled images than this are refused: the run holds at least one out to choose its best
#: checkpoint by, and with fewer than three left to train on a fine-tune learns those few by heart
#: and its held-out score is one image's noise, so its "best" model says nothing.
MIN_TRAINING_IMAGES = 4


class TrainRequest(BaseModel):
    """What a training job does: fine-tune `base_model_version` on the project's labeled images."""

    model_config = ConfigDict(extra="forbid", protected_namespaces=())

    base_model_version: str | None = Field(None, description="the model to start from; default: the project's")
    max_minutes: float = Field(10.0, gt=0, le=24 * 60, description="the time budget; it stops cleanly after it")
    val_fraction: float = Field(0.2, gt=0, lt=1, description="share of the labeled images held out for validation")
    mix: str | None = Field(None, description="PRESET:N: N synthetic images of that preset in every epoch")
    epochs: int = Field(30, ge=1, le=1000)

    @field_validator("mix")
    @classmethod
    def _known_mix(cls, value: str | None) -> str | None:
        try:
            parse_mix(value)
        except SettingError as error:
            raise ValueError(error.reason) from None
        return value


class TrainOptions(BaseModel):
    """What a training request may choose from, so a client offers exactly what the server accepts."""

    mix_presets: list[str] = Field(description="synthetic presets a run may mix in (`mix`: PRESET:N)")

    @classmethod
    def current(cls) -> TrainOptions:
        return cls(mix_presets=trainable_presets())


class TrainEpoch(BaseModel):
    model_config = ConfigDict(extra="ignore")

    epoch: int
    step: int
    train_loss: float
    seconds: float = 0.0
    val: dict[str, float] | None = None  # on the held-out labeled images (rowdetr.train.validate)


class TrainJob(BaseModel):
    model_config = ConfigDict(extra="forbid", protected_namespaces=())

    id: int
    project_id: int
    status: JobStatus
    params: TrainRequest  # base_model_version filled in
    snapshot: TrainingSnapshot
    epoch: int = 0
    loss: float | None = None
    history: list[TrainEpoch] = Field(default_factory=list)
    error: str | None = None
    model_version: str | None = None  # the trained model, registered but not activated
    created_by: str | None = None
    created_at: datetime
    updated_at: datetime


class TrainJobBusy(StoreError):  # noqa: N818 - as the store's JobBusy
    def __init__(self, job: TrainJob):
        self.job = job
        super().__init__(f"project {job.project_id} already has training job {job.id} ({job.status.value}); "
                         f"wait for it or cancel it: POST /api/train-jobs/{job.id}/cancel")


class TooFewImages(StoreError):  # noqa: N818 - as the store's NotFound
    def __init__(self, have: int, need: int):
        self.have, self.need = have, need
        super().__init__(f"images: training needs at least {need} submitted or reviewed images; "
                         f"this project has {have} (label {need - have} more)")


def _now() -> datetime:
    return datetime.now(UTC)


class TrainJobStore:
    def __init__(self, engine: Engine):
        self._read = sessionmaker(engine, expire_on_commit=False)
        self._write = sessionmaker(engine.execution_options(**{WRITE_OPTION: True}), expire_on_commit=False)
        self._single_process = engine.dialect.name == "sqlite"  # one server process (annotations.leases)

    def leases(self, owner: str, seconds: float) -> Leases:
        """The training jobs' leases as process `owner` takes them (annotations.leases)."""
        return Leases(TrainJobRecord, self._write, owner, seconds, exclusive=self._single_process)

    def create(self, pid: int, params: TrainRequest, created_by: str | None) -> TrainJob:
        """Queue a job on the project's labeled images as they are now (their snapshot is kept with it).

        TrainJobBusy if the project has an active one; TooFewImages below MIN_TRAINING_IMAGES.
        """
        try:
            with self._write.begin() as s:
                if s.get(ProjectRecord, pid) is None:
                    raise NotFound(f"project {pid} does not exist")
                active = self._active(s, pid)
                if active is not None:
                    raise TrainJobBusy(_job(active))
                labeled = s.execute(select(ImageRecord.id, ImageRecord.version)
                                    .where(ImageRecord.project_id == pid,
                                           ImageRecord.status.in_([st.value for st in TRAINING_STATUSES]))
                                    .order_by(ImageRecord.id)).all()
                if len(labeled) < MIN_TRAINING_IMAGES:
                    raise TooFewImages(len(labeled), MIN_TRAINING_IMAGES)
                snapshot = TrainingSnapshot(project_id=pid, images=[SnapshotImage(image_id=i, version=v)
                                                                    for i, v in labeled])
                now = _now()
                record = TrainJobRecord(project_id=pid, status=JobStatus.queued.value,
                                        params=params.model_dump(mode="json"),
                                        snapshot=snapshot.model_dump(mode="json"), epoch=0, loss=None, history=[],
                                        created_by=created_by, created_at=now,
                                        updated_at=now)
                s.add(record)
                s.flush()
                return _job(record)
        except IntegrityError:  # another request's job got in first
            with self._read() as s:
                active = self._active(s, pid)
            if active is not None:
                raise TrainJobBusy(_job(active)) from None
            raise

    def get(self, jid: int) -> TrainJob:
        with self._read() as s:
            return _job(self._record(s, jid))

    def list(self, pid: int) -> list[TrainJob]:
        """A project's training jobs, newest first."""
        with self._read() as s:
            return [_job(r) for r in s.scalars(select(TrainJobRecord).where(TrainJobRecord.project_id == pid)
                                               .order_by(TrainJobRecord.id.desc()))]

    def active_ids(self) -> list[int]:
        """The queued and running jobs, oldest first: what a starting server resumes."""
        with self._read() as s:
            return list(s.scalars(select(TrainJobRecord.id).where(TrainJobRecord.status.in_(ACTIVE_JOB_STATUSES))
                                  .order_by(TrainJobRecord.id)))

    def progress(self, jid: int, history: list[dict[str, Any]]) -> TrainJob:
        """Record the epochs the run has finished (its history.json) and mark it running."""
        epochs = [TrainEpoch.model_validate(h) for h in history]
        return self._update(jid, status=JobStatus.running.value, epoch=len(epochs),
                            loss=epochs[-1].train_loss if epochs else None,
                            history=[e.model_dump(mode="json") for e in epochs])

    def finish(self, jid: int, status: JobStatus, error: str | None = None, model_version: str | None = None
               ) -> TrainJob:
        return self._update(jid, status=status.value, error=error, model_version=model_version)

    def cancel(self, jid: int) -> TrainJob:
        return self._update(jid, status=JobStatus.cancelled.value)

    def _update(self, jid: int, **values: Any) -> TrainJob:
        """Change an active job; a finished one (done, failed, cancelled) is returned as it is, so a run that
        ends just after a cancel cannot turn it into done."""
        with self._write.begin() as s:
            record = self._record(s, jid)
            if record.status in ACTIVE_JOB_STATUSES:
                for name, value in values.items():
                    setattr(record, name, value)
                record.updated_at = _now()
                s.flush()
            return _job(record)

    @staticmethod
    def _record(s: Session, jid: int) -> TrainJobRecord:
        record = s.get(TrainJobRecord, jid)
        if record is None:
            raise NotFound(f"training job {jid} does not exist")
        return record

    @staticmethod
    def _active(s: Session, pid: int) -> TrainJobRecord | None:
        return s.scalar(select(TrainJobRecord).where(TrainJobRecord.project_id == pid,
                                                     TrainJobRecord.status.in_(ACTIVE_JOB_STATUSES)))


def _job(record: TrainJobRecord) -> TrainJob:
    return TrainJob(id=record.id, project_id=record.project_id, status=JobStatus(record.status),
                    params=TrainRequest.model_validate(record.params),
                    snapshot=TrainingSnapshot.model_validate(record.snapshot), epoch=record.epoch, loss=record.loss,
                    history=[TrainEpoch.model_validate(h) for h in record.history or []], error=record.error,
                    model_version=record.model_version, created_by=record.created_by, created_at=record.created_at,
                    updated_at=record.updated_at)
