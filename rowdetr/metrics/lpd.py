"""Lane position deviation (Satzoda & Trivedi 2014) adapted to crop rows, in two variants.

The ego rows bound the robot's lane: of the rows extended to the image's bottom edge, the one
nearest the centre on the left and the one nearest on the right. They are chosen the same way
among the ground truth and among the predictions, because a robot steers by the rows *it*
believes are ego: a false positive between the ego rows is a real error and costs here.

`lpd`: for each ego side present in the ground truth, the mean absolute horizontal error over
every pixel row of the ground-truth row's vertical extent (a pixel row the predicted ego row
does not reach, or a missing predicted ego row, costs W), averaged over the sides; reported in
pixels and as a fraction of the width, each averaged over images with ground truth.

`lpd_rowdetr`: the reference code's variant that the paper reports (0.405): the sum over the
ground-truth row's annotated vertices of the normalized horizontal error |Δx| / W (missing: 1),
divided by the row's normalized vertical extent (Δy / H).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rowdetr.metrics.rows import EvalImage, EvalRow, ego_rows, gt_slots, nearest_crossing, vertex_errors


@dataclass(frozen=True)
class LpdResult:
    lpd_px: float
    lpd_fraction: float
    images: int


@dataclass(frozen=True)
class LpdRowdetrResult:
    lpd: float
    images: int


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


def side_deviation_rowdetr(gt: EvalRow, pred: EvalRow | None, width: int, height: int) -> float:
    """Σ_vertices |Δx| / W (missing: 1), divided by the row's normalized vertical extent."""
    low, high = gt.y_range
    extent = max((high - low) / height, 1.0 / height)
    if pred is None:
        return len(gt.points) / extent
    errors = vertex_errors(gt, pred) / width
    return float(np.sum(np.nan_to_num(errors, nan=1.0)) / extent)


def lpd_rowdetr_image(image: EvalImage) -> float | None:
    pairs = _ego_pairs(image)
    if not pairs:
        return None
    return float(
        np.mean([side_deviation_rowdetr(gt, pred, image.width, image.height) for gt, pred in pairs])
    )


def lpd_rowdetr(images: list[EvalImage]) -> LpdRowdetrResult:
    values = [v for image in images if (v := lpd_rowdetr_image(image)) is not None]
    return LpdRowdetrResult(lpd=float(np.mean(values)) if values else 0.0, images=len(values))
