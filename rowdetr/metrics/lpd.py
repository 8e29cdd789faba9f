"""Lane position deviation (Satzoda & Trivedi 2014) adapted to crop rows, in two variants.

`lpd` (ours): the ego rows bound the robot's lane: of the rows extended to the image's bottom
edge, the one nearest the centre on the left and the one nearest on the right. They are chosen
the same way among the ground truth and among the predictions, because a robot steers by the
rows *it* believes are ego: a false positive between the ego rows is a real error and costs here.
For each ego side present in the ground truth, the mean absolute horizontal error over every
pixel row of the ground-truth row's vertical extent (a pixel row the predicted ego row does not
reach, or a missing predicted ego row, costs W), averaged over the sides; reported in pixels and
as a fraction of the width, each averaged over images with ground truth.

`lpd_rowdetr`: what the RowDetr reference code computes (RowDetr-v2, `metrics/lpd_metric.py`,
`LPDMetric` with its `calculate_lpd`), the number the paper reports (0.405); its rules are listed
in `lpd_rowdetr`'s docstring.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from rowdetr.geometry import polyval
from rowdetr.metrics.rows import EvalImage, EvalRow, ego_rows, gt_slots, hungarian, nearest_crossing, row_curve

# The reference's settings (LPDMetric's defaults and its test script, test_scripts/test_nf.py).
REFERENCE_SCORE_THRESHOLD = 0.5  # predictions kept: score > 0.5
REFERENCE_BATCH_SIZE = 20  # images per evaluation batch
LAMBDA_WINDOW = (-0.8, 2.5)  # roots of V(λ) = y counted, extrapolation included
MATCH_SAMPLES = 100  # λ samples of the matching cost (PointWiseLoss, points=100)
EMPTY_BATCH_VALUE, EMPTY_BATCH_COUNT = 10.0, 2  # a batch with no matched ego row counts as two rows of 10


@dataclass(frozen=True)
class LpdResult:
    lpd_px: float
    lpd_fraction: float
    images: int


@dataclass(frozen=True)
class LpdRowdetrResult:
    lpd: float
    images: int
    rows: int  # matched ego rows scored
    missed_points: int  # ground-truth vertices where V(λ) = y had no single root (each cost W)


def _ego_pairs(image: EvalImage) -> list[tuple[EvalRow, EvalRow | None]]:
    gt_left, gt_right = ego_rows(image.gt, image.width, image.height)
    pred_left, pred_right = ego_rows(image.pred, image.width, image.height)
    pairs = []
    for gt_index, pred_index in ((gt_left, pred_left), (gt_right, pred_right)):
        if gt_index is not None:
            pairs.append((image.gt[gt_index], image.pred[pred_index] if pred_index is not None else None))
    return pairs


def side_deviation_px(gt: EvalRow, pred: EvalRow | None, width: int) -> float:
    """Mean |Δx| over every pixel row of the gt row's extent; W where pred is absent."""
    low, high = gt.y_range
    ys = np.arange(np.ceil(low), np.floor(high) + 1.0)
    if len(ys) == 0:
        ys = np.array([round(low)], dtype=np.float64)
    y_slot, x_slot = gt_slots(gt, ys)
    if pred is None or len(x_slot) == 0:
        return float(width)
    pred_x = nearest_crossing(pred.x_at_y(y_slot), x_slot)
    error = np.where(np.isfinite(pred_x), np.abs(pred_x - x_slot), float(width))
    return float(np.mean(error))


def lpd_image_px(image: EvalImage) -> float | None:
    """LPD of one image in pixels; None when it has no ground truth (nothing to deviate from)."""
    pairs = _ego_pairs(image)
    if not pairs:
        return None
    return float(np.mean([side_deviation_px(gt, pred, image.width) for gt, pred in pairs]))


def lpd(images: list[EvalImage]) -> LpdResult:
    per_image = [(value, image.width) for image in images if (value := lpd_image_px(image)) is not None]
    if not per_image:
        return LpdResult(0.0, 0.0, 0)
    px = float(np.mean([v for v, _ in per_image]))
    fraction = float(np.mean([v / w for v, w in per_image]))
    return LpdResult(lpd_px=px, lpd_fraction=fraction, images=len(per_image))


# --- lpd_rowdetr: the reference code's computation ---------------------------------------------


@dataclass(frozen=True)
class RowdetrImageScore:
    """What one image adds to the pool: a value per matched ego row (two 0s without ego rows)."""

    values: list[float]
    matched_rows: int
    missed_points: int


def _polyfit(x: np.ndarray, y: np.ndarray, degree: int) -> np.ndarray:
    # A row whose vertices share one y (or one x) makes the reference's line fit rank deficient;
    # numpy still returns its least-squares answer, which is what the reference then uses.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", np.exceptions.RankWarning)
        return np.polyfit(x, y, degree)


def reference_ego_rows(rows: list[EvalRow], width: int, height: int) -> tuple[int, int] | None:
    """(left, right) ego indices, or None when the ground truth lacks a row on either side.

    Each row's straight-line fit x(y) through its vertices is evaluated at y = H; left are the
    rows landing left of W / 2, right the others (offset ≥ 0); the nearest to W / 2 on each side.
    """
    offsets = np.array([np.polyval(_polyfit(r.points[:, 1], r.points[:, 0], 1), height) - width / 2 for r in rows])
    indices = np.arange(len(rows))
    left, right = offsets < 0, offsets >= 0
    if not left.any() or not right.any():
        return None
    return int(indices[left][np.argmax(offsets[left])]), int(indices[right][np.argmin(offsets[right])])


def matching_curve(row: EvalRow, width: int, height: int, degree: int) -> np.ndarray | None:
    """The ground-truth curve (2, k+1) the reference matches predictions against; None if unfit.

    As the reference's data pipeline makes it (AddFirstKeyPoint, then FitCurves), in normalized
    coordinates: the row's straight-line fit x(y) meets the bottom edge at X (where that lands off
    the image, X is clamped to its side and the point's y comes from the fit y(x)); that point is
    added at the nearer end of the vertex list, as its first point; vertices outside the image
    drop; with at least 3 left, λ is the chord length along them, and U, V are degree-k fits.
    """
    x, y = row.points[:, 0] / width, row.points[:, 1] / height
    bottom_x, bottom_y = float(np.polyval(_polyfit(y, x, 1), 1.0)), 1.0
    if not 0.0 <= bottom_x <= 1.0:
        bottom_x = 1.0 if bottom_x > 0 else 0.0
        bottom_y = float(np.polyval(_polyfit(x, y, 1), bottom_x))
    if np.hypot(bottom_x - x[0], bottom_y - y[0]) < np.hypot(bottom_x - x[-1], bottom_y - y[-1]):
        x, y = np.insert(x, 0, bottom_x), np.insert(y, 0, bottom_y)
    else:
        x, y = np.append(x, bottom_x)[::-1], np.append(y, bottom_y)[::-1]
    inside = (x >= 0) & (x <= 1) & (y >= 0) & (y <= 1)
    x, y = x[inside], y[inside]
    if len(x) < 3:
        return None
    chords = np.hypot(np.diff(x), np.diff(y))
    if chords.sum() == 0:
        return None
    lam = np.append(0.0, np.cumsum(chords) / chords.sum())
    return np.stack([np.polyfit(lam, x, degree), np.polyfit(lam, y, degree)])


def matching_cost(pred: list[np.ndarray], gt: list[np.ndarray]) -> np.ndarray:
    """(n_pred, n_gt) Σ over 100 equidistant λ of |P̂(λ) − P(λ)|², times the λ step."""
    lam = np.linspace(0.0, 1.0, MATCH_SAMPLES)

    def sampled(curves: list[np.ndarray]) -> np.ndarray:  # (n, 2, samples); degrees may differ
        return np.stack([polyval(curve, lam) for curve in curves]) if curves else np.zeros((0, 2, len(lam)))

    difference = sampled(pred)[:, None] - sampled(gt)[None, :]
    return np.sum(difference**2, axis=(-2, -1)) * lam[1]


def single_root(v_coeffs: np.ndarray, v: float) -> float | None:
    """λ where V(λ) = v when exactly one real root lies in [-0.8, 2.5]; None for none or several."""
    shifted = np.array(v_coeffs, dtype=np.float64)
    shifted[-1] -= v
    roots = np.roots(shifted)
    real = np.real(roots[np.isreal(roots)])
    real = real[(real >= LAMBDA_WINDOW[0]) & (real <= LAMBDA_WINDOW[1])]
    return float(real[0]) if len(real) == 1 else None


def row_deviation_rowdetr(gt: EvalRow, curve: np.ndarray, width: int, height: int) -> tuple[float, int]:
    """(value, missed vertices) of one matched ego row: Σ pixel error / pixel height.

    At each annotated vertex (x*, y*), λ solves V(λ) = y*/H; with exactly one root the error is
    |W·U(λ) − x*|, otherwise the vertex is missed and costs W. The sum is divided by the vertices'
    vertical extent in pixels, at least 1.
    """
    total, missed = 0.0, 0
    for x_star, y_star in gt.points:
        lam = single_root(curve[1], y_star / height)
        if lam is None:
            total, missed = total + width, missed + 1
        else:
            total += abs(float(np.polyval(curve[0], lam)) * width - x_star)
    extent = float(gt.points[:, 1].max() - gt.points[:, 1].min())
    return total / max(extent, 1.0), missed


def lpd_rowdetr_image(image: EvalImage, degree: int = 2,
                      score_threshold: float | None = REFERENCE_SCORE_THRESHOLD) -> RowdetrImageScore:
    """The values one image adds to the pool (see `lpd_rowdetr`)."""
    ego = reference_ego_rows(image.gt, image.width, image.height)
    if ego is None:
        return RowdetrImageScore(values=[0.0, 0.0], matched_rows=0, missed_points=0)
    preds = [p for p in image.pred if score_threshold is None or p.score is None or p.score > score_threshold]
    pred_curves = [row_curve(p, image.width, image.height, degree).coeffs for p in preds]
    targets = [(index, c) for index, row in enumerate(image.gt)
               if (c := matching_curve(row, image.width, image.height, degree)) is not None]
    cost = matching_cost(pred_curves, [c for _, c in targets])
    values, missed = [], 0
    for pred_index, target_index in zip(*hungarian(cost), strict=True):
        gt_index = targets[target_index][0]
        if gt_index in ego:
            value, row_missed = row_deviation_rowdetr(image.gt[gt_index], pred_curves[pred_index],
                                                      image.width, image.height)
            values.append(value)
            missed += row_missed
    return RowdetrImageScore(values=values, matched_rows=len(values), missed_points=missed)


def lpd_rowdetr(images: list[EvalImage], degree: int = 2, batch_size: int = REFERENCE_BATCH_SIZE,
                score_threshold: float | None = REFERENCE_SCORE_THRESHOLD) -> LpdRowdetrResult:
    """LPD exactly as the reference code computes it, rule by rule.

    1. Predictions: those scoring above 0.5 (rows without a score are kept); each is its curve
       U(λ), V(λ) in normalized coordinates, or the degree-k fit of its polyline.
    2. Ego rows, among the ground truth only: each row's straight-line fit x(y) evaluated at the
       bottom edge y = H; the nearest to W / 2 from the left (x < W / 2) and from the right
       (x ≥ W / 2). An image lacking either (no rows at all included) adds two values of 0.
    3. Matching: Hungarian, one-to-one, between the predictions and *all* ground-truth rows,
       costed by Σ |P̂(λ) − P(λ)|² over 100 equidistant λ (see `matching_curve` for how the
       ground truth becomes a curve; a row that cannot become one is matched to nothing).
    4. Only the matched pairs whose ground truth is an ego row are scored: an ego row left
       unmatched is skipped, it costs nothing (fewer predictions than rows can lower LPD).
    5. Per annotated vertex (x*, y*) of that ego row: the real roots λ of V(λ) = y*/H in
       [-0.8, 2.5] (the reference's window, extrapolation included); exactly one root gives the
       pixel error |W·U(λ) − x*|; none or several: the vertex is missed and costs W.
    6. The row's value: the sum over its vertices, divided by its vertical extent in pixels
       (max y* − min y*, at least 1): pixels of error per pixel of height, not a fraction of W.
    7. Averaging: images are taken in the order given (`rowdetr eval`: by file name) in batches
       of `batch_size` (the reference's test script: 20); the values of a batch are pooled, a
       batch with none at all counts as two values of 10; LPD is the mean over every pooled value.

    Where the reference drops a ground-truth row that cannot be fitted, the indices of the rows
    after it shift (a bug); here each row keeps its own index.
    """
    pooled: list[float] = []
    rows = missed = 0
    for start in range(0, len(images), batch_size):
        batch = [lpd_rowdetr_image(image, degree, score_threshold) for image in images[start:start + batch_size]]
        values = [v for score in batch for v in score.values]
        rows += sum(score.matched_rows for score in batch)
        missed += sum(score.missed_points for score in batch)
        pooled += values if values else [EMPTY_BATCH_VALUE] * EMPTY_BATCH_COUNT
    return LpdRowdetrResult(lpd=float(np.mean(pooled)) if pooled else 0.0, images=len(images), rows=rows,
                            missed_points=missed)
