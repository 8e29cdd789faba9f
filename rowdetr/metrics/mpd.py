"""Mean poly distance (the paper's loss study): how far predicted curves lie from the true ones.

Per image: ground-truth polylines are fitted with degree-k curves (predictions keep their exact
curve when the file has one); the cost of a pair is the trapezoidal integral over 101 equidistant
λ of the squared distance in normalized coordinates (the paper's Σ · 0.01); pairs are matched
one-to-one by that cost (Hungarian); every unmatched row on either side costs 2 (the largest
energy two curves inside the unit square can have); the sum is divided by the number of
ground-truth rows (at least 1). The data set's MPD is the mean over images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rowdetr.metrics.rows import EvalImage, EvalRow, hungarian, row_curve

UNMATCHED_PENALTY = 2.0
SAMPLES = 101


@dataclass(frozen=True)
class MpdResult:
    mpd: float
    images: int


def curve_distance_matrix(image: EvalImage, degree: int = 2) -> np.ndarray:
    """(n_gt, n_pred) trapezoidal ∫ |P̂ − P|² dλ in normalized coordinates."""
    lam = np.linspace(0.0, 1.0, SAMPLES)

    def sampled(rows: list[EvalRow]) -> np.ndarray:  # (n, SAMPLES, 2)
        curves = [row_curve(r, image.width, image.height, degree).evaluate(lam) for r in rows]
        return np.stack(curves) if curves else np.zeros((0, SAMPLES, 2))

    gt, pred = sampled(image.gt), sampled(image.pred)
    squared = np.sum((gt[:, None] - pred[None, :]) ** 2, axis=-1)  # (n_gt, n_pred, SAMPLES)
    return np.trapezoid(squared, lam, axis=-1)


def mpd_image(image: EvalImage, degree: int = 2) -> float:
    cost = curve_distance_matrix(image, degree)
    gt_index, pred_index = hungarian(cost)
    matched = len(gt_index)
    unmatched = (len(image.gt) - matched) + (len(image.pred) - matched)
    total = float(np.sum(cost[gt_index, pred_index])) + UNMATCHED_PENALTY * unmatched
    return total / max(len(image.gt), 1)


def mpd(images: list[EvalImage], degree: int = 2) -> MpdResult:
    values = [mpd_image(image, degree) for image in images]
    return MpdResult(mpd=float(np.mean(values)) if values else 0.0, images=len(values))
