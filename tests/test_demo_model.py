"""The shipped demo checkpoint loads and finds the rows of a fixed synthetic image."""

from __future__ import annotations

import cv2
import numpy as np

from rowdetr.data.synthetic import generate
from rowdetr.inference import Predictor
from rowdetr.metrics import tusimple_rowdetr
from rowdetr.metrics.rows import EvalImage, EvalRow, central_rows, vertex_errors
from rowdetr.weights import default_checkpoint


def test_demo_checkpoint_finds_the_rows_of_a_fixed_image():
    predictor = Predictor.from_checkpoint(default_checkpoint())
    assert predictor.model_version.startswith("demo-")
    sample = generate("easy", 3002, (640, 384))  # 11 rows, never seen in training (seeds >= 1e6)
    prediction = predictor.predict(sample.image, threshold=0.5)
    truth = [EvalRow(r) for r in sample.rows]
    found = [EvalRow(r.polyline) for r in prediction.rows]
    assert abs(len(found) - len(truth)) <= 1
    # The four rows nearest the robot (what it steers by) lie within 8 px (1.25 % of the width).
    for index in central_rows(truth, 640, 384, 4):
        assert min(np.nanmean(vertex_errors(truth[index], row)) for row in found) < 8.0
    assert tusimple_rowdetr([EvalImage("fixed", 640, 384, gt=truth, pred=found)]).f1 >= 0.9


def test_demo_prediction_scales_with_the_image():
    predictor = Predictor.from_checkpoint(default_checkpoint())
    image = generate("easy", 3002, (640, 384)).image
    small = predictor.predict(image)
    large = predictor.predict(cv2.resize(image, (1280, 768), interpolation=cv2.INTER_CUBIC))
    assert (large.width, large.height) == (1280, 768)
    assert len(small.rows) == len(large.rows)
    # Normalized curves describe the same rows at both sizes (to about a pixel at 640x384).
    for row in small.rows:
        assert min(np.abs(other.coeffs - row.coeffs).max() for other in large.rows) < 0.01
