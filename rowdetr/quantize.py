"""The exported network with int8 convolutions, for ONNX Runtime: `rowdetr quantize`, `--runtime onnx-int8`.

Static quantization (`onnxruntime.quantization.quantize_static`) in the QDQ format: each convolution's input
and weights pass through QuantizeLinear/DequantizeLinear pairs, which ONNX Runtime's CPU kernels fuse into
int8 convolutions. Only the convolutions, which do nearly all of the work, and the ReLU and max pooling after
them (`QUANTIZED_OPERATORS`), so that activations stay int8 from one convolution to the next rather than being
dequantized to be rectified; the encoder's and decoder's matrix products, sampling offsets and heads gain no
speed in int8 and lose accuracy. The decoder's value projections are convolutions too, but they stay fp32
(`sampled_convolutions`): deformable attention reads their maps between cells, where int8 steps move the rows.
Each SiLU between two int8 convolutions runs as ONNX Runtime's one-input QuickGelu (`fuse_silu`), so that its
int8 input is dequantized once rather than once for its Sigmoid and again for its Mul.
The activations' ranges are calibrated on synthetic `mixed` fields drawn from seeds no training, validation
or evaluation set uses (`CALIBRATION_SEED`), resized to the model's input as the predictor resizes a photo.
Weights are int8 per output channel with a 7-bit range (`reduce_range`): CPUs without VNNI multiply uint8 by
int8 in 16-bit sums that saturate on full-range weights, and one file should give the same rows on every CPU.

A quantized file keeps the exported file's metadata (model version, weights digest, config) and adds how it
was quantized (`QUANTIZATION_KEY`), so it runs without the checkpoint and a predictor tells it from fp32.
A checkpoint's quantized file is cached beside its fp32 export, named by that export and these settings.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import onnx
import onnxruntime
from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static

from rowdetr.inspect.viewer_assets import cache_root
from rowdetr.onnx_export import INPUT_NAME, QUANTIZATION_KEY, ExportedModel, cached_export, read_metadata

CALIBRATION_PRESET = "mixed"
#: apart from every other set: the README's training and validation sets lie below 3_000_000, the evaluation's from it
CALIBRATION_SEED = 4_000_000
DEFAULT_CALIBRATION = 64  # images: `rowdetr quantize`'s default, and what a cached int8 file is calibrated on
CALIBRATION_SIZE = (640, 384)  # the fields are drawn at the evaluation's size, then resized to the model's input
QUANTIZED_OPERATORS = ["Conv", "Relu", "MaxPool"]
SETTINGS = {"format": "QDQ", "operators": "+".join(QUANTIZED_OPERATORS), "activations": "uint8",
            "fp32": "convolutions sampled by grid_sample", "silu": "QuickGelu",
            "weights": "int8 per channel, 7-bit range",
            "calibration": f"min-max on synthetic {CALIBRATION_PRESET} fields from seed {CALIBRATION_SEED}"}


class QuantizeError(ValueError):
    """An argument `rowdetr quantize` cannot use: the message names it and says why."""

    def __init__(self, argument: str, reason: str):
        super().__init__(f"{argument}: {reason}")


def calibration_images(count: int, input_size: tuple[int, int]) -> Iterator[np.ndarray]:
    """`count` synthetic fields, (H, W, 3) RGB uint8 at `input_size` (width, height), as the predictor feeds them."""
    from rowdetr.data.synthetic import generate
    from rowdetr.inference import prepare_image

    for index in range(count):
        field = generate(CALIBRATION_PRESET, CALIBRATION_SEED + index, CALIBRATION_SIZE).image
        yield prepare_image(field, input_size).pixels


class SyntheticFields(CalibrationDataReader):
    """The calibration images one at a time, drawn as they are asked for (so none are held in memory)."""

    def __init__(self, count: int, input_size: tuple[int, int]):
        self.images = calibration_images(count, input_size)

    def get_next(self) -> dict[str, np.ndarray] | None:
        image = next(self.images, None)
        return None if image is None else {INPUT_NAME: image[None]}


def check_calibration(calibration: int) -> None:
    if calibration < 1:
        raise QuantizeError(f"--calibration {calibration}", "must be at least 1 image")


def is_quantized(exported: ExportedModel) -> bool:
    return exported.quantization is not None


def file_metadata(path: Path | str) -> ExportedModel:
    """What an ONNX file says about itself; ValueError if `rowdetr export-onnx` did not write it."""
    model = onnx.load(str(path), load_external_data=False)
    return read_metadata(path, {entry.key: entry.value for entry in model.metadata_props})


def sampled_convolutions(model: onnx.ModelProto) -> list[str]:
    """The names of the convolutions whose outputs, reshaped, GridSample reads: the value projections."""
    producers = {output: node for node in model.graph.node for output in node.output}
    names = []
    for node in model.graph.node:
        if node.op_type != "GridSample":
            continue
        source = producers.get(node.input[0])
        while source is not None and source.op_type in ("Reshape", "Transpose"):
            source = producers.get(source.input[0])
        if source is not None and source.op_type == "Conv":
            names.append(source.name)
    return names


def fuse_silu(model: onnx.ModelProto) -> int:
    """Replace each x * Sigmoid(x) with QuickGelu(x, alpha=1), ONNX Runtime's operator for it; return how many.

    ONNX Runtime gives every reader of a dequantized tensor a DequantizeLinear of its own, so a SiLU read from
    an int8 tensor dequantized it twice. The rows are the same to the bit.
    """
    readers: dict[str, list[onnx.NodeProto]] = {}
    for node in model.graph.node:
        for name in node.input:
            readers.setdefault(name, []).append(node)
    replaced: dict[str, onnx.NodeProto] = {}  # each fused Mul's output -> the QuickGelu in its place
    fused_sigmoids: set[str] = set()  # their Sigmoids' outputs
    for node in model.graph.node:
        users = readers.get(node.output[0], []) if node.op_type == "Sigmoid" else []
        if len(users) == 1 and users[0].op_type == "Mul" and set(users[0].input) == {node.input[0], node.output[0]}:
            output = users[0].output[0]
            replaced[output] = onnx.helper.make_node("QuickGelu", [node.input[0]], [output], name=f"{node.name}_silu",
                                                     domain="com.microsoft", alpha=1.0)
            fused_sigmoids.add(node.output[0])
    nodes = [replaced.get(node.output[0], node) for node in model.graph.node if node.output[0] not in fused_sigmoids]
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    if replaced and not any(opset.domain == "com.microsoft" for opset in model.opset_import):
        model.opset_import.append(onnx.helper.make_opsetid("com.microsoft", 1))
    return len(replaced)


@contextmanager
def quiet_root_log() -> Iterator[None]:
    """The quantizer advises, on the root log, to pre-process the graph: with BatchNorm folded at export and
    only convolutions quantized, there is nothing for that to fuse, and a user can do nothing about it."""
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        yield
    finally:
        root.setLevel(level)


def quantize_file(source: Path | str, out: Path | str, calibration: int = DEFAULT_CALIBRATION) -> ExportedModel:
    """Write the int8 version of the exported fp32 file `source` to `out` (renamed into place when complete)."""
    check_calibration(calibration)
    exported = file_metadata(source)
    if is_quantized(exported):
        raise QuantizeError(str(source), "is quantized already; quantize the fp32 export or the checkpoint")
    config = exported.config
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    quantization = json.dumps({**SETTINGS, "images": calibration}, sort_keys=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.") as scratch:
        written = Path(scratch) / "int8.onnx"
        fields = SyntheticFields(calibration, (config.input_width, config.input_height))
        fp32_convolutions = sampled_convolutions(onnx.load(str(source)))
        with quiet_root_log():
            quantize_static(str(source), str(written), fields, quant_format=QuantFormat.QDQ,
                            op_types_to_quantize=QUANTIZED_OPERATORS, nodes_to_exclude=fp32_convolutions,
                            per_channel=True, reduce_range=True, activation_type=QuantType.QUInt8,
                            weight_type=QuantType.QInt8, calibrate_method=CalibrationMethod.MinMax)
        model = onnx.load(str(written))
        fuse_silu(model)
        metadata = {entry.key: entry.value for entry in onnx.load(str(source), load_external_data=False)
                    .metadata_props}
        metadata[QUANTIZATION_KEY] = quantization
        del model.metadata_props[:]
        onnx.helper.set_model_props(model, metadata)
        staged = Path(scratch) / "final.onnx"
        onnx.save(model, str(staged))
        os.replace(staged, out)
    return ExportedModel(out, exported.model_version, exported.weights_sha256, config, quantization)


def quantize(source: Path | str, out: Path | str, calibration: int = DEFAULT_CALIBRATION) -> ExportedModel:
    """`rowdetr quantize ONNX_OR_CKPT OUT.onnx`: a checkpoint is exported first (into the cache folder)."""
    from rowdetr.onnx_predictor import is_onnx_file

    check_calibration(calibration)
    fp32 = Path(source) if is_onnx_file(source) else cached_export(source)
    return quantize_file(fp32, out, calibration)


def quantized_name(fp32: Path, calibration: int) -> str:
    """The cached int8 file's name: its fp32 export, the settings, the quantizer's code and ONNX Runtime's version."""
    parts = [fp32.name, json.dumps(SETTINGS, sort_keys=True), str(calibration), onnxruntime.__version__,
             hashlib.sha256(Path(__file__).read_bytes()).hexdigest()]
    return f"{fp32.stem}-int8-{hashlib.sha256(chr(10).join(parts).encode()).hexdigest()[:16]}.onnx"


def cached_quantized(checkpoint: Path | str, calibration: int = DEFAULT_CALIBRATION,
                     cache_dir: Path | None = None) -> Path:
    """The int8 file of `checkpoint`'s network, quantized into the cache folder on first use."""
    fp32 = cached_export(checkpoint, cache_dir)
    path = (cache_dir or cache_root() / "onnx") / quantized_name(fp32, calibration)
    if not path.is_file():
        quantize_file(fp32, path, calibration)
    return path


__all__ = ["CALIBRATION_PRESET", "CALIBRATION_SEED", "DEFAULT_CALIBRATION", "QuantizeError", "cached_quantized",
           "calibration_images", "file_metadata", "is_quantized", "quantize", "quantize_file"]
