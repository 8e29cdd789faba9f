"""Click-to-row: one click on a row of plants gives the editor the whole row.

The image's prediction holds every candidate the model scored at least `MIN_THRESHOLD`, not only
those the labeler's threshold shows, so a row the model doubted is still there to be picked. The
candidate passing near the click with the best score (weighed by how near it passes) is bent
through the click, the pull fading along the row, and then moved onto the plants
(`rowdetr.refine`): the click says which row and roughly where, the plants say exactly where.
Where the model has no candidate near the click, a straight row through it (parallel to the
nearest candidate, else upright) is moved onto the plants the same way.
"""

from __future__ import annotations

import numpy as np

from annotations.schemas import PredictResponse, RowAtResponse
from rowdetr.geometry import RowGeometryError, fit_row, polyline_gaps
from rowdetr.inference import DEFAULT_THRESHOLD
from rowdetr.refine import refine_curves
from rowdetr.vegetation import PlantEvidence

from .jobs import vertices_along
from .snap import curve_polyline

REACH_SHARE = 0.04  # of the image width: how far from the click a candidate may pass
FADE_SHARE = 0.3  # of the row's length: over how much of it the pull towards the click fades


def distance_px(point: np.ndarray, polyline: np.ndarray) -> tuple[float, np.ndarray]:
    """The distance from `point` to the polyline, and the polyline's unit direction where it is nearest."""
    gaps, segment = polyline_gaps(point, polyline)
    direction = polyline[segment[0] + 1] - polyline[segment[0]]
    return float(gaps[0]), direction / max(float(np.linalg.norm(direction)), 1e-12)


def _straight_row(click: np.ndarray, direction: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel points of the line through `click` along `direction`, from the image's bottom to its top."""
    if abs(direction[1]) < 0.2:  # a nearly level neighbour says nothing about a row running up the image
        direction = np.array([0.0, 1.0])
    ts = (np.linspace(height - 1.0, 0.0, 8) - click[1]) / direction[1]
    points = click + ts[:, None] * direction
    return np.stack([np.clip(points[:, 0], 0, width - 1), points[:, 1]], axis=1)


def _through(vertices: np.ndarray, click: np.ndarray) -> np.ndarray:
    """The vertices bent so that the row passes through the click, the pull fading with arc length."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(vertices, axis=0), axis=1))])
    gap, _ = distance_px(click, vertices)
    if gap < 0.5:
        return vertices
    nearest = np.argmin(np.linalg.norm(vertices - click, axis=1))
    sigma = max(FADE_SHARE * arc[-1], 1.0)
    weights = np.exp(-0.5 * ((arc - arc[nearest]) / sigma) ** 2)
    return vertices + weights[:, None] * (click - vertices[nearest])


def row_at(prediction: PredictResponse, point: list[float], evidence: PlantEvidence, width: int,
           height: int) -> RowAtResponse:
    click = np.asarray(point, dtype=np.float64)
    reach = REACH_SHARE * width
    best, best_merit, nearest_direction, nearest_gap = None, 0.0, np.array([0.0, 1.0]), np.inf
    for row in prediction.rows:
        polyline = np.asarray(row.polyline, dtype=np.float64)
        if len(polyline) < 2:
            continue
        gap, direction = distance_px(click, polyline)
        if gap < nearest_gap:
            nearest_gap, nearest_direction = gap, direction
        merit = row.score * np.exp(-((2 * gap / reach) ** 2))
        if gap <= reach and merit > best_merit:
            best, best_merit = row, merit
    if best is not None:
        vertices = np.asarray(vertices_along(best.polyline), dtype=np.float64)
        score = best.score
    else:
        vertices = _straight_row(click, nearest_direction, width, height)
        score = None
    bent = np.clip(_through(vertices, click), 0.0, [width, height])
    try:
        prior = fit_row(bent, width, height).coeffs
    except RowGeometryError:
        prior = fit_row(vertices, width, height).coeffs
    # The model's confident rows bound how far the picked one may move, so it never lands on a neighbour.
    neighbours = [np.array([row.u, row.v], dtype=np.float64) for row in prediction.rows
                  if row is not best and row.score >= DEFAULT_THRESHOLD and len(row.u) == prior.shape[1]]
    refined = refine_curves(evidence, [prior, *neighbours], (width, height))[0]
    polyline = curve_polyline(refined.coeffs, width, height)
    return RowAtResponse(points=vertices_along(polyline), score=score, polyline=np.round(polyline, 2).tolist(),
                         evidence=round(refined.evidence, 4))

