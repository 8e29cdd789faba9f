"""Provenance of saved rows: a row called the model's is one the server predicted, with the model's score.

A client sends rows with a `source`; the store keeps it as given. So that "model" always means that
nobody changed the row, and a score on a row always is the model's, a save is checked against what
the server itself predicted for the image and what the revision it was made from holds.
"""

from __future__ import annotations

import numpy as np

from rowdetr.geometry import polyline_gaps

from .schemas import PredictResponse, Row, RowSource


class ProvenanceError(ValueError):
    """A row claims the model made it, or carries a score, that the server never gave; names the row."""


#: How far a model row's point may lie from the polyline the server predicted: the editor and the jobs place
#: their vertices on it, rounded to 0.01 px; a dragged vertex moves further and makes the row "edited".
PROVENANCE_PX = 1.5
SCORE_TOLERANCE = 1e-6


def _near(points: list[list[float]], polyline: list[list[float]]) -> bool:
    """Whether every point lies within PROVENANCE_PX of the polyline (of its segments, or of its one point)."""
    if len(polyline) == 0:
        return False
    return bool((polyline_gaps(np.asarray(points), np.asarray(polyline))[0] <= PROVENANCE_PX).all())


def _same_score(a: float | None, b: float | None) -> bool:
    return a is None and b is None or a is not None and b is not None and abs(a - b) <= SCORE_TOLERANCE


def check_provenance(rows: list[Row], predictions: list[PredictResponse], base: list[Row]) -> None:
    """Refuse model rows the server did not predict, and edited rows with a score it never gave.

    A model row must be a predicted row of this image (its score, its points on that row's polyline), or
    the base revision's model row of the same id (as a pre-label job or an import stored it). So a score
    on a row always is the model's, and "model" always means that nobody changed it.
    """
    predicted = [(row.score, row.polyline) for prediction in predictions for row in prediction.rows]
    stored = {row.id: row for row in base if row.source == RowSource.model}
    scores = [score for score, _ in predicted] + [r.score for r in base if r.source != RowSource.human]
    for index, row in enumerate(rows):
        if row.source == RowSource.model:
            same = stored.get(row.id)
            if same is not None and _same_score(same.score, row.score) and _near(row.points, same.points):
                continue
            if row.score is not None and any(_same_score(score, row.score) and _near(row.points, polyline)
                                             for score, polyline in predicted):
                continue
            raise ProvenanceError(f"rows[{index}].source: the server made no such prediction for this image; "
                                  "send source human")
        if row.source == RowSource.edited and row.score is not None and not any(
                _same_score(score, row.score) for score in scores):
            raise ProvenanceError(f"rows[{index}].score: the server gave no row of this image the score "
                                  f"{row.score}; send source human without a score")
