"""`rowdetr quantize` and `--runtime onnx-int8`: the demo network with int8 convolutions gives rows close to fp32.

The demo checkpoint is quantized with a small calibration set (as `rowdetr quantize` does from the command
line) and run on held-out fields; `--runtime onnx-int8` quantizes a checkpoint into the cache folder once;
`rowdetr predict` and `rowdetr serve` run the int8 file and say so; bad arguments are refused by name.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from live_server import LiveServer, run_cli
from onnx import numpy_helper

from rowdetr.checkpoint import CheckpointError
from rowdetr.cli import main as rowdetr_main
from rowdetr.data.labels import read_labels
from rowdetr.data.synthetic import generate
from rowdetr.inference import REFINE_VERSION, Prediction, Predictor, encode_image
from rowdetr.onnx_export import export_checkpoint, read_metadata
from rowdetr.predictors import load_predictor, runtime_of
from rowdetr.quantize import CALIBRATION_SEED, DEFAULT_CALIBRATION
from rowdetr.weights import default_checkpoint

HELD_OUT_SEED = 3_000_000  # scripts/evaluate_presets.py's held-out fields, apart from the calibration's
CALIBRATION = 16  # images: a small set, as a test can afford
LAMBDAS = np.linspace(0.0, 1.0, 51)
# How far int8 rows may lie from fp32's, in normalized image units (1 = the width or the height). Measured on
# the demo model over 20 held-out fields with 16 calibration images: median 0.0016 (1 px across 640), worst
# 0.008 (5 px). The bounds leave twice that, and the worst stays under the metrics' 20 px match distance
# (0.031 of 640), so an int8 row counts where its fp32 row counts.
WORST_ROW_GAP = 0.016
MEDIAN_ROW_GAP = 0.004
# Scores: a near-threshold row's score moved 0.15 at most in that measurement; the median under 0.001.
WORST_SCORE_GAP = 0.25
MEDIAN_SCORE_GAP = 0.01


def curve_gap(coeffs: np.ndarray, other: np.ndarray) -> float:
    """The largest normalized distance between two curves' points at the same λ, in u or in v."""
    return max(np.abs(np.polyval(coeffs[axis], LAMBDAS) - np.polyval(other[axis], LAMBDAS)).max() for axis in (0, 1))


def held_out_fields(count: int, first: int = HELD_OUT_SEED) -> list[np.ndarray]:
    return [generate("mixed", seed, (640, 384)).image for seed in range(first, first + count)]


@pytest.fixture(scope="module")
def demo_fp32(tmp_path_factory) -> Path:
    return export_checkpoint(default_checkpoint(), tmp_path_factory.mktemp("fp32") / "demo.onnx").path


@pytest.fixture(scope="module")
def demo_int8(tmp_path_factory, demo_fp32) -> Path:
    """The demo network quantized by the command line from its fp32 file."""
    out = tmp_path_factory.mktemp("int8") / "demo-int8.onnx"
    assert rowdetr_main(["quantize", str(demo_fp32), str(out), "--calibration", str(CALIBRATION)]) == 0
    return out


def test_the_file_is_qdq_int8_convolutions_with_per_channel_weights(demo_int8, demo_fp32):
    graph = onnx.load(demo_int8)
    onnx.checker.check_model(graph)
    operators = [node.op_type for node in graph.graph.node]
    assert "QuantizeLinear" in operators and "DequantizeLinear" in operators
    weights = {tensor.name: tensor for tensor in graph.graph.initializer}
    producers = {output: node for node in graph.graph.node for output in node.output}
    # the value projections, whose maps deformable attention samples between cells, stay fp32: one per decoder
    # layer and feature level, each read by a GridSample
    exported = read_metadata(demo_fp32, {entry.key: entry.value for entry in onnx.load(demo_fp32).metadata_props})
    sampled = [node for node in graph.graph.node if node.op_type == "Conv" and node.input[1] in weights]
    assert len(sampled) == exported.config.decoder_layers * exported.config.num_levels
    for conv in sampled:
        assert weights[conv.input[1]].data_type == onnx.TensorProto.FLOAT
        readers = [node for node in graph.graph.node if conv.output[0] in node.input]
        assert [node.op_type for node in readers] == ["Reshape"]
        assert any(node.op_type == "GridSample" and readers[0].output[0] in node.input for node in graph.graph.node)
    convolutions = [node for node in graph.graph.node if node.op_type == "Conv" and node not in sampled]
    for conv in convolutions:  # every other convolution reads int8 weights, one scale per output channel
        dequantize = producers[conv.input[1]]
        assert dequantize.op_type == "DequantizeLinear"
        quantized, scale = weights[dequantize.input[0]], numpy_helper.to_array(weights[dequantize.input[1]])
        assert quantized.data_type == onnx.TensorProto.INT8
        assert scale.shape == (quantized.dims[0],)
        assert producers[conv.input[0]].op_type == "DequantizeLinear"  # and a quantized input
    assert len(convolutions) >= 10
    # a convolution's ReLU is folded into its quantized output: no activation is dequantized only to be rectified
    # and quantized again for the next convolution
    assert not [node for node in graph.graph.node
                if node.op_type == "Relu" and producers[node.input[0]].op_type == "DequantizeLinear"]
    # each SiLU is one operator reading its dequantized input once, not a Sigmoid and a Mul that each read it
    readers = {name: [node for node in graph.graph.node if name in node.input] for name in producers}
    assert [node for node in graph.graph.node if node.op_type == "QuickGelu"]
    assert not [node for node in graph.graph.node if node.op_type == "Sigmoid" and any(
        reader.op_type == "Mul" and node.input[0] in reader.input for reader in readers[node.output[0]])]
    assert demo_int8.stat().st_size < 0.6 * demo_fp32.stat().st_size
    metadata = {entry.key: entry.value for entry in graph.metadata_props}
    fp32_metadata = {entry.key: entry.value for entry in onnx.load(demo_fp32).metadata_props}
    assert {key: metadata[key] for key in fp32_metadata} == fp32_metadata  # version, weights digest, config
    quantization = json.loads(metadata["rowdetr.quantization"])
    assert quantization["images"] == CALIBRATION and str(CALIBRATION_SEED) in quantization["calibration"]


def matched_gaps(expected: list[Prediction], actual: list[Prediction]) -> tuple[list[float], list[float]]:
    """For each fp32 row, the nearest int8 row of its image: their curves' gap and their scores' difference."""
    rows, scores = [], []
    for fp32, int8 in zip(expected, actual, strict=True):
        assert int8.rows, "int8 found no rows where fp32 did"
        for row in fp32.rows:
            gap, nearest = min(((curve_gap(row.coeffs, other.coeffs), other) for other in int8.rows),
                               key=lambda pair: pair[0])
            rows.append(gap)
            scores.append(abs(nearest.score - row.score))
    return rows, scores


def test_int8_rows_lie_close_to_the_fp32_rows_on_held_out_fields(demo_int8, demo_fp32):
    fp32 = load_predictor(demo_fp32, runtime="onnx", threads=2)
    int8 = load_predictor(demo_int8, runtime="onnx-int8", threads=2)
    assert runtime_of(int8) == "onnx-int8" and int8.model_version == f"{fp32.model_version}+int8"
    fields = held_out_fields(12)
    expected = fp32.predict_batch(fields, threshold=0.5)
    actual = int8.predict_batch(fields, threshold=0.3)  # a row just above fp32's threshold may fall just below
    assert sum(len(p.rows) for p in expected) >= 60
    row_gaps, score_gaps = matched_gaps(expected, actual)
    assert max(row_gaps) <= WORST_ROW_GAP and np.median(row_gaps) <= MEDIAN_ROW_GAP
    assert max(score_gaps) <= WORST_SCORE_GAP and np.median(score_gaps) <= MEDIAN_SCORE_GAP
    at_threshold = int8.predict_batch(fields, threshold=0.5)
    for fp32_prediction, int8_prediction in zip(expected, at_threshold, strict=True):
        assert abs(len(int8_prediction.rows) - len(fp32_prediction.rows)) <= 1


def test_onnx_int8_runtime_quantizes_a_checkpoint_once_into_the_cache(cache_dir):
    first = load_predictor(default_checkpoint(), runtime="onnx-int8", threads=2)
    quantized = sorted((cache_dir / "onnx").glob("*-int8-*.onnx"))
    assert len(quantized) == 1 and runtime_of(first) == "onnx-int8"
    metadata = {entry.key: entry.value for entry in onnx.load(quantized[0]).metadata_props}
    assert json.loads(metadata["rowdetr.quantization"])["images"] == DEFAULT_CALIBRATION
    written_at = quantized[0].stat().st_mtime_ns
    again = load_predictor(default_checkpoint(), runtime="onnx-int8", threads=1)
    assert sorted((cache_dir / "onnx").glob("*-int8-*.onnx")) == quantized and \
        quantized[0].stat().st_mtime_ns == written_at  # the cached file, not a second quantization
    field = held_out_fields(1, first=HELD_OUT_SEED + 50)[0]
    assert len(again.predict(field).rows) > 0
    with pytest.raises(ValueError, match="intermediates need --runtime torch"):
        again.predict(field, intermediates=True)


def test_bad_arguments_are_refused_by_name(demo_int8, demo_fp32, tmp_path, capsys):
    out = tmp_path / "out.onnx"
    refusals = [
        (["--calibration", "0"], str(demo_fp32), "--calibration 0: must be at least 1 image"),
        ([], str(demo_int8), f"{demo_int8}: is quantized already"),
        ([], str(tmp_path / "missing.pt"), "missing.pt: no such checkpoint or ONNX file"),
    ]
    for options, source, message in refusals:
        assert rowdetr_main(["quantize", source, str(out), *options]) == 2
        assert message in capsys.readouterr().err
    assert rowdetr_main(["quantize", str(demo_fp32), str(tmp_path / "out.pt")]) == 2
    assert "name the ONNX file *.onnx" in capsys.readouterr().err
    foreign = tmp_path / "foreign.onnx"  # an ONNX file of another exporter: no metadata of ours
    stripped = onnx.load(demo_fp32)
    del stripped.metadata_props[:]
    onnx.save(stripped, foreign)
    assert rowdetr_main(["quantize", str(foreign), str(out)]) == 2
    assert "not written by `rowdetr export-onnx`" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "out.pt").exists()
    assert not [path for path in tmp_path.iterdir() if path.name.startswith(".out.onnx")]  # no scratch left

    with pytest.raises(CheckpointError, match="is int8-quantized: run it with --runtime onnx-int8"):
        load_predictor(demo_int8, runtime="onnx")
    with pytest.raises(CheckpointError, match="is not quantized: make its int8 file with `rowdetr quantize`"):
        load_predictor(demo_fp32, runtime="onnx-int8")
    with pytest.raises(ValueError, match="runs with --runtime onnx"):
        load_predictor(demo_int8, runtime="torch")


def test_predict_command_runs_the_int8_file(demo_int8, tmp_path):
    image_dir = tmp_path / "images"
    image_dir.mkdir()
    fields = held_out_fields(2, first=HELD_OUT_SEED + 100)
    for index, field in enumerate(fields):
        (image_dir / f"field{index}.png").write_bytes(encode_image(field))
    done = run_cli("predict", str(image_dir), "--out", str(tmp_path / "out"), "--model", str(demo_int8),
                   "--runtime", "onnx-int8", "--threads", "2", "--no-overlays")
    assert done.returncode == 0, done.stderr
    assert "onnx-int8 runtime" in done.stdout
    expected = Predictor.from_checkpoint(default_checkpoint(), refine=True).predict_batch(fields)
    for index, prediction in enumerate(expected):
        rows = read_labels(tmp_path / "out" / "labels" / f"field{index}.json").rows
        assert abs(len(rows) - len(prediction.rows)) <= 1 and rows
        for row in prediction.rows:
            assert min(curve_gap(row.coeffs, written.coeffs) for written in rows) <= WORST_ROW_GAP

    refused = run_cli("predict", str(image_dir), "--out", str(tmp_path / "refused"), "--model", str(demo_int8),
                      "--runtime", "onnx")
    assert refused.returncode == 2
    assert "is int8-quantized: run it with --runtime onnx-int8" in refused.stderr
    assert not (tmp_path / "refused").exists()


def test_server_runs_the_int8_file_and_reports_its_runtime(demo_int8, tmp_path):
    live = LiveServer(tmp_path / "data", "--runtime", "onnx-int8", "--model", str(demo_int8), threads=2).start()
    try:
        with live.client(token=None) as anonymous:
            report = anonymous.get("/api/health").json()
        assert report["runtime"] == "onnx-int8"
        network_version = Predictor.from_checkpoint(default_checkpoint()).network_version
        assert report["model_version"] == f"{network_version}+int8+{REFINE_VERSION}"  # pre-labels say int8 made them
        field = held_out_fields(1, first=HELD_OUT_SEED + 150)[0]
        with live.client() as admin:
            pid = admin.post("/api/projects", json={"name": "p"}).json()["id"]
            upload = admin.post(f"/api/projects/{pid}/images",
                                files=[("files", ("a.png", encode_image(field), "image/png"))])
            rows = admin.post(f"/api/images/{upload.json()[0]['id']}/predict", json={}).json()["rows"]
        expected = Predictor.from_checkpoint(default_checkpoint(), refine=True).predict(field).rows
        assert rows and abs(len(rows) - len(expected)) <= 1
        for row in expected:
            assert min(curve_gap(row.coeffs, np.array([r["u"], r["v"]])) for r in rows) <= WORST_ROW_GAP
    finally:
        live.stop()
