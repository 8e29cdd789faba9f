"""What every metric needs of a row: where it crosses an image row, and where it meets the bottom.

Ground truth comes as polylines; predictions as polylines, or, when RowDetr wrote them, as the
exact curve. `EvalRow` hides the difference: `x_at_y` solves V(λ) = y on the curve when there is
one and intersects the polyline otherwise. Both may return several crossings per image row
(a row that curls back), so metrics work with *slots*: one per (image row, crossing).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rowdetr.data.labels import ImageLabels, RowLabel
from rowdetr.geometry import RowCurve, RowGeometryError, curve_from_coeffs, fit_row, polyline_x_at_y


@dataclass(frozen=True)
class EvalRow:
    """A row to score: its pixel polyline, an optional exact curve and an optional score."""

    points: np.ndarray  # (n, 2) pixels [x, y]
    score: float | None = None
    curve: RowCurve | None = None

    def x_at_y(self, ys: np.ndarray) -> np.ndarray:
        """x of every crossing with the image rows ys (m,) → (m, c), NaN-padded."""
        if self.curve is not None:
            return self.curve.x_at_y(ys)
        return polyline_x_at_y(self.points, ys)

    @property
    def y_range(self) -> tuple[float, float]:
        return float(self.points[:, 1].min()), float(self.points[:, 1].max())

    def bottom_x(self, height: int) -> float:
        """Where the row, extended along its camera-end segment, meets the image's bottom edge.

        Rows that stop above the bottom edge (a gap, a crop at the border) still have a well
        defined lateral position for choosing the ego rows.
        """
        pts = self.points
        end = 0 if pts[0, 1] >= pts[-1, 1] else len(pts) - 1
        near = pts[end]
        other = pts[1] if end == 0 else pts[-2]
        dy = near[1] - other[1]
        if abs(dy) < 1e-9:
            return float(near[0])
        return float(near[0] + (height - 1 - near[1]) * (near[0] - other[0]) / dy)


@dataclass(frozen=True)
class EvalImage:
    """Ground truth and predictions of one image, in its own pixels."""

    img_id: str
    width: int
    height: int
    gt: list[EvalRow] = field(default_factory=list)
    pred: list[EvalRow] = field(default_factory=list)


def eval_row(label: RowLabel, width: int, height: int) -> EvalRow:
    curve = curve_from_coeffs(label.coeffs, width, height) if label.coeffs is not None else None
    return EvalRow(points=label.points, score=label.score, curve=curve)


def eval_image(gt: ImageLabels, pred: ImageLabels | None, score_threshold: float | None = None) -> EvalImage:
    """Pair a ground-truth file with a prediction file (None: nothing was predicted)."""
    pred_rows: list[EvalRow] = []
    if pred is not None:
        if (pred.width, pred.height) != (gt.width, gt.height):
            raise ValueError(
                f"image {gt.img_id!r}: prediction is for {pred.width}x{pred.height}, "
                f"ground truth for {gt.width}x{gt.height}"
            )
        pred_rows = [eval_row(r, gt.width, gt.height) for r in pred.rows if len(r.points) >= 2]
        if score_threshold is not None:
            pred_rows = [r for r in pred_rows if r.score is None or r.score >= score_threshold]
    gt_rows = [eval_row(r, gt.width, gt.height) for r in gt.rows if len(r.points) >= 2]
    return EvalImage(img_id=gt.img_id, width=gt.width, height=gt.height, gt=gt_rows, pred=pred_rows)


def row_curve(row: EvalRow, width: int, height: int, degree: int = 2) -> RowCurve:
    """The row's exact curve, or the degree-k fit of its polyline."""
    if row.curve is not None:
        return row.curve
    try:
        return fit_row(row.points, width, height, degree)
    except RowGeometryError as error:
        raise ValueError(f"cannot fit a curve to a row: {error}") from error


def nearest_crossing(candidates: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per slot, the candidate crossing (m, c) closest to the reference x (m,); NaN if none."""
    if candidates.shape[1] == 0:
        return np.full(len(reference), np.nan)
    distance = np.abs(candidates - reference[:, None])
    distance = np.where(np.isnan(distance), np.inf, distance)
    best = np.argmin(distance, axis=1)
    chosen = candidates[np.arange(len(reference)), best]
    return np.where(np.isfinite(distance.min(axis=1)), chosen, np.nan)


def gt_slots(row: EvalRow, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(y, x) of every crossing of a ground-truth row with the image rows ys; rows it misses drop."""
    crossings = row.x_at_y(ys)  # (m, c)
    found = np.isfinite(crossings)
    y_slot = np.broadcast_to(ys[:, None], crossings.shape)[found]
    return y_slot, crossings[found]


def vertex_errors(gt: EvalRow, pred: EvalRow) -> np.ndarray:
    """|Δx| at each annotated ground-truth vertex to the nearest crossing of pred; NaN if none."""
    xs = nearest_crossing(pred.x_at_y(gt.points[:, 1]), gt.points[:, 0])
    return np.abs(xs - gt.points[:, 0])


def hungarian(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost one-to-one assignment (scipy is imported here only, when matching is used)."""
    from scipy.optimize import linear_sum_assignment

    if cost.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    return linear_sum_assignment(cost)


def central_rows(rows: list[EvalRow], width: int, height: int, count: int) -> list[int]:
    """Indices of the `count` rows whose bottom-edge position is nearest the image centre."""
    offsets = [abs(r.bottom_x(height) - width / 2) for r in rows]
    return [int(i) for i in np.argsort(offsets, kind="stable")[:count]]


def ego_rows(rows: list[EvalRow], width: int, height: int) -> tuple[int | None, int | None]:
    """The rows bounding the robot's lane: nearest the centre on the left and on the right."""
    left: tuple[float, int] | None = None
    right: tuple[float, int] | None = None
    for index, row in enumerate(rows):
        x = row.bottom_x(height)
        if x < width / 2:
            if left is None or x > left[0]:
                left = (x, index)
        elif right is None or x < right[0]:
            right = (x, index)
    return (left[1] if left else None), (right[1] if right else None)
