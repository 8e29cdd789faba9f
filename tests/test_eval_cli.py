"""`rowdetr eval` on folders of reference-format files: the table, the JSON, and clear errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rowdetr.cli import main
from rowdetr.data.labels import ImageLabels, RowLabel, write_labels

W, H = 640, 384


def row(x: float, score: float | None = None) -> RowLabel:
    ys = np.linspace(380, 80, 11)
    return RowLabel(points=np.column_stack([np.full(11, x), ys]), score=score)


def write_set(folder: Path, rows_per_image: dict[str, list[RowLabel]], size=(W, H)) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for img_id, rows in rows_per_image.items():
        write_labels(folder / f"{img_id}.json", ImageLabels(img_id, size[0], size[1], rows))
    return folder


@pytest.fixture
def folders(tmp_path: Path) -> tuple[Path, Path]:
    gt = write_set(tmp_path / "gt", {"a": [row(100), row(250), row(400)], "b": [row(200), row(450)]})
    pred = write_set(
        tmp_path / "pred",
        {"a": [row(100, 0.9), row(250, 0.8), row(400, 0.7)], "b": [row(200, 0.9), row(600, 0.2)]},
    )
    return gt, pred


def test_eval_prints_every_metric_and_writes_json(folders, tmp_path, capsys):
    gt, pred = folders
    out = tmp_path / "metrics.json"
    assert main(["eval", "--gt", str(gt), "--pred", str(pred), "--json", str(out)]) == 0
    table = capsys.readouterr().out
    for name in ("tusimple ", "tusimple_rowdetr", "lpd ", "lpd_rowdetr", "mpd", "crda"):
        assert name in table
    metrics = json.loads(out.read_text())
    assert metrics["images"] == 2
    # b: 450 is missed and 600 is extra: 4 TP, 1 FP, 1 FN over the two images.
    assert metrics["tusimple_rowdetr"]["tp"] == 4
    assert metrics["tusimple_rowdetr"]["fp"] == 1
    assert metrics["tusimple_rowdetr"]["fn"] == 1


def test_threshold_drops_low_scoring_predictions(folders, tmp_path):
    gt, pred = folders
    out = tmp_path / "m.json"
    main(["eval", "--gt", str(gt), "--pred", str(pred), "--json", str(out), "--threshold", "0.5"])
    assert json.loads(out.read_text())["tusimple_rowdetr"]["fp"] == 0


def test_console_script_runs(folders):
    gt, pred = folders
    done = subprocess.run(
        [sys.executable, "-m", "rowdetr.cli", "eval", "--gt", str(gt), "--pred", str(pred)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "crda" in done.stdout


def run_error(args: list[str], capsys) -> str:
    assert main(args) == 2
    return capsys.readouterr().err


def test_invalid_json_names_file_and_line(folders, capsys):
    gt, pred = folders
    (pred / "a.json").write_text('{"img_id": "a",\n "width": 640,\n "height": 384,\n "labels": [,]}')
    err = run_error(["eval", "--gt", str(gt), "--pred", str(pred)], capsys)
    assert f"{pred / 'a.json'}:4" in err
    assert "invalid JSON" in err


@pytest.mark.parametrize(
    ("document", "reason"),
    [
        ({"img_id": "a", "width": 640, "height": 384, "labels": [{"x": [1, 2], "y": [1]}]}, "has 2 values"),
        ({"img_id": "a", "width": 640, "labels": []}, "missing key 'height'"),
        ({"img_id": "a", "width": -5, "height": 384, "labels": []}, "'width' must be a positive integer"),
        ({"img_id": "a", "width": 640, "height": 384, "labels": [{"x": ["1"], "y": [1]}]}, "list of numbers"),
    ],
)
def test_malformed_files_are_named(folders, capsys, document, reason):
    gt, pred = folders
    (pred / "a.json").write_text(json.dumps(document))
    err = run_error(["eval", "--gt", str(gt), "--pred", str(pred)], capsys)
    assert str(pred / "a.json") in err
    assert reason in err


def test_inconsistent_folders_are_errors_naming_the_file(folders, tmp_path, capsys):
    gt, pred = folders
    write_set(pred, {"c": [row(100)]})
    err = run_error(["eval", "--gt", str(gt), "--pred", str(pred)], capsys)
    assert str(pred / "c.json") in err
    assert "no ground truth" in err
    (pred / "c.json").unlink()

    write_set(pred, {"a": [row(100)]}, size=(1280, 720))
    err = run_error(["eval", "--gt", str(gt), "--pred", str(pred)], capsys)
    assert str(pred / "a.json") in err
    assert "1280x720 differs" in err

    (pred / "a.json").unlink()
    err = run_error(["eval", "--gt", str(gt), "--pred", str(pred)], capsys)
    assert str(gt / "a.json") in err
    assert "no prediction file" in err
    assert main(["eval", "--gt", str(gt), "--pred", str(pred), "--allow-missing"]) == 0


def test_a_ground_truth_row_that_cannot_be_fitted_is_named(folders, capsys):
    gt, pred = folders
    doc = {"img_id": "b", "width": 640, "height": 384, "labels": [{"x": [5, 5, 5], "y": [9, 9, 9]}]}
    (gt / "b.json").write_text(json.dumps(doc))
    err = run_error(["eval", "--gt", str(gt), "--pred", str(pred)], capsys)
    assert str(gt / "b.json") in err
    assert "labels[0]" in err
    assert "distinct points" in err
