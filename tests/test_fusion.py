"""The network's rows merged with the classical detector's (`rowdetr.fusion`).

Fields are rendered by hand (tests/fields.py: round plants on rows that converge to a vanishing point,
so the truth is exact). The network's rows are handed over as curves, as the predictor would after
refinement, and the tests check what the merge keeps, moves and adds. The last tests run the demo
network with the merge switched on, through the predictor and the command line.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
from live_server import LiveServer

from rowdetr.cli import main as rowdetr
from rowdetr.data.synthetic import generate
from rowdetr.fusion import classical_selected
from rowdetr.geometry import RowCurve, fit_row
from rowdetr.inference import Predictor, encode_image
from rowdetr.vegetation import plant_evidence
from rowdetr.weights import default_checkpoint
from tests.fields import HEIGHT, SPACING, WIDTH, curve, render, row_points, soil


def merged(image: np.ndarray, curves: list[np.ndarray], scores: list[float] | None = None
           ) -> tuple[np.ndarray, np.ndarray, list[int]]:
    scores_array = np.array(scores or [0.9] * len(curves), dtype=np.float32)
    out_curves, out_scores, queries, _ = classical_selected(np.stack(curves), scores_array, list(range(len(curves))),
                                                            plant_evidence(image), (WIDTH, HEIGHT), {}, 0.5)
    return out_curves, out_scores, queries


def bottom_x(coeffs: np.ndarray) -> float:
    """Where the row crosses the lower half's middle (y = 0.75 H), in pixels."""
    return float(RowCurve(coeffs, WIDTH, HEIGHT).x_at_y(np.array([0.75 * HEIGHT]))[0, 0])


def truth_x(index: float) -> float:
    points = row_points(index)
    return float(np.interp(0.75 * HEIGHT, points[::-1, 1], points[::-1, 0]))


def shifted(index: float, dx: float) -> np.ndarray:
    points = row_points(index)
    return fit_row(points + [dx, 0.0], WIDTH, HEIGHT).coeffs


def test_a_row_beside_its_plants_takes_the_classical_row_on_them():
    image = render([0, 1, 2, 3, 4])
    off = 0.25 * SPACING * 0.5  # a quarter spacing at the bottom edge is about this in the lower half
    curves = [curve(0), curve(1), shifted(2, off), curve(3), curve(4)]
    out_curves, _, queries = merged(image, curves)
    assert queries == [0, 1, 2, 3, 4]  # nothing added: every planted row has its network row
    assert abs(bottom_x(curves[2]) - truth_x(2)) > 10
    assert abs(bottom_x(out_curves[2]) - truth_x(2)) < 3


def test_rows_that_start_ahead_of_the_camera_are_paired_where_their_plants_are():
    """The plants begin at 0.4 of the height (bare soil below): the network's row beside them, drawn to the
    bottom edge, takes the classical row's course on the plants, which also stops where the plants begin."""
    start = 0.4 * HEIGHT
    image = render([0, 1, 2, 3, 4], plants_until={index: start for index in range(5)})
    off = 0.3 * SPACING * 0.5
    curves = [curve(0), curve(1), shifted(2, off), curve(3), curve(4)]
    out_curves, _, queries = merged(image, curves)
    assert queries == [0, 1, 2, 3, 4]
    at = np.array([0.25 * HEIGHT])
    truth = float(np.interp(at[0], row_points(2)[::-1, 1], row_points(2)[::-1, 0]))
    assert abs(RowCurve(curves[2], WIDTH, HEIGHT).x_at_y(at)[0, 0] - truth) > 8
    assert abs(RowCurve(out_curves[2], WIDTH, HEIGHT).x_at_y(at)[0, 0] - truth) < 3
    lowest = RowCurve(out_curves[2], WIDTH, HEIGHT).sample_px(50)[:, 1].max()
    assert lowest < start + 0.1 * HEIGHT  # not drawn on over the bare soil


def test_rows_on_their_plants_stay_where_the_network_put_them():
    image = render([0, 1, 2, 3, 4])
    curves = [curve(i) for i in range(5)]
    out_curves, _, queries = merged(image, curves)
    assert queries == [0, 1, 2, 3, 4]
    for before, after in zip(curves, out_curves, strict=True):
        assert abs(bottom_x(after) - bottom_x(before)) < 2


def test_a_row_the_network_skipped_between_two_it_found_is_added_but_none_beyond_the_outermost():
    image = render([0, 1, 2, 3, 4])
    out_curves, out_scores, queries = merged(image, [curve(1), curve(3), curve(4)])  # 2 between them, 0 beyond
    assert queries[:3] == [0, 1, 2] and len(queries) == 4
    added = out_curves[queries[3]]
    assert abs(bottom_x(added) - truth_x(2)) < 3
    assert 0.5 <= float(out_scores[queries[3]]) <= 1.0  # the classical detector's own score


def test_bare_soil_leaves_the_rows_as_they_were():
    curves = [curve(1), curve(2), curve(3)]
    out_curves, _, queries = merged(soil(WIDTH, HEIGHT), curves)
    assert queries == [0, 1, 2]
    np.testing.assert_allclose(out_curves, np.stack(curves))


def test_predictor_with_classical_marks_its_version_and_keeps_the_rows_on_the_plants():
    image = render([0, 1, 2, 3, 4])
    predictor = Predictor.from_checkpoint(default_checkpoint(), with_classical=True)
    assert predictor.refine  # the merge reads the evidence refinement keeps
    prediction = predictor.predict(image)
    assert prediction.model_version.endswith("+refine2+classical2")
    found = sorted(bottom_x(row.coeffs) for row in prediction.rows)
    for index in (1, 2, 3):  # the central rows are there, on their plants
        assert min(abs(x - truth_x(index)) for x in found) < 4


def image_the_merge_changes() -> tuple[np.ndarray, list[float], list[float]]:
    """The first held-out style image on which the merge changes the rows, and each row's mean x without and with it."""
    refined = Predictor.from_checkpoint(default_checkpoint(), refine=True)
    fused = Predictor.from_checkpoint(default_checkpoint(), with_classical=True)
    for seed in range(3_000_000, 3_000_020):
        image = generate("heldout", seed).image
        plain_rows, fused_rows = (sorted(float(np.mean(r.polyline[:, 0])) for r in p.predict(image).rows)
                                  for p in (refined, fused))
        if len(plain_rows) != len(fused_rows) or not np.allclose(plain_rows, fused_rows, atol=1.0):
            return image, plain_rows, fused_rows
    raise AssertionError("the merge changed no rows on 20 held-out style images")


def test_rowdetr_predict_with_classical_writes_the_merged_rows(tmp_path):
    image, plain_rows, fused_rows = image_the_merge_changes()
    cv2.imwrite(str(tmp_path / "field.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    for flag in ("--with-classical", "--no-with-classical"):
        rowdetr(["predict", str(tmp_path / "field.png"), "--out", str(tmp_path / flag), flag, "--no-overlays"])

    def written(flag: str) -> list[float]:
        labels = json.loads((tmp_path / flag / "labels" / "field.json").read_text())["labels"]
        return sorted(float(np.mean(row["x"])) for row in labels)

    assert len(written("--with-classical")) == len(fused_rows)
    np.testing.assert_allclose(written("--with-classical"), fused_rows, atol=1.5)
    assert len(written("--no-with-classical")) == len(plain_rows)


def test_rowdetr_serve_with_classical_pre_labels_with_the_merged_rows(tmp_path):
    image, _, fused_rows = image_the_merge_changes()
    live = LiveServer(tmp_path / "data", "--with-classical").start()
    try:
        with live.client() as client:
            assert client.get("/api/health").json()["model_version"].endswith("+refine2+classical2")
            pid = client.post("/api/projects", json={"name": "fields"}).json()["id"]
            files = [("files", ("f.png", encode_image(image), "image/png"))]
            iid = client.post(f"/api/projects/{pid}/images", files=files).json()[0]["id"]
            rows = client.post(f"/api/images/{iid}/predict", json={"threshold": 0.5}).json()["rows"]
    finally:
        live.stop()
    np.testing.assert_allclose(sorted(float(np.mean(np.asarray(r["polyline"])[:, 0])) for r in rows), fused_rows,
                               atol=1.5)
