"""What a pre-label job stores: vertices a labeler drags, valid Rows, each image's own rows, nothing after a cancel."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from annotations.schemas import MIN_THRESHOLD, Job, JobStatus, PrelabelRequest, ProjectCreate, Row, RowSource, Status
from annotations.store import Store
from app.jobs import EDIT_VERTICES, PrelabelRunner, model_rows, vertices_along
from rowdetr.data.synthetic import generate
from rowdetr.inference import PredictedRow, Prediction, encode_image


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
    assert row.source == RowSource.model
    assert row.score == 0.9123
    assert row.u == coeffs[0].tolist()
    assert row.v == coeffs[1].tolist()
    assert row.points[0] == [100.0, 380.0]
    assert row.points[-1] == [140.0, 0.0]
    assert len(row.points) == EDIT_VERTICES


# ------------------------------------------------------------------------------------------------
# The runner, with the demo model on SQLite: batches are gathered and queued ahead of the model.


@pytest.fixture
def store(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'rowdetr.db'}", tmp_path / "images")
    yield store
    store.close()


def field_images(count: int) -> list[bytes]:
    return [encode_image(generate("mixed", 70 + i, (320, 192)).image, ".jpg") for i in range(count)]


def run_to_end(runner: PrelabelRunner, store: Store, job_id: int) -> Job:
    runner.submit(store.get_job(job_id))
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        job = store.get_job(job_id)
        if not job.status.active:
            return job
        time.sleep(0.01)
    raise AssertionError(f"job {job_id} did not end: {store.get_job(job_id)}")


def test_every_image_gets_its_own_prediction_and_a_broken_file_fails_alone(store, model):
    images = field_images(7)
    pid = store.create_project(ProjectCreate(name="field")).id
    ids = [store.add_image(pid, f"{i}.jpg", data).id for i, data in enumerate(images)]
    store.image_file(ids[3]).write_bytes(b"not a jpeg any more")  # the disk went bad under one image
    for iid in ids[:2]:  # a labeler opened the first two: the job's first batch is answered from the cache
        asyncio.run(model.predict_image(iid))
    deadline = time.monotonic() + 10.0
    while len(store.get_predictions(ids[:2], model.model_version)) < 2:
        assert time.monotonic() < deadline, "the predictions the labeler asked for were never cached"
        time.sleep(0.01)
    assert len(store.get_predictions(ids[:2], model.model_version)) == 2
    runner = PrelabelRunner(store, model, batch_size=2)
    runner.start()
    try:
        job = run_to_end(runner, store, store.create_job(pid, PrelabelRequest(), "admin", model.model_version).id)
    finally:
        runner.stop()
    assert job.status == JobStatus.done
    assert job.done == 7
    assert job.errors == 1
    assert job.error_messages[0].startswith(f"image {ids[3]}:")
    for iid, data in zip(ids, images, strict=True):
        annotation = store.get_annotation(iid)
        if iid == ids[3]:
            assert annotation.version == 0
            continue
        # every candidate, whatever the job's threshold: the editor's slider hides the weak ones
        expected = model_rows(model.predictor.predict(data, threshold=MIN_THRESHOLD), threshold=MIN_THRESHOLD)
        assert annotation.status == Status.prelabeled, iid
        assert expected, f"the demo model finds no row in image {iid}"
        assert len(annotation.rows) == len(expected)
        for stored, alone in zip(annotation.rows, expected, strict=True):  # batched vs alone: float noise only
            np.testing.assert_allclose([stored.u, stored.v], [alone.u, alone.v], atol=1e-5)
            np.testing.assert_allclose(stored.points, alone.points, atol=0.02)


def test_a_job_cancelled_between_batches_writes_nothing_more(store, model, monkeypatch):
    pid = store.create_project(ProjectCreate(name="field")).id
    ids = [store.add_image(pid, f"{i}.jpg", data).id for i, data in enumerate(field_images(6))]
    job = store.create_job(pid, PrelabelRequest(), "admin", model.model_version)
    runner = PrelabelRunner(store, model, batch_size=2)
    write = runner._write

    def write_then_cancel(*args):  # a reviewer presses cancel as the first batch is committed
        write(*args)
        store.cancel_job(job.id)

    monkeypatch.setattr(runner, "_write", write_then_cancel)
    runner.start()
    try:
        ended = run_to_end(runner, store, job.id)
    finally:
        runner.stop()
    assert ended.status == JobStatus.cancelled
    assert ended.done == 2
    assert [store.get_annotation(iid).version for iid in ids] == [1, 1, 0, 0, 0, 0]
