"""`rowdetr predict`: folders and files in, reference-format JSON with scores and overlays out."""

from __future__ import annotations

import cv2
import pytest
import torch

from rowdetr.checkpoint import save_checkpoint
from rowdetr.cli import main
from rowdetr.data.labels import read_labels
from rowdetr.data.synthetic import write_dataset
from rowdetr.model import build_model, tiny_config


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    save_checkpoint(path, build_model(tiny_config()), tiny_config(), "tiny")
    return path


def test_predict_writes_labels_and_overlays_in_original_pixels(tiny_checkpoint, tmp_path):
    write_dataset("easy", 3, 0, (320, 192), tmp_path / "data", progress=False)
    out = tmp_path / "out"
    args = ["predict", str(tmp_path / "data" / "images"), "--out", str(out), "--model", str(tiny_checkpoint),
            "--threshold", "0"]
    assert main(args) == 0
    labels = sorted((out / "labels").glob("*.json"))
    assert len(labels) == 3
    first = read_labels(labels[0])
    assert (first.width, first.height) == (320, 192)
    assert first.rows
    assert [r for r in first.rows if r.score is None or r.coeffs.shape != (2, 3)] == []
    overlay = cv2.imread(str(out / "overlays" / f"{labels[0].stem}.jpg"))
    assert overlay.shape == (192, 320, 3)


def test_predict_names_a_missing_or_broken_image(tiny_checkpoint, tmp_path, capsys):
    assert main(["predict", str(tmp_path / "nope.jpg"), "--out", str(tmp_path), "--model", str(tiny_checkpoint)]) == 2
    assert "nope.jpg" in capsys.readouterr().err
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG truncated")
    assert main(["predict", str(broken), "--out", str(tmp_path / "o"), "--model", str(tiny_checkpoint)]) == 2
    assert "broken.png" in capsys.readouterr().err
