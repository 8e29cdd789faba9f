"""Crop row detection accuracy (CRDA) of the CRBD benchmark (Vidović et al. 2016).

For each of the m = 3 ground-truth rows nearest the image centre (by their position on the
bottom edge) and each pixel row v they cross, the score is

    s = max(1 − ((u − u*) / (σ · d*))², 0),  σ = 0.1,

with u* the true position, u the position of the prediction matched to that row, and d* the
row spacing at v: the mean distance from u* to the neighbouring ground-truth rows that cross v
(pixel rows with no neighbouring row have no spacing and are not scored). A missing prediction
scores 0. CRDA averages s over every scored (row, pixel row); the data set's CRDA is the mean
over images with at least two ground-truth rows. Predictions are matched one-to-one to ground
truth by the mean horizontal error at the annotated vertices (Hungarian; missing: W).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rowdetr.metrics.rows import EvalImage, central_rows, gt_slots, hungarian, nearest_crossing, vertex_errors

SIGMA = 0.1
CENTRAL_ROWS = 3


@dataclass(frozen=True)
class CrdaResult:
    crda: float
    images: int


def match_by_vertex_error(image: EvalImage) -> dict[int, int]:
    """gt index → pred index, one-to-one, minimizing the mean |Δx| at gt vertices."""
    cost = np.zeros((len(image.gt), len(image.pred)))
    for g, gt in enumerate(image.gt):
        for p, pred in enumerate(image.pred):
            cost[g, p] = float(np.mean(np.nan_to_num(vertex_errors(gt, pred), nan=float(image.width))))
    gt_index, pred_index = hungarian(cost)
    return {int(g): int(p) for g, p in zip(gt_index, pred_index, strict=True)}


def _spacing(image: EvalImage, row_index: int, y_slot: np.ndarray, x_slot: np.ndarray) -> np.ndarray:
    """Mean distance to the nearest neighbouring gt row on each side at each slot; NaN if none."""
    left = np.full(len(x_slot), np.inf)
    right = np.full(len(x_slot), np.inf)
    for other_index, other in enumerate(image.gt):
        if other_index == row_index:
            continue
        crossings = other.x_at_y(y_slot)  # (m, c)
        delta = crossings - x_slot[:, None]
        left = np.minimum(left, np.min(np.where(delta < 0, -delta, np.inf), axis=1, initial=np.inf))
        right = np.minimum(right, np.min(np.where(delta > 0, delta, np.inf), axis=1, initial=np.inf))
    stacked = np.stack([left, right])
    known = np.isfinite(stacked)
    count = known.sum(axis=0)
    total = np.where(known, stacked, 0.0).sum(axis=0)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def crda_image(image: EvalImage, sigma: float = SIGMA, rows: int = CENTRAL_ROWS) -> float | None:
    """CRDA of one image; None when fewer than two gt rows give no row spacing."""
    if len(image.gt) < 2:
        return None
    matches = match_by_vertex_error(image)
    scores: list[np.ndarray] = []
    for g in central_rows(image.gt, image.width, image.height, rows):
        gt = image.gt[g]
        low, high = gt.y_range
        y_slot, x_slot = gt_slots(gt, np.arange(np.ceil(low), np.floor(high) + 1.0))
        spacing = _spacing(image, g, y_slot, x_slot)
        scored = np.isfinite(spacing) & (spacing > 0)
        if not np.any(scored):
            continue
        y_slot, x_slot, spacing = y_slot[scored], x_slot[scored], spacing[scored]
        if g in matches:
            pred_x = nearest_crossing(image.pred[matches[g]].x_at_y(y_slot), x_slot)
            s = np.maximum(1.0 - ((pred_x - x_slot) / (sigma * spacing)) ** 2, 0.0)
            scores.append(np.nan_to_num(s, nan=0.0))
        else:
            scores.append(np.zeros(len(x_slot)))
    if not scores:
        return None
    return float(np.mean(np.concatenate(scores)))


def crda(images: list[EvalImage], sigma: float = SIGMA, rows: int = CENTRAL_ROWS) -> CrdaResult:
    values = [v for image in images if (v := crda_image(image, sigma, rows)) is not None]
    return CrdaResult(crda=float(np.mean(values)) if values else 0.0, images=len(values))
