"""What a pre-label job stores for a predicted row: the vertices a labeler drags, and a valid Row."""

from __future__ import annotations

import numpy as np
import pytest

from annotations.schemas import Row, RowSource
from app.jobs import EDIT_VERTICES, model_rows, vertices_along
from rowdetr.inference import PredictedRow, Prediction


def arc_length_reference(polyline: np.ndarray, count: int) -> np.ndarray:
    """The textbook construction: interpolate x and y at evenly spaced cumulative arc lengths."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(polyline, axis=0), axis=1))])
    targets = np.linspace(0.0, arc[-1], count)
    return np.stack([np.interp(targets, arc, polyline[:, 0]), np.interp(targets, arc, polyline[:, 1])], axis=1)


@pytest.mark.parametrize("seed", range(20))
def test_vertices_are_evenly_spaced_along_the_row(seed):
    rng = np.random.default_rng(seed)
    steps = rng.normal(size=(int(rng.integers(9, 60)), 2)) * rng.uniform(1, 30)
    steps[rng.random(len(steps)) < 0.1] = 0.0  # repeated points (a clipped end) must not break the walk
    polyline = 300 + np.cumsum(steps, axis=0)
    vertices = np.array(vertices_along(polyline))
    assert vertices.shape == (EDIT_VERTICES, 2)
    np.testing.assert_allclose(vertices, arc_length_reference(polyline, EDIT_VERTICES), atol=0.0051)
    assert vertices_along(polyline.tolist()) == vertices.tolist()  # a cached polyline is a list


def test_short_polylines_keep_their_points():
    assert vertices_along(np.array([[1.234, 2.0], [5.0, 6.789]])) == [[1.23, 2.0], [5.0, 6.79]]


def test_predicted_rows_become_valid_model_rows():
    polyline = np.stack([np.linspace(100, 140, 30), np.linspace(380, 0, 30)], axis=1)
    coeffs = np.array([[0.0, 0.1, 0.3], [0.0, -1.0, 1.0]])
    prediction = Prediction(width=640, height=384, model_version="m", elapsed_ms=1.0, rows=[
        PredictedRow(coeffs=coeffs, score=0.91234, polyline=polyline, query=0),
        PredictedRow(coeffs=coeffs, score=0.2, polyline=polyline, query=1),  # below the threshold
    ])
    rows = model_rows(prediction, threshold=0.5)
    assert len(rows) == 1
    row = rows[0]
    assert Row.model_validate(row.model_dump()) == row  # what the store writes would pass validation
    assert (row.source, row.score, row.u, row.v) == (RowSource.model, 0.9123, coeffs[0].tolist(), coeffs[1].tolist())
    assert row.points[0] == [100.0, 380.0] and row.points[-1] == [140.0, 0.0] and len(row.points) == EDIT_VERTICES
