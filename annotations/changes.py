"""How much people changed the model's rows: per image, then per model version.

What the model offered an image is what a labeler saw: the rows of the last revision a pre-label job
wrote, or else the server's cached prediction of the model whose scores the labeled rows carry, in
both cases from the project's threshold on (a row the labeler showed by lowering it counts as offered
too). Against the image's current labeled rows, each offered row was accepted unchanged (it is still a
`model` row), moved (an `edited` row with its score), or deleted; `human` rows were added. A moved
row's displacement is the mean distance of its vertices from the offered curve.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from rowdetr.geometry import polyline_gaps

from .schemas import ModelChanges, PredictResponse, Row, RowSource

SCORE_TOLERANCE = 1e-6


@dataclass(frozen=True)
class OfferedRow:
    score: float
    polyline: list[list[float]]


@dataclass(frozen=True)
class Offer:
    """What the model put before the labeler on one image (model_version None: no pre-labels at all)."""

    model_version: str | None
    rows: list[OfferedRow]


@dataclass
class ImageChanges:
    model_version: str | None
    offered: int = 0
    accepted: int = 0
    moved: int = 0
    deleted: int = 0
    added: int = 0
    displacement_px: list[float] = field(default_factory=list)  # one mean per moved row
    active_seconds: float = 0.0


def job_offer(model_version: str, rows: list[Row]) -> Offer:
    """A pre-label job's revision: its model rows, whose vertices lie on the model's curves."""
    return Offer(model_version, [OfferedRow(row.score, row.points) for row in rows if row.score is not None])


def prediction_offer(prediction: PredictResponse) -> Offer:
    """A prediction the editor showed (the server caches every one it made)."""
    return Offer(prediction.model_version, [OfferedRow(row.score, row.polyline) for row in prediction.rows])


def _mean_gap(points: list[list[float]], polyline: list[list[float]]) -> float:
    return float(polyline_gaps(np.asarray(points), np.asarray(polyline))[0].mean())


def _same_score(offered: list[OfferedRow], score: float) -> list[OfferedRow]:
    return [row for row in offered if abs(row.score - score) <= SCORE_TOLERANCE]


def image_changes(labeled: list[Row], offer: Offer, threshold: float, active_seconds: float) -> ImageChanges:
    """Compare one image's labeled rows with what its model offered.

    A labeled row is the offered row of its score; of several with that score (scores are stored
    rounded), the one not yet taken that lies nearest.
    """
    changes = ImageChanges(model_version=offer.model_version, active_seconds=active_seconds)
    used: set[int] = set()
    for row in labeled:
        free = [] if row.score is None else [r for r in _same_score(offer.rows, row.score) if id(r) not in used]
        if row.source == RowSource.human or not free:
            changes.added += 1
            continue
        match = min(free, key=lambda offered: _mean_gap(row.points, offered.polyline))
        used.add(id(match))
        if row.source == RowSource.model:
            changes.accepted += 1
        else:
            changes.moved += 1
            changes.displacement_px.append(_mean_gap(row.points, match.polyline))
    shown = [row for row in offer.rows if row.score >= threshold or id(row) in used]
    changes.offered = len(shown)
    changes.deleted = sum(id(row) not in used for row in shown)
    return changes


def best_offer(labeled: list[Row], candidates: list[Offer]) -> Offer:
    """Among an image's cached predictions, the one whose scores the labeled rows carry (ties: the first)."""
    scores = [row.score for row in labeled if row.score is not None and row.source != RowSource.human]
    if not candidates:
        return Offer(model_version=None, rows=[])
    return max(candidates, key=lambda offer: sum(bool(_same_score(offer.rows, score)) for score in scores))


def summarize(images: list[ImageChanges]) -> list[ModelChanges]:
    """Totals per model version, the one with the most labeled images first."""
    by_version: dict[str | None, list[ImageChanges]] = defaultdict(list)
    for image in images:
        by_version[image.model_version].append(image)
    summaries = []
    for version, group in by_version.items():
        displacements = [d for image in group for d in image.displacement_px]
        summaries.append(ModelChanges(
            model_version=version, images=len(group),
            offered=sum(i.offered for i in group), accepted=sum(i.accepted for i in group),
            moved=sum(i.moved for i in group), deleted=sum(i.deleted for i in group),
            added=sum(i.added for i in group),
            mean_displacement_px=float(np.mean(displacements)) if displacements else None,
            active_seconds_per_image=float(np.mean([i.active_seconds for i in group]))))
    return sorted(summaries, key=lambda summary: -summary.images)
