"""TuSimple lane metrics, as the official benchmark computes them and as the RowDetr paper does.

`tusimple_image` follows TuSimple's `lane.py` (LaneEval.bench) step by step, generalized only
where a crop row can do what a lane cannot: cross one image row twice. Each ground-truth row is
sampled at the image's sample rows (every `step` px over the band the ground truth covers, as
TuSimple's h_samples); a sample row the ground truth crosses c times gives c slots, one it
misses gives one "absent" slot. The prediction's x at a slot is its crossing nearest the ground
truth's x. As in lane.py, a slot counts as correct when both are absent or both are present and
closer than 20 px / cos θ (θ from a line fit x = k·y + b of the ground truth), and the rules for
more than four lanes (drop the worst accuracy, forgive one FN, normalize by min(4, n_gt)) and for
more than n_gt + 2 predictions (score 0 accuracy, 0 FP, 1 FN) are kept, so numbers compare with
anything else measured by lane.py. F1 comes from the averaged rates: P = 1 − FP, R = 1 − FN
(each clipped to [0, 1]).

`tusimple_rowdetr_counts` is the paper's variant: one-to-one Hungarian matching on the fraction
of a ground-truth row's annotated vertices that a prediction passes within 20 px; an assigned
pair is a TP when that fraction exceeds 0.85. Following the paper, FN counts ground-truth rows
left unmatched; a ground-truth row assigned to a prediction that fails the test makes that
prediction an FP. An assigned pair that shares no vertex at all (fraction 0) is no match.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rowdetr.metrics.rows import EvalImage, EvalRow, hungarian, nearest_crossing, vertex_errors

PIXEL_THRESHOLD = 20.0
POINT_THRESHOLD = 0.85
SAMPLE_STEP = 10.0


@dataclass(frozen=True)
class TuSimpleImageScore:
    accuracy: float
    fp: float
    fn: float


@dataclass(frozen=True)
class TuSimpleResult:
    accuracy: float
    fpr: float
    fnr: float
    f1: float
    images: int


@dataclass(frozen=True)
class DetectionCounts:
    tp: int
    fp: int
    fn: int

    def __add__(self, other: DetectionCounts) -> DetectionCounts:
        return DetectionCounts(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn)


@dataclass(frozen=True)
class DetectionResult:
    precision: float
    recall: float
    f1: float
    fpr: float
    fnr: float
    tp: int
    fp: int
    fn: int


def sample_rows(image: EvalImage, step: float = SAMPLE_STEP) -> np.ndarray:
    """TuSimple's h_samples for this image: every `step` px over the ground truth's band."""
    low = min(r.y_range[0] for r in image.gt)
    high = max(r.y_range[1] for r in image.gt)
    return np.arange(np.ceil(low / step) * step, high + 1e-9, step)


def _slots(gt: EvalRow, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slot y values and gt x per slot (NaN = ground truth absent at that sample row)."""
    crossings = gt.x_at_y(ys)  # (m, c)
    y_slots: list[float] = []
    x_slots: list[float] = []
    for y, row in zip(ys, crossings, strict=True):
        present = row[np.isfinite(row)]
        if len(present) == 0:
            y_slots.append(y)
            x_slots.append(np.nan)
        else:
            y_slots.extend([y] * len(present))
            x_slots.extend(present)
    return np.asarray(y_slots), np.asarray(x_slots)


def _threshold(y_slots: np.ndarray, x_slots: np.ndarray, pixel_threshold: float) -> float:
    """20 px / cos θ, θ the angle of the least-squares line x = k·y + b through the gt points."""
    valid = np.isfinite(x_slots)
    ys, xs = y_slots[valid], x_slots[valid]
    if len(xs) < 2 or np.ptp(ys) == 0:
        return pixel_threshold
    slope = np.polyfit(ys, xs, 1)[0]
    return pixel_threshold / np.cos(np.arctan(slope))


def _line_accuracy(pred: EvalRow, y_slots: np.ndarray, x_slots: np.ndarray, threshold: float) -> float:
    crossings = pred.x_at_y(y_slots)
    gt_present = np.isfinite(x_slots)
    pred_any = np.any(np.isfinite(crossings), axis=1)
    pred_x = nearest_crossing(crossings, np.where(gt_present, x_slots, 0.0))
    hit_present = gt_present & np.isfinite(pred_x) & (np.abs(pred_x - x_slots) < threshold)
    hit_absent = ~gt_present & ~pred_any
    return float(np.sum(hit_present | hit_absent) / len(x_slots))


def tusimple_image(
    image: EvalImage,
    pixel_threshold: float = PIXEL_THRESHOLD,
    point_threshold: float = POINT_THRESHOLD,
    step: float = SAMPLE_STEP,
) -> TuSimpleImageScore:
    """Accuracy, FP rate and FN rate of one image, as TuSimple's LaneEval.bench."""
    gt, pred = image.gt, image.pred
    if len(gt) + 2 < len(pred):
        return TuSimpleImageScore(0.0, 0.0, 1.0)
    if not gt:
        return TuSimpleImageScore(0.0, 1.0 if pred else 0.0, 0.0)
    ys = sample_rows(image, step)
    line_accs: list[float] = []
    fn = 0.0
    matched = 0.0
    for row in gt:
        y_slots, x_slots = _slots(row, ys)
        threshold = _threshold(y_slots, x_slots, pixel_threshold)
        accs = [_line_accuracy(p, y_slots, x_slots, threshold) for p in pred]
        best = max(accs) if accs else 0.0
        if best < point_threshold:
            fn += 1
        else:
            matched += 1
        line_accs.append(best)
    fp = len(pred) - matched
    if len(gt) > 4 and fn > 0:
        fn -= 1
    total = sum(line_accs)
    if len(gt) > 4:
        total -= min(line_accs)
    normalizer = max(min(4.0, len(gt)), 1.0)
    return TuSimpleImageScore(
        accuracy=total / normalizer, fp=fp / len(pred) if pred else 0.0, fn=fn / normalizer
    )


def f1_from_rates(fpr: float, fnr: float) -> float:
    precision = float(np.clip(1.0 - fpr, 0.0, 1.0))
    recall = float(np.clip(1.0 - fnr, 0.0, 1.0))
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def tusimple(images: list[EvalImage], **kwargs) -> TuSimpleResult:
    """The official TuSimple numbers over a data set: per-image rates averaged, F1 from them."""
    scores = [tusimple_image(image, **kwargs) for image in images]
    if not scores:
        return TuSimpleResult(0.0, 0.0, 0.0, 0.0, 0)
    accuracy = float(np.mean([s.accuracy for s in scores]))
    fpr = float(np.mean([s.fp for s in scores]))
    fnr = float(np.mean([s.fn for s in scores]))
    return TuSimpleResult(accuracy, fpr, fnr, f1_from_rates(fpr, fnr), len(scores))


def vertex_accuracy_matrix(image: EvalImage, pixel_threshold: float = PIXEL_THRESHOLD) -> np.ndarray:
    """(n_gt, n_pred) fraction of each gt row's vertices a prediction passes within the threshold."""
    matrix = np.zeros((len(image.gt), len(image.pred)))
    for g, gt in enumerate(image.gt):
        for p, pred in enumerate(image.pred):
            errors = vertex_errors(gt, pred)
            matrix[g, p] = float(np.mean(np.nan_to_num(errors, nan=np.inf) < pixel_threshold))
    return matrix


def tusimple_rowdetr_counts(
    image: EvalImage, pixel_threshold: float = PIXEL_THRESHOLD, point_threshold: float = POINT_THRESHOLD
) -> DetectionCounts:
    accuracy = vertex_accuracy_matrix(image, pixel_threshold)
    gt_index, pred_index = hungarian(1.0 - accuracy)
    assigned = accuracy[gt_index, pred_index]
    matched = int(np.sum(assigned > 0))
    tp = int(np.sum(assigned > point_threshold))
    return DetectionCounts(tp=tp, fp=len(image.pred) - tp, fn=len(image.gt) - matched)


def detection_result(counts: DetectionCounts) -> DetectionResult:
    precision = counts.tp / (counts.tp + counts.fp) if counts.tp + counts.fp else 0.0
    recall = counts.tp / (counts.tp + counts.fn) if counts.tp + counts.fn else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return DetectionResult(
        precision=precision,
        recall=recall,
        f1=f1,
        fpr=1.0 - precision if counts.tp + counts.fp else 0.0,
        fnr=1.0 - recall if counts.tp + counts.fn else 0.0,
        tp=counts.tp,
        fp=counts.fp,
        fn=counts.fn,
    )


def tusimple_rowdetr(images: list[EvalImage], **kwargs) -> DetectionResult:
    """The paper's TuSimple F1: counts summed over the data set, then P, R and F1."""
    total = DetectionCounts(0, 0, 0)
    for image in images:
        total = total + tusimple_rowdetr_counts(image, **kwargs)
    return detection_result(total)
