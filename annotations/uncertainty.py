"""The stored uncertainty of images, per model version: what the uncertainty-first queue is sorted by.

`Store.next_image` reads these scores when it hands out an image (the holds stay its business); this
module finds the images that still lack a score for the project's model, with the model's stored rows
for them where the store has any, and writes the scores once they are computed (app.uncertain_queue).
A score is kept per image and model version, so rolling a project back to an earlier model needs no
rescoring; a score measured at another threshold than the project's counts as missing.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from sqlalchemy import and_, select
from sqlalchemy.orm import sessionmaker

from rowdetr.uncertainty import ScoredRow

from .db import WRITE_OPTION, ImageRecord, PredictionRecord, RevisionRecord, UncertaintyRecord
from .schemas import RowSource, Status
from .store import Store


@dataclass(frozen=True)
class Unscored:
    """An image whose uncertainty for a model version is not known yet."""

    image_id: int
    width: int
    path: Path
    # The model's candidate rows the store already has (its cached prediction, or the rows a pre-label job
    # wrote with that model); None: the image must be predicted.
    candidates: list[ScoredRow] | None


def _rows_of_prediction(rows: list[dict]) -> list[ScoredRow]:
    return [ScoredRow(float(row["score"]), np.asarray(row["polyline"], dtype=float).reshape(-1, 2)) for row in rows]


def _rows_of_prelabel(rows: list[dict]) -> list[ScoredRow]:
    return [ScoredRow(float(row["score"]), np.asarray(row["points"], dtype=float).reshape(-1, 2)) for row in rows
            if row.get("source") == RowSource.model.value and row.get("score") is not None]


class UncertaintyStore:
    def __init__(self, store: Store):
        self.store = store
        self._write = sessionmaker(store.engine.execution_options(**{WRITE_OPTION: True}))

    def unscored(self, pid: int, statuses: list[Status], model_version: str, threshold: float,
                 limit: int) -> list[Unscored]:
        """Up to `limit` of the project's images in `statuses` without a score for `model_version` at
        `threshold`, oldest first, each with the model's stored candidate rows if there are any."""
        scored = select(UncertaintyRecord.image_id).where(UncertaintyRecord.model_version == model_version,
                                                          UncertaintyRecord.threshold == threshold)
        query = (
            select(ImageRecord.id, ImageRecord.width, ImageRecord.sha256, ImageRecord.extension,
                   PredictionRecord.rows.label("predicted"), RevisionRecord.rows.label("prelabeled"))
            .outerjoin(PredictionRecord, and_(PredictionRecord.image_id == ImageRecord.id,
                                              PredictionRecord.model_version == model_version))
            .outerjoin(RevisionRecord, and_(RevisionRecord.image_id == ImageRecord.id,
                                            RevisionRecord.version == ImageRecord.version,
                                            RevisionRecord.model_version == model_version))
            .where(ImageRecord.project_id == pid, ImageRecord.status.in_([Status(s).value for s in statuses]),
                   ImageRecord.id.notin_(scored))
            .order_by(ImageRecord.id).limit(max(limit, 0)))
        with self.store.engine.connect() as connection:
            found = connection.execute(query).all()
        out = []
        for record in found:
            if record.predicted is not None:
                candidates = _rows_of_prediction(record.predicted)
            elif record.prelabeled is not None:
                candidates = _rows_of_prelabel(record.prelabeled)
            else:
                candidates = None
            out.append(Unscored(record.id, record.width, self.store.files.path(record.sha256, record.extension),
                                candidates))
        return out

    def put(self, scores: dict[int, float], model_version: str, threshold: float) -> None:
        """Store image id -> uncertainty for a model version (replacing a score at another threshold).

        An image deleted since it was scored is passed over; two requests scoring the same image store the
        same value, so the later write simply wins.
        """
        if not scores:
            return
        now = datetime.now(UTC)
        with self._write.begin() as s:
            existing = set(s.scalars(select(ImageRecord.id).where(ImageRecord.id.in_(list(scores)))))
            values = [{"image_id": iid, "model_version": model_version, "threshold": threshold, "uncertainty": value,
                       "created_at": now} for iid, value in scores.items() if iid in existing]
            self.store.upsert_per_model_version(s, UncertaintyRecord.__table__, values)

    def scores(self, pid: int, model_version: str) -> dict[int, float]:
        """Image id -> stored uncertainty of the project's images for a model version."""
        with self.store.engine.connect() as connection:
            return dict(connection.execute(
                select(UncertaintyRecord.image_id, UncertaintyRecord.uncertainty)
                .join(ImageRecord, ImageRecord.id == UncertaintyRecord.image_id)
                .where(ImageRecord.project_id == pid, UncertaintyRecord.model_version == model_version)).all())

