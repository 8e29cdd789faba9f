"""A large JPEG is decoded no larger than the model needs, and its rows still come back in its own pixels.

The reference is the same model on the same file decoded at full size and resized in one step. Two
ways of shrinking an image are never pixel-identical, so the rows may differ slightly; the tolerance
is stated in pixels of the model's input, the resolution the model actually sees.
"""

from __future__ import annotations

import math
import struct
import time

import cv2
import numpy as np
import pytest

from annotations.schemas import MIN_THRESHOLD, JobStatus, PrelabelRequest, ProjectCreate
from annotations.store import Store
from app.jobs import PrelabelRunner
from rowdetr.data.synthetic import generate
from rowdetr.inference import ModelImage, Prediction, Predictor, decode_image, decode_reduced, encode_image
from rowdetr.weights import default_checkpoint

WIDTH, HEIGHT = 4000, 3000  # a 12 MP camera frame
ORIENTATION_ROTATE_CW = 6  # EXIF: display the stored pixels turned a quarter turn clockwise


@pytest.fixture(scope="module")
def predictor() -> Predictor:
    return Predictor.from_checkpoint(default_checkpoint())


@pytest.fixture(scope="module")
def field():
    """A synthetic field drawn at 4000x3000 (so its texture is a camera's, not an upscaled blur) and its rows."""
    return generate("easy", 3002, (WIDTH, HEIGHT))


@pytest.fixture(scope="module")
def jpeg(field) -> bytes:
    return encode_image(field.image, ".jpg", 92)


def with_orientation(jpeg: bytes, orientation: int) -> bytes:
    """The JPEG with an EXIF segment (APP1) holding just the orientation tag, as a phone writes it."""
    entry = struct.pack(">HHIHH", 0x0112, 3, 1, orientation, 0)  # tag, SHORT, one value, value, padding
    tiff = b"MM\x00*" + struct.pack(">I", 8) + struct.pack(">H", 1) + entry + struct.pack(">I", 0)
    app1 = b"Exif\x00\x00" + tiff
    return jpeg[:2] + b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1 + jpeg[2:]


def distance(points: np.ndarray, polyline: np.ndarray) -> float:
    """Mean distance in pixels from each of `points` to the nearest point of `polyline`."""
    start, end = polyline[None, :-1], polyline[None, 1:]
    p = points[:, None]
    d = end - start
    t = np.clip(((p - start) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(p - (start + t[..., None] * d), axis=-1).min(axis=1).mean())


def row_gaps(reference: list[np.ndarray], other: list[np.ndarray]) -> np.ndarray:
    """For each reference row, how far (px) the nearest row of `other` lies from it."""
    return np.array([min(distance(row, o) for o in other) for row in reference])


def polylines(prediction: Prediction) -> list[np.ndarray]:
    return [row.polyline for row in prediction.rows]


def assert_same_rows(predictor: Predictor, reference: Prediction, other: Prediction) -> None:
    assert len(other.rows) == len(reference.rows)
    gaps = row_gaps(polylines(reference), polylines(other))
    model_pixel = reference.width / predictor.input_size[0]  # original pixels per pixel of the model's input
    assert gaps.max() < 1.0 * model_pixel, gaps.round(1)  # no row moves by a model pixel (12.5 px here)
    assert gaps.mean() < 0.25 * model_pixel, gaps.round(1)  # and on average by a quarter of one


def assert_near_truth(rows: list[np.ndarray], truth: list[np.ndarray], width: int) -> None:
    """The four rows nearest the robot are found where they are, in the original image's pixels."""
    central = sorted(truth, key=lambda row: abs(row[0, 0] - width / 2))[:4]  # row[0]: the camera end
    for row in central:
        assert min(distance(row, found) for found in rows) < 0.015 * width


def test_a_12_mp_jpeg_gives_the_full_decodes_rows_in_its_own_pixels(predictor, field, jpeg):
    reduced = predictor.predict(jpeg, threshold=0.5)
    full = predictor.predict(decode_image(jpeg), threshold=0.5)  # the array path decodes at full size
    assert (reduced.width, reduced.height) == (WIDTH, HEIGHT)
    assert_same_rows(predictor, full, reduced)
    assert_near_truth(polylines(reduced), field.rows, WIDTH)


def test_the_prepared_image_is_the_models_input_with_the_original_size(predictor, jpeg):
    prepared = predictor.prepare(jpeg)
    width, height = predictor.input_size
    assert prepared.pixels.shape == (height, width, 3)
    assert (prepared.width, prepared.height) == (WIDTH, HEIGHT)


@pytest.mark.parametrize("size", [(4000, 3000), (4001, 3001), (3000, 4000), (1280, 720), (2559, 1279), (640, 384),
                                  (300, 200)])
def test_the_reduced_decode_is_never_smaller_than_the_model_input(predictor, size):
    width, height = size
    image = cv2.resize(generate("easy", 3002, (320, 192)).image, size, interpolation=cv2.INTER_LINEAR)
    data = encode_image(image, ".jpg", 92)
    min_side = max(predictor.input_size)
    pixels, original_width, original_height = decode_reduced(data, min_side)
    assert (original_width, original_height) == size  # from the header, not the decoded pixels times a factor
    short = min(pixels.shape[:2])
    assert short >= min(min_side, width, height)  # an image smaller than the model's input is decoded in full
    eighth = (math.ceil(height / 8), math.ceil(width / 8))
    assert short < 2 * min_side or pixels.shape[:2] == eighth  # and it is reduced as far as that allows


def test_a_png_is_decoded_in_full(predictor, field):
    image = cv2.resize(field.image, (1600, 1200), interpolation=cv2.INTER_AREA)
    pixels, width, height = decode_reduced(encode_image(image, ".png"), max(predictor.input_size))
    assert (width, height) == (1600, 1200)
    np.testing.assert_array_equal(pixels, image)


def test_an_exif_rotated_jpeg_gives_rows_in_the_displayed_orientation(predictor, field, jpeg):
    # The camera stored the frame turned a quarter turn anticlockwise and says so in EXIF: shown upright.
    stored = np.ascontiguousarray(np.rot90(field.image, k=1))  # (4000, 3000): width 3000, height 4000
    rotated = with_orientation(encode_image(stored, ".jpg", 92), ORIENTATION_ROTATE_CW)
    prediction = predictor.predict(rotated, threshold=0.5)
    assert (prediction.width, prediction.height) == (WIDTH, HEIGHT)
    assert_same_rows(predictor, predictor.predict(decode_image(jpeg), threshold=0.5), prediction)
    assert_near_truth(polylines(prediction), field.rows, WIDTH)


def test_a_prelabel_job_on_a_12_mp_jpeg_stores_rows_in_its_pixels(tmp_path, jpeg, field, predictor):
    from app.model_service import ModelService

    store = Store(f"sqlite:///{tmp_path / 'rowdetr.db'}", tmp_path / "images")
    model = ModelService(default_checkpoint(), store, torch_threads=1)
    runner = PrelabelRunner(store, model, batch_size=2)
    try:
        pid = store.create_project(ProjectCreate(name="field")).id
        iid = store.add_image(pid, "camera.jpg", jpeg).id
        job = store.create_job(pid, PrelabelRequest(), "admin", model.model_version)
        batch = runner._gather(job.id, after=None)  # on the job's thread: decoded there, at the model's size
        assert batch is not None
        assert isinstance(batch.decoded[iid], ModelImage)
        assert batch.decoded[iid].pixels.shape[1::-1] == predictor.input_size
        runner.start()
        runner.submit(job)
        deadline = time.monotonic() + 60
        while store.get_job(job.id).status.active:
            assert time.monotonic() < deadline, store.get_job(job.id)
            time.sleep(0.02)
        assert store.get_job(job.id).status == JobStatus.done
        rows = store.get_annotation(iid).rows
        stored = [np.array(row.points) for row in rows]  # the vertices a labeler drags
        # A job stores every candidate down to MIN_THRESHOLD; the editor shows those at the project's threshold.
        expected = polylines(predictor.predict(decode_image(jpeg), threshold=MIN_THRESHOLD))
        assert len(stored) == len(expected)
        assert row_gaps(stored, expected).max() < WIDTH / predictor.input_size[0]
        shown = [points for points, row in zip(stored, rows, strict=True) if row.score >= PrelabelRequest().threshold]
        assert_near_truth(shown, field.rows, WIDTH)
    finally:
        runner.stop()
        model.close()
        store.close()
