"""Refinement is on by default where people get rows: `rowdetr predict` and the server's pre-labels.

On synthetic fields of low plants (whose visible rows are their planting lines) the refined rows lie
closer to the truth than the network's own; `--no-refine` gives the network's rows back.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from live_server import LiveServer

from rowdetr.cli import main
from rowdetr.data.labels import read_labels
from rowdetr.data.synthetic import generate, get_preset
from rowdetr.inference import encode_image
from rowdetr.metrics import EvalImage, EvalRow, crda

LOW_PLANTS = replace(get_preset("mixed"), name="low", plant_height_m=(0.0, 0.003))
SIZE = (960, 576)  # larger than the demo network's 320x192: refinement works in the photo's pixels
SEEDS = range(3_000_000, 3_000_008)


def write_fields(folder: Path) -> dict[str, list[np.ndarray]]:
    """Synthetic photos as PNG files, and their true rows by image name."""
    folder.mkdir(parents=True)
    truth = {}
    for seed in SEEDS:
        sample = generate(LOW_PLANTS, seed, SIZE)
        (folder / f"field{seed}.png").write_bytes(encode_image(sample.image))
        truth[f"field{seed}"] = sample.rows
    return truth


def predicted_crda(out: Path, truth: dict[str, list[np.ndarray]]) -> float:
    images = []
    for name, rows in truth.items():
        labels = read_labels(out / "labels" / f"{name}.json")
        images.append(EvalImage(img_id=name, width=labels.width, height=labels.height,
                                gt=[EvalRow(points=r) for r in rows],
                                pred=[EvalRow(points=r.points, score=r.score) for r in labels.rows]))
    return crda(images).crda


def test_rowdetr_predict_refines_by_default_and_refined_rows_score_higher(tmp_path):
    truth = write_fields(tmp_path / "images")
    assert main(["predict", str(tmp_path / "images"), "--out", str(tmp_path / "refined"), "--no-overlays"]) == 0
    assert main(["predict", str(tmp_path / "images"), "--out", str(tmp_path / "network"), "--no-overlays",
                 "--no-refine"]) == 0

    refined, network = predicted_crda(tmp_path / "refined", truth), predicted_crda(tmp_path / "network", truth)
    assert refined > network + 0.05, f"CRDA refined {refined:.3f} against the network's own {network:.3f}"


def test_videos_and_inspection_refuse_the_classical_detector_by_name(tmp_path, capsys):
    assert main(["predict", str(tmp_path), "--model", "classical", "--rerun", str(tmp_path / "x.rrd")]) == 2
    assert "--model classical: the classical detector has no network intermediates" in capsys.readouterr().err
    assert main(["inspect", "--viser", str(tmp_path), "--model", "classical"]) == 2
    assert "--model classical: the classical detector has no network intermediates" in capsys.readouterr().err


def test_the_server_refines_pre_labels_by_default_and_not_with_no_refine(tmp_path):
    png = encode_image(generate(LOW_PLANTS, 3_000_001, SIZE).image)
    answers = {}
    for flags in ((), ("--no-refine",)):
        live = LiveServer(tmp_path / f"data{len(flags)}", *flags).start()
        try:
            with live.client() as client:
                version = client.get("/api/health").json()["model_version"]
                pid = client.post("/api/projects", json={"name": "fields"}).json()["id"]
                images = client.post(f"/api/projects/{pid}/images", files=[("files", ("f.png", png, "image/png"))])
                iid = images.json()[0]["id"]
                rows = client.post(f"/api/images/{iid}/predict", json={"threshold": 0.5}).json()["rows"]
        finally:
            live.stop()
        answers[flags] = version, rows
    (refined_version, refined_rows), (plain_version, plain_rows) = answers[()], answers[("--no-refine",)]
    assert refined_version == plain_version + "+refine2"
    assert refined_rows, "the network found rows"
    assert [r for r in refined_rows if r["evidence"] is None] == []
    assert [r["evidence"] for r in plain_rows if r["evidence"] is not None] == []
    assert [r["u"] for r in refined_rows] != [r["u"] for r in plain_rows], "refined rows moved"


def test_a_huge_photo_keeps_at_most_a_1024_px_short_side_for_refinement_and_rows_in_its_own_pixels():
    from rowdetr.inference import Predictor
    from rowdetr.weights import default_checkpoint

    photo = np.ascontiguousarray(np.repeat(np.repeat(generate(LOW_PLANTS, 3_000_002, (600, 400)).image, 5, 0), 5, 1))
    predictor = Predictor.from_checkpoint(default_checkpoint(), refine=True)

    prepared = predictor.prepare(photo)  # 3000 x 2000
    assert (prepared.evidence.width, prepared.evidence.height) == (1536, 1024)
    prediction = predictor.predict(prepared)
    assert (prediction.width, prediction.height) == (3000, 2000)
    assert prediction.rows, "the network found rows"
    assert [r.evidence for r in prediction.rows if r.score >= 0.5 and r.evidence is None] == []
    far_right = max(float(r.polyline[:, 0].max()) for r in prediction.rows)
    assert far_right > 1600, "rows in the photo's pixels, not the evidence map's"
