"""Checkpoints check what they load; the predictor takes any image and returns rows in its pixels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from rowdetr.checkpoint import CheckpointError, load_checkpoint, read_checkpoint, save_checkpoint
from rowdetr.inference import ImageDecodeError, Predictor
from rowdetr.model import build_model, tiny_config


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    config = tiny_config()
    model = build_model(config)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    version = save_checkpoint(path, model, config, "tiny")
    return path, version, model


def test_round_trip_keeps_weights_config_and_version(checkpoint):
    path, version, model = checkpoint
    loaded = load_checkpoint(path)
    assert loaded.model_version == version
    assert version.startswith("tiny-")
    assert loaded.config == tiny_config()
    for name, value in model.state_dict().items():
        assert torch.equal(loaded.model.state_dict()[name], value)


def test_loading_refuses_edited_truncated_or_foreign_files(checkpoint, tmp_path):
    path, _, _ = checkpoint
    payload = read_checkpoint(path)

    edited = dict(payload, weights=dict(payload["weights"]))
    name = next(iter(edited["weights"]))
    edited["weights"][name] = edited["weights"][name] + 1
    torch.save(edited, tmp_path / "edited.pt")
    with pytest.raises(CheckpointError, match="sha256"):
        load_checkpoint(tmp_path / "edited.pt")

    torch.save(dict(payload, config=dict(payload["config"], colour="green")), tmp_path / "config.pt")
    with pytest.raises(CheckpointError, match="unknown key"):
        load_checkpoint(tmp_path / "config.pt")

    torch.save(dict(payload, config=dict(payload["config"], d_model=64)), tmp_path / "shape.pt")
    with pytest.raises(CheckpointError, match="do not fit the config"):
        load_checkpoint(tmp_path / "shape.pt")

    (tmp_path / "truncated.pt").write_bytes(path.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "truncated.pt")

    torch.save({"state_dict": {}}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a RowDetr checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")


def test_predictor_accepts_arrays_bytes_and_paths_of_any_size(checkpoint, tmp_path):
    path, version, _ = checkpoint
    predictor = Predictor.from_checkpoint(path)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (201, 333, 3), dtype=np.uint8)
    ok, png = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    (tmp_path / "odd.png").write_bytes(png.tobytes())
    results = [predictor.predict(x, threshold=0.0) for x in (image, png.tobytes(), tmp_path / "odd.png")]
    for result in results:
        assert (result.width, result.height) == (333, 201)
        assert result.model_version == version
        assert len(result.rows) >= 1
        for row in result.rows:
            assert row.coeffs.shape == (2, 3)
            assert np.all(row.polyline >= 0)
            assert np.all(row.polyline <= [332, 200])
    np.testing.assert_allclose(results[0].rows[0].coeffs, results[1].rows[0].coeffs, atol=1e-6)
    scores = [row.score for row in results[0].rows]
    assert scores == sorted(scores, reverse=True)  # best first, as the editor lists them
    assert [r.score for r in predictor.predict(image, threshold=0.5).rows] == [s for s in scores if s >= 0.5]
    assert predictor.predict(image, threshold=1.01).rows == []


def test_predictor_refuses_what_is_not_an_image(checkpoint):
    predictor = Predictor.from_checkpoint(checkpoint[0])
    with pytest.raises(ImageDecodeError):
        predictor.predict(b"GIF89a not really")


def test_batched_prediction_equals_one_by_one(checkpoint):
    predictor = Predictor.from_checkpoint(checkpoint[0])
    rng = np.random.default_rng(1)
    images = [rng.integers(0, 255, (96, 160, 3), dtype=np.uint8) for _ in range(3)]
    batched = predictor.predict_batch(images, threshold=0.0, batch_size=3)
    single = [predictor.predict(img, threshold=0.0) for img in images]
    for a, b in zip(batched, single, strict=True):
        assert [r.query for r in a.rows] == [r.query for r in b.rows]
        np.testing.assert_allclose(a.rows[0].coeffs, b.rows[0].coeffs, atol=1e-5)


def test_intermediates_on_request(checkpoint):
    predictor = Predictor.from_checkpoint(checkpoint[0])
    config = predictor.config
    image = np.zeros((96, 160, 3), dtype=np.uint8)
    assert predictor.predict(image).intermediates is None
    inter = predictor.predict(image, intermediates=True).intermediates
    M, heads = config.num_queries, config.decoder_heads
    assert inter.encoder_curves.shape == (M, 2, 3)
    assert len(inter.layer_curves) == config.decoder_layers
    assert inter.sampler_points.shape == (M, config.num_sample_points, 2)
    assert inter.attention_locations.shape[:3] == (M, heads, 3)
    assert inter.attention_locations.shape[-1] == 2
    np.testing.assert_allclose(inter.attention_weights.sum(axis=(2, 3)), 1.0, atol=1e-5)


def test_rows_map_back_to_the_original_pixel_centres():
    """Pixel centres sit at whole coordinates in both images: input x maps to (x + 1/2)·W/w − 1/2."""
    from rowdetr.inference import to_original_frame

    curves = np.zeros((1, 2, 3))
    curves[0, 0, -1], curves[0, 1, -1] = 10 / 320, 20 / 192  # a point at input pixel (10, 20)
    back = to_original_frame(curves, (320, 192), (4000, 2400))
    assert back[0, 0, -1] * 4000 == pytest.approx((10 + 0.5) * 4000 / 320 - 0.5)  # 130.75, not 125
    assert back[0, 1, -1] * 2400 == pytest.approx((20 + 0.5) * 2400 / 192 - 0.5)
    assert np.array_equal(to_original_frame(curves, (320, 192), (320, 192)), curves)  # same size: unchanged
