"""The network exported to ONNX and run by ONNX Runtime gives the torch predictor's rows and scores.

On the shipped demo checkpoint (exported with `rowdetr export-onnx`) and on a random model of the `fast`
preset's layout (exported into the cache folder on first use), with refinement on and off, at batch 1 and 3;
`rowdetr predict` and `rowdetr serve` take `--runtime`, and /api/health says which runtime runs.
"""

from __future__ import annotations

import numpy as np
import onnx
import pytest
import torch
from live_server import LiveServer, run_cli

from rowdetr.checkpoint import CheckpointError, save_checkpoint
from rowdetr.cli import main as rowdetr_main
from rowdetr.data.labels import read_labels
from rowdetr.data.synthetic import generate
from rowdetr.inference import Prediction, Predictor, encode_image
from rowdetr.model import build_model, fast_config
from rowdetr.onnx_export import OPSET
from rowdetr.onnx_predictor import OnnxPredictor
from rowdetr.predictors import load_predictor, runtime_of
from rowdetr.weights import default_checkpoint

# README, "Faster inference": what ONNX Runtime may differ from torch by. Curves: the network's coefficients,
# and the points of a row's curve (refinement fits coefficients that trade against each other, so the points
# are what stays put), in normalized units (1e-4 of the image's width or height). Scores: probabilities.
CURVE_TOLERANCE = 1e-4
SCORE_TOLERANCE = 1e-4
LAMBDAS = np.linspace(0.0, 1.0, 51)


def curve_gap(coeffs: np.ndarray, other: np.ndarray) -> float:
    """The largest normalized distance between two curves' points at the same λ, in u or in v."""
    return max(np.abs(np.polyval(coeffs[axis], LAMBDAS) - np.polyval(other[axis], LAMBDAS)).max() for axis in (0, 1))


@pytest.fixture(scope="module")
def demo_onnx(tmp_path_factory):
    """The demo checkpoint exported by the command line."""
    out = tmp_path_factory.mktemp("export") / "demo.onnx"
    assert rowdetr_main(["export-onnx", str(default_checkpoint()), str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def fast_checkpoint(tmp_path_factory):
    """A random network of the `fast` preset's layout (ResNet-18, slim encoder and decoder) at 320x192.

    Its BatchNorm statistics come from one batch and every weight is perturbed, the zero-initialized heads
    too, so every part of the graph (curve deltas included) changes the output.
    """
    torch.manual_seed(0)
    config = fast_config(input_width=320, input_height=192)
    model = build_model(config)
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.momentum = None  # the statistics of the one batch below
    model.train()
    with torch.no_grad():
        model(torch.randn(4, 3, 192, 320))
        for parameter in model.parameters():
            parameter.add_(torch.randn_like(parameter) * 0.02)
    path = tmp_path_factory.mktemp("fast") / "fast.pt"
    save_checkpoint(path, model, config, "fast-random")
    return path


def field_images(count: int, first_seed: int = 5000) -> list[np.ndarray]:
    return [generate("mixed", seed, (640, 384)).image for seed in range(first_seed, first_seed + count)]


def assert_same_predictions(expected: list[Prediction], actual: list[Prediction]) -> None:
    """The same rows from the same queries, coefficients and scores within the documented tolerance."""
    assert len(expected) == len(actual)
    for torch_prediction, onnx_prediction in zip(expected, actual, strict=True):
        assert isinstance(onnx_prediction, Prediction)
        assert (onnx_prediction.width, onnx_prediction.height) == (torch_prediction.width, torch_prediction.height)
        assert onnx_prediction.model_version == torch_prediction.model_version
        # The same queries; two whose scores tie within the tolerance may come in either order.
        assert sorted(row.query for row in onnx_prediction.rows) == sorted(row.query for row in torch_prediction.rows)
        by_query = {row.query: row for row in onnx_prediction.rows}
        for torch_row in torch_prediction.rows:
            onnx_row = by_query[torch_row.query]
            assert curve_gap(onnx_row.coeffs, torch_row.coeffs) <= CURVE_TOLERANCE
            assert abs(onnx_row.score - torch_row.score) <= SCORE_TOLERANCE
            assert (onnx_row.evidence is None) == (torch_row.evidence is None)
            if torch_row.evidence is not None:
                assert abs(onnx_row.evidence - torch_row.evidence) <= 1e-3


def test_export_is_standard_operators_with_a_dynamic_batch(demo_onnx):
    graph = onnx.load(demo_onnx)
    onnx.checker.check_model(graph)
    assert {o.domain for o in graph.opset_import} <= {"", "ai.onnx"}  # no custom operator set
    assert max(o.version for o in graph.opset_import if o.domain in ("", "ai.onnx")) == OPSET >= 16
    operators = {node.op_type for node in graph.graph.node}
    assert {node.domain for node in graph.graph.node} <= {"", "ai.onnx"}
    assert "GridSample" in operators  # deformable attention and the PolySampler
    (images,) = graph.graph.input
    batch, height, width, channels = images.type.tensor_type.shape.dim
    assert batch.dim_param and not batch.HasField("dim_value")  # any batch size
    assert (width.dim_value, height.dim_value, channels.dim_value) == (320, 192, 3)
    assert images.type.tensor_type.elem_type == onnx.TensorProto.UINT8
    metadata = {entry.key: entry.value for entry in graph.metadata_props}
    assert metadata["rowdetr.model_version"] == Predictor.from_checkpoint(default_checkpoint()).model_version


@pytest.mark.parametrize("refine", [False, True])
def test_demo_model_in_onnx_runtime_gives_the_torch_rows(demo_onnx, refine):
    torch.set_num_threads(2)
    reference = Predictor.from_checkpoint(default_checkpoint(), refine=refine)
    exported = load_predictor(demo_onnx, refine=refine, runtime="onnx", threads=2)
    assert isinstance(exported, OnnxPredictor) and runtime_of(exported) == "onnx"
    assert exported.threads == 2
    images = field_images(6)
    expected = reference.predict_batch(images, threshold=0.05)
    actual = exported.predict_batch(images, threshold=0.05)
    assert sum(len(p.rows) for p in expected) >= 30  # the demo model finds rows in these fields
    assert_same_predictions(expected, actual)


def test_random_fast_model_is_exported_on_first_use_and_matches_torch(fast_checkpoint, cache_dir):
    torch.set_num_threads(2)
    exported = load_predictor(fast_checkpoint, runtime="onnx", threads=2)
    cached = sorted((cache_dir / "onnx").glob("*.onnx"))
    assert len(cached) == 1  # exported once, into the cache folder
    written_at = cached[0].stat().st_mtime_ns

    reference = Predictor.from_checkpoint(fast_checkpoint)
    images = [reference.prepare(image) for image in field_images(3, first_seed=7000)]
    with torch.inference_mode():
        torch_curves, torch_scores, _ = reference._forward(images, intermediates=False)
    onnx_curves, onnx_scores, _ = exported._forward(images, intermediates=False)
    assert torch_curves.abs().max() > 0.1 and torch_scores.std() > 1e-4  # a network whose outputs vary
    assert (onnx_curves - torch_curves).abs().max() <= CURVE_TOLERANCE  # every query, before post-processing
    assert (onnx_scores - torch_scores).abs().max() <= SCORE_TOLERANCE
    # Every candidate (threshold 0): the same queries survive duplicate removal and clipping.
    assert_same_predictions(reference.predict_batch(images, threshold=0.0), exported.predict_batch(images, 0.0))

    again = load_predictor(fast_checkpoint, runtime="onnx", threads=1)
    assert sorted((cache_dir / "onnx").glob("*.onnx")) == cached  # the cached file is used, not a new one
    assert cached[0].stat().st_mtime_ns == written_at
    assert again.model_version == reference.model_version


def test_batch_of_three_gives_each_image_its_batch_of_one_result(demo_onnx):
    """A batch is split between one single-thread session per thread (2 and 1 images here), in order."""
    exported = load_predictor(demo_onnx, runtime="onnx", threads=2)
    assert exported.lanes == 2
    images = field_images(3, first_seed=6000)
    alone = [exported.predict(image, threshold=0.05) for image in images]
    together = exported.predict_batch(images, threshold=0.05, batch_size=3)
    assert all(len(p.rows) > 0 for p in alone)
    assert_same_predictions(alone, together)
    whole = load_predictor(demo_onnx, runtime="onnx", threads=1)  # one thread: the batch runs as one
    assert whole.lanes == 1
    assert_same_predictions(alone, whole.predict_batch(images, threshold=0.05, batch_size=3))


def test_runtimes_that_cannot_run_are_refused_by_name(demo_onnx, tmp_path):
    for runtime in ("onnx", "onnx-int8"):
        with pytest.raises(ValueError, match="classical detector has no network"):
            load_predictor("classical", runtime=runtime)
    with pytest.raises(ValueError, match="runs with --runtime onnx"):
        load_predictor(demo_onnx, runtime="torch")
    foreign = tmp_path / "foreign.onnx"
    foreign.write_bytes(b"not a graph")
    with pytest.raises(CheckpointError, match="not a network exported by `rowdetr export-onnx`"):
        load_predictor(foreign, runtime="onnx")
    exported = load_predictor(demo_onnx, runtime="onnx")
    with pytest.raises(ValueError, match="intermediates need --runtime torch"):
        exported.predict(field_images(1)[0], intermediates=True)


def test_predict_command_runs_the_onnx_file_and_writes_the_torch_rows(demo_onnx, tmp_path):
    image_dir = tmp_path / "images"
    image_dir.mkdir()
    for index, image in enumerate(field_images(2, first_seed=8000)):
        (image_dir / f"field{index}.png").write_bytes(encode_image(image))
    outputs = {}
    for runtime, model in (("torch", str(default_checkpoint())), ("onnx", str(demo_onnx))):
        done = run_cli("predict", str(image_dir), "--out", str(tmp_path / runtime), "--model", model,
                       "--runtime", runtime, "--threads", "2", "--no-overlays")
        assert done.returncode == 0, done.stderr
        assert f"{runtime} runtime" in done.stdout
        outputs[runtime] = {path.name: read_labels(path) for path in (tmp_path / runtime / "labels").glob("*.json")}
    assert outputs["onnx"].keys() == outputs["torch"].keys() == {"field0.json", "field1.json"}
    for name, torch_labels in outputs["torch"].items():
        onnx_rows = outputs["onnx"][name].rows
        assert len(onnx_rows) == len(torch_labels.rows) > 0
        for onnx_row, torch_row in zip(onnx_rows, torch_labels.rows, strict=True):
            assert curve_gap(onnx_row.coeffs, torch_row.coeffs) <= CURVE_TOLERANCE
            assert abs(onnx_row.score - torch_row.score) <= SCORE_TOLERANCE

    refused = run_cli("predict", str(image_dir), "--out", str(tmp_path / "int8"), "--runtime", "onnx-int8",
                      "--model", "classical")
    assert refused.returncode == 2
    assert "--runtime onnx-int8: the classical detector has no network" in refused.stderr
    assert not (tmp_path / "int8").exists()


def test_export_command_refuses_a_name_that_is_not_onnx(tmp_path, capsys):
    assert rowdetr_main(["export-onnx", str(default_checkpoint()), str(tmp_path / "demo.pt")]) == 2
    assert "name the ONNX file *.onnx" in capsys.readouterr().err
    assert not (tmp_path / "demo.pt").exists()


def health(live: LiveServer) -> dict:
    with live.client(token=None) as anonymous:
        return anonymous.get("/api/health").json()


def test_server_reports_its_runtime_and_predicts_with_it(demo_onnx, tmp_path, server):
    assert health(server)["runtime"] == "torch"  # the default
    live = LiveServer(tmp_path / "data", "--runtime", "onnx", "--model", str(demo_onnx), threads=2).start()
    try:
        report = health(live)
        assert report["runtime"] == "onnx"
        assert report["model_version"] == health(server)["model_version"]
        image = field_images(1, first_seed=9000)[0]
        with live.client() as admin:
            pid = admin.post("/api/projects", json={"name": "p"}).json()["id"]
            upload = admin.post(f"/api/projects/{pid}/images",
                                files=[("files", ("a.png", encode_image(image), "image/png"))])
            rows = admin.post(f"/api/images/{upload.json()[0]['id']}/predict", json={}).json()["rows"]
        expected = Predictor.from_checkpoint(default_checkpoint(), refine=True).predict(image, threshold=0.5).rows
        assert len(rows) == len(expected) > 0
        for row, torch_row in zip(sorted(rows, key=lambda r: -r["score"]), expected, strict=True):
            assert curve_gap(np.array([row["u"], row["v"]]), torch_row.coeffs) <= CURVE_TOLERANCE
            assert abs(row["score"] - torch_row.score) <= SCORE_TOLERANCE
    finally:
        live.stop()


def test_serve_refuses_a_runtime_its_model_cannot_run_before_starting(tmp_path):
    done = run_cli("serve", "--data", str(tmp_path / "data"), "--runtime", "onnx-int8", "--model", "classical")
    assert done.returncode == 2
    assert "--runtime onnx-int8: the classical detector has no network" in done.stderr
    assert not (tmp_path / "data").exists()
