"""Score a folder of predictions against a folder of ground truth (what `rowdetr eval` does).

Files are paired by img_id. Every inconsistency is a `LabelFileError` naming the file: a
prediction for an image with no ground truth, a different image size, a ground-truth row that
cannot be fitted. A ground-truth image without a prediction file is an error too (an
incomplete run should not look like a model that found nothing) unless `allow_missing`.
"""

from __future__ import annotations

from pathlib import Path

from rowdetr.data.labels import ImageLabels, LabelFileError, read_label_dir
from rowdetr.geometry import RowGeometryError, fit_row
from rowdetr.metrics import MetricsReport, evaluate
from rowdetr.metrics.rows import EvalImage, eval_image


def _check_fittable(path: Path, labels: ImageLabels, degree: int) -> None:
    for index, row in enumerate(labels.rows):
        if row.coeffs is not None:
            continue
        try:
            fit_row(row.points, labels.width, labels.height, degree)
        except RowGeometryError as error:
            raise LabelFileError(path, f"labels[{index}]: {error}") from error


def load_pairs(
    gt_dir: Path | str,
    pred_dir: Path | str,
    score_threshold: float | None = None,
    allow_missing: bool = False,
    degree: int = 2,
) -> list[EvalImage]:
    truth = read_label_dir(gt_dir)
    predictions = read_label_dir(pred_dir)
    if not truth:
        raise LabelFileError(gt_dir, "no *.json label files in this folder")
    for img_id, (path, _) in predictions.items():
        if img_id not in truth:
            raise LabelFileError(path, f"img_id {img_id!r} has no ground truth in {gt_dir}")
    images = []
    for img_id, (gt_path, gt) in truth.items():
        _check_fittable(gt_path, gt, degree)
        pred = predictions.get(img_id)
        if pred is None and not allow_missing:
            raise LabelFileError(
                gt_path,
                f"no prediction file for img_id {img_id!r} in {pred_dir} (--allow-missing scores it empty)",
            )
        if pred is not None:
            pred_path, pred_labels = pred
            if (pred_labels.width, pred_labels.height) != (gt.width, gt.height):
                raise LabelFileError(
                    pred_path,
                    f"image size {pred_labels.width}x{pred_labels.height} differs from the ground truth's "
                    f"{gt.width}x{gt.height} ({gt_path})",
                )
            _check_fittable(pred_path, pred_labels, degree)
        images.append(eval_image(gt, pred[1] if pred else None, score_threshold))
    return images


def evaluate_folders(
    gt_dir: Path | str,
    pred_dir: Path | str,
    score_threshold: float | None = None,
    allow_missing: bool = False,
    degree: int = 2,
) -> MetricsReport:
    return evaluate(load_pairs(gt_dir, pred_dir, score_threshold, allow_missing, degree), degree)
