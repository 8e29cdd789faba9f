"""The classical detector (`--model classical`): rows on synthetic fields without any training, none on
bare soil, through `rowdetr predict` into `rowdetr eval`, and pre-labels from a real `rowdetr serve`.

The floors sit a little below what the detector scores on these very images, so that a real loss of
accuracy fails them while an equally good change of its details does not.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
from live_server import LiveServer

from rowdetr.classical import MODEL_VERSION, ClassicalDetector
from rowdetr.cli import main
from rowdetr.data.labels import ImageLabels, RowLabel, rows_from_polylines
from rowdetr.data.synthetic import SynthPreset, generate, get_preset, write_dataset
from rowdetr.evaluation import evaluate_folders
from rowdetr.geometry import RowCurve
from rowdetr.inference import encode_image
from rowdetr.metrics import EvalImage, crda, eval_image, tusimple_rowdetr
from rowdetr.predictors import load_predictor
from tests.fields import HEIGHT, WIDTH, plant_row, render, row_points, soil

FLOORS = {"easy": (0.82, 0.79), "curved": (0.74, 0.59)}  # (paper's F1, CRDA) over seeds 100..111


@pytest.fixture(scope="module")
def detector() -> ClassicalDetector:
    return load_predictor("classical")


def scored(detector: ClassicalDetector, preset: str | SynthPreset, seed: int, size: tuple[int, int] = (640, 384),
           jpeg: bool = False) -> EvalImage:
    sample = generate(preset, seed, size)
    height, width = sample.image.shape[:2]
    prediction = detector.predict(encode_image(sample.image, ".jpg") if jpeg else sample.image)
    assert (prediction.width, prediction.height, prediction.model_version) == (width, height, MODEL_VERSION)
    for index, row in enumerate(prediction.rows):
        assert row.coeffs.shape == (2, 3) and 0.0 <= row.score <= 1.0 and row.query == index
        assert np.all((row.polyline >= 0) & (row.polyline <= [width - 1, height - 1]))
    truth = ImageLabels(str(seed), width, height, rows_from_polylines(sample.rows))
    found = ImageLabels(str(seed), width, height,
                        [RowLabel(points=r.polyline, score=r.score, coeffs=r.coeffs) for r in prediction.rows])
    return eval_image(truth, found)


@pytest.mark.parametrize("preset", sorted(FLOORS))
def test_finds_most_rows_of_synthetic_fields(detector, preset):
    images = [scored(detector, preset, seed) for seed in range(100, 112)]
    f1_floor, crda_floor = FLOORS[preset]
    assert tusimple_rowdetr(images).f1 >= f1_floor
    assert crda(images).crda >= crda_floor


def test_rows_of_a_large_jpeg_are_in_its_own_pixels(detector):
    """A 1600×960 JPEG is decoded reduced and worked on at 640 wide; its rows must land on the photo's rows."""
    images = [scored(detector, "easy", seed, (1600, 960), jpeg=True) for seed in range(200, 204)]
    assert crda(images).crda >= 0.85
    assert tusimple_rowdetr(images).recall >= 0.6


def test_rows_that_start_ahead_of_the_camera_are_found_and_stop_where_their_plants_begin(detector):
    """A field whose rows start a few metres ahead (a field's end, an emergence gap): bare soil fills the
    bottom of the image. The rows are still found, and are not drawn on over the bare soil to the bottom edge."""
    ahead = replace(get_preset("easy"), row_start_prob=1.0, row_start_frac=(0.25, 0.35), row_start_ragged_m=(0.0, 0.0))
    images = [scored(detector, ahead, seed) for seed in range(100, 112)]
    for image in images:
        truth_bottom = max(row.y_range[1] for row in image.gt)
        assert truth_bottom < 0.75 * image.height, image.img_id  # the bottom quarter at least is bare
        assert max(row.y_range[1] for row in image.pred) <= truth_bottom + 0.1 * image.height, image.img_id
    assert tusimple_rowdetr(images).recall >= 0.85
    assert crda(images).crda >= 0.85


def test_a_row_whose_plants_begin_further_ahead_than_its_neighbours_is_found(detector):
    """Hand-drawn field: rows 1 and 3 have plants only over the upper third (sown later, or not emerged
    near the camera); rows 0, 2 and 4 from the bottom up. All five are found, each on its own plants."""
    image = render([0, 1, 2, 3, 4], plants_until={1: HEIGHT / 3, 3: HEIGHT / 3})
    rows = detector.predict(image).rows
    at = np.array([0.2 * HEIGHT])
    found = [float(RowCurve(row.coeffs, WIDTH, HEIGHT).x_at_y(at)[0, 0]) for row in rows]
    for index in range(5):
        truth = float(np.interp(at[0], row_points(index)[::-1, 1], row_points(index)[::-1, 0]))
        assert min(abs(x - truth) for x in found) < 4, index


def test_rows_of_small_seedlings_on_clean_soil_score_above_the_threshold(detector):
    """Seedlings 4 px across, one every 10 px of row: each band's mean evidence is faint, but on clean soil the
    rows are plain to see, so all five are pre-labelled (scored at least the default threshold)."""
    image = soil(WIDTH, HEIGHT)
    for index in range(5):
        plant_row(image, row_points(index), radius=2.0, step=10, seed=index)
    rows = detector.predict(encode_image(image, ".jpg")).rows  # as a photo comes; the default threshold, 0.5
    at = np.array([0.5 * HEIGHT])
    found = [float(RowCurve(row.coeffs, WIDTH, HEIGHT).x_at_y(at)[0, 0]) for row in rows]
    for index in range(5):
        truth = float(np.interp(at[0], row_points(index)[::-1, 1], row_points(index)[::-1, 0]))
        assert found and min(abs(x - truth) for x in found) < 4, index


def test_bare_soil_gives_no_rows(detector):
    """Soil with straw residue and cloud shadows but no plant at all: nothing to pre-label."""
    bare = replace(get_preset("mixed"), missing_plant_prob=(1.0, 1.0), weed_prob=0.0, residue_prob=1.0,
                   shadow_prob=1.0)
    for seed in range(8):
        assert detector.predict(generate(bare, seed).image).rows == [], seed


def test_intermediates_are_refused_with_the_reason(detector):
    with pytest.raises(ValueError, match="the classical detector has no network intermediates"):
        detector.predict(generate("easy", 0).image, intermediates=True)


def test_predict_cli_writes_what_eval_reads(tmp_path, capsys):
    write_dataset("easy", 6, 100, (640, 384), tmp_path / "data", progress=False)
    out = tmp_path / "out"
    assert main(["predict", str(tmp_path / "data" / "images"), "--out", str(out), "--model", "classical"]) == 0
    assert f"({MODEL_VERSION})" in capsys.readouterr().out
    assert len(list((out / "labels").glob("*.json"))) == 6
    assert len(list((out / "overlays").glob("*.jpg"))) == 6
    report = evaluate_folders(tmp_path / "data" / "labels", out / "labels")
    assert report.images == 6
    assert report.tusimple_rowdetr.f1 >= 0.75
    assert report.crda.crda >= 0.75
    # a misspelt model is named, with the choice it missed
    assert main(["predict", str(tmp_path / "data" / "images"), "--out", str(out), "--model", "clasical"]) == 2
    assert "clasical: no such checkpoint file (or 'classical'" in capsys.readouterr().err


def test_serve_with_the_classical_model_prelabels(tmp_path):
    live = LiveServer(tmp_path / "data", "--model", "classical").start()
    try:
        with live.client(token=None) as anonymous:
            assert anonymous.get("/api/health").json()["model_version"] == MODEL_VERSION
        with live.client() as client:
            pid = client.post("/api/projects", json={"name": "classical"}).json()["id"]
            files = {f"field{i}.png": encode_image(generate("easy", 100 + i).image) for i in range(2)}
            images = client.post(f"/api/projects/{pid}/images",
                                 files=[("files", (n, data, "image/png")) for n, data in files.items()]).json()
            predicted = client.post(f"/api/images/{images[0]['id']}/predict", json={"threshold": 0.5}).json()
            assert predicted["model_version"] == MODEL_VERSION
            assert len(predicted["rows"]) >= 5
            assert all(r["score"] >= 0.5 and len(r["u"]) == 3 for r in predicted["rows"])
            # a pre-label job goes through the detector's own prepare() and batches
            job = client.post(f"/api/projects/{pid}/prelabel", json={"threshold": 0.5}).json()
            deadline = time.monotonic() + 60
            while (done := client.get(f"/api/jobs/{job['id']}").json())["status"] in ("queued", "running"):
                assert time.monotonic() < deadline, done
                time.sleep(0.05)
            assert (done["status"], done["errors"]) == ("done", 0), done
            prelabeled = client.get(f"/api/images/{images[1]['id']}/annotation").json()
            assert prelabeled["status"] == "prelabeled" and len(prelabeled["rows"]) >= 5
            # inspecting needs a network's intermediates: refused with the reason, nothing started
            for response in (client.get(f"/api/images/{images[0]['id']}/inspect.rrd"),
                             client.post(f"/api/images/{images[0]['id']}/viser")):
                assert response.status_code == 409, response.text
                assert "the classical detector has no network intermediates" in response.json()["detail"]
    finally:
        live.stop()
