"""Snapping a labeler's rows onto the plants: the editor's one-action fix for a row that is a little off.

The rows are fitted as a save would fit them, refined together on the photo's plant evidence
(`rowdetr.refine`), and answered with editable vertices like a pre-label's. A labeler snaps several
rows of one image in a row (and picks rows by clicking, `app.row_at`), so the evidence of the last
few photos is kept.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from fastapi import HTTPException, status

from annotations.schemas import SnappedRow, SnapRequest, SnapResponse
from rowdetr.geometry import RowCurve, RowGeometryError, clip_polyline, fit_row
from rowdetr.inference import POLYLINE_STEP_PX, photo_evidence
from rowdetr.refine import refine_curves
from rowdetr.vegetation import PlantEvidence

from .jobs import vertices_along

EVIDENCE_CACHE = 4  # photos


@lru_cache(maxsize=EVIDENCE_CACHE)
def photo_evidence_of(path: Path, sha256: str) -> PlantEvidence:
    """A stored photo's plant evidence, kept for the last few (sha256: a new file under a path is new evidence)."""
    return photo_evidence(path)[0]


def curve_polyline(coeffs: np.ndarray, width: int, height: int) -> np.ndarray:
    """A row's curve resampled in the image's pixels, clipped to the image (sampled whole if it never enters it)."""
    curve = RowCurve(coeffs=coeffs, width=width, height=height)
    polyline = clip_polyline(curve.resample_px(POLYLINE_STEP_PX), width, height)
    return polyline if polyline is not None and len(polyline) >= 2 else curve.sample_px(8)


def snap_rows(body: SnapRequest, path: Path, sha256: str, width: int, height: int) -> SnapResponse:
    """The requested rows moved onto the plants; 422 naming the row for points that are not a row."""
    chosen = list(range(len(body.rows))) if body.snap is None else body.snap
    for position, index in enumerate(chosen):
        if not 0 <= index < len(body.rows):
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY,
                                f"snap[{position}]: {index} is not a row index (0..{len(body.rows) - 1})")
    curves = []
    for index, row in enumerate(body.rows):
        try:
            curves.append(fit_row(np.asarray(row.points, dtype=np.float64), width, height, lower_degree=True).coeffs)
        except RowGeometryError as error:
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, f"rows[{index}].points: {error}") from None
    refined = refine_curves(photo_evidence_of(path, sha256), curves, (width, height))
    answered = []
    for index in dict.fromkeys(chosen):
        result = refined[index]
        polyline = curve_polyline(result.coeffs, width, height)
        answered.append(SnappedRow(index=index, points=vertices_along(polyline), u=result.coeffs[0].tolist(),
                                   v=result.coeffs[1].tolist(), polyline=np.round(polyline, 2).tolist(),
                                   evidence=round(result.evidence, 4), moved=result.moved,
                                   shift_px=round(result.shift_px, 2)))
    return SnapResponse(rows=answered)
