"""Rows from the network run by ONNX Runtime on the CPU: `--runtime onnx` (and `onnx-int8`, the network quantized by
`rowdetr.quantize`) of `rowdetr predict` and `rowdetr serve`.

Only the forward pass differs from the torch `Predictor`: decoding, resizing, duplicate removal, refinement and
the field prior are its own, so in fp32 the rows and scores are the torch predictor's to within float rounding
(README, "Faster inference"), under the same model version; int8 rows are close to them, not equal, and
their model version says int8. The graph
gives the last layer's curves and scores only; the network's intermediates (inspection, rerun recordings) need
the torch runtime.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from rowdetr.checkpoint import CheckpointError
from rowdetr.inference import ModelImage, Predictor
from rowdetr.model import RowDetrOutput
from rowdetr.onnx_export import INPUT_NAME, OUTPUT_NAMES, ExportedModel, cached_export, read_metadata
from rowdetr.predictors import ONNX, ONNX_INT8

INT8_VERSION = "int8"  # the model version's mark on rows of the quantized network
MAX_LANES = 8  # single-thread sessions a batch is split between, at most (each holds the network)
NO_ONNX_INTERMEDIATES = ("the ONNX runtime computes rows and scores only: the network's intermediates need "
                         "--runtime torch")


def is_onnx_file(path: Path | str) -> bool:
    """An exported network (`rowdetr export-onnx`) rather than a checkpoint, by its name."""
    return Path(path).suffix.lower() == ".onnx"


def session_options(threads: int | None) -> ort.SessionOptions:
    """One forward pass at a time on `threads` cores (None: ONNX Runtime's default, one per physical core)."""
    options = ort.SessionOptions()
    if threads is not None:
        options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1  # the graph is one chain of operators: nothing to run beside another
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    # Threads spin between the operators of a pass, so a small network's many short operators do not each wait
    # for a thread to wake, and stop when the pass ends: a pool still spinning after it would take the cores from
    # whatever runs next in this process (refinement, torch, the server's requests).
    options.add_session_config_entry("session.intra_op.allow_spinning", "1")
    options.add_session_config_entry("session.force_spinning_stop", "1")
    options.log_severity_level = 3  # errors only: its warnings name graph details a user cannot act on
    return options


def cpu_session(path: Path | str, threads: int | None) -> ort.InferenceSession:
    """An ONNX Runtime session of the file on the CPU execution provider, with `session_options(threads)`."""
    return ort.InferenceSession(str(path), session_options(threads), providers=["CPUExecutionProvider"])


class OnnxPredictor(Predictor):
    """A `Predictor` whose network is an ONNX Runtime session (CPU execution provider), fp32 or int8.

    One image runs on the session's threads. A batch is split between single-thread sessions of the same file,
    one per thread, which run their parts side by side (`lanes`): a small network's short operators keep two
    threads of one session waiting on each other more than they share work, so a batch goes faster as parts.
    Lanes are made as batches first need them, so a predictor that only ever sees single images holds none.
    """

    def __init__(self, session: ort.InferenceSession, exported: ExportedModel, refine: bool = False,
                 field_prior: bool = False, with_classical: bool = False):
        self.session = session
        self.exported = exported
        self._lanes: list[ort.InferenceSession] = []
        self._lane_pool: ThreadPoolExecutor | None = None
        self.runtime = ONNX if exported.quantization is None else ONNX_INT8
        self._set_postprocess(exported.config, exported.model_version, refine, field_prior, with_classical)
        self.device = torch.device("cpu")

    @classmethod
    def load(cls, path: Path | str, threads: int | None = None, refine: bool = False, field_prior: bool = False,
             int8: bool = False, with_classical: bool = False) -> OnnxPredictor:
        """An ONNX file from `rowdetr export-onnx` (or, with `int8`, from `rowdetr quantize`), or a checkpoint,
        whose ONNX file is exported (and quantized) into the cache folder on first use."""
        if is_onnx_file(path):
            onnx_path = Path(path)
        elif int8:
            from rowdetr.quantize import cached_quantized

            onnx_path = cached_quantized(path)
        else:
            onnx_path = cached_export(path)
        try:
            session = cpu_session(onnx_path, threads)
            exported = read_metadata(onnx_path, session.get_modelmeta().custom_metadata_map)
        except Exception as error:  # noqa: BLE001 - ONNX Runtime's load errors share no base class but Exception
            raise CheckpointError(onnx_path, f"not a network exported by `rowdetr export-onnx` ({error})") from error
        if int8 and exported.quantization is None:
            raise CheckpointError(onnx_path, f"is not quantized: make its int8 file with `rowdetr quantize`, or "
                                             f"run it with --runtime {ONNX}")
        if not int8 and exported.quantization is not None:
            raise CheckpointError(onnx_path, f"is int8-quantized: run it with --runtime {ONNX_INT8}")
        return cls(session, exported, refine=refine, field_prior=field_prior, with_classical=with_classical)

    @property
    def model_version(self) -> str:
        """As the torch predictor's, with int8 marked after the checkpoint's version: int8 rows are close to
        fp32's, not the same, so stored rows say which made them and the server's cached predictions of one
        are never served as the other's. The checkpoint's version (`network_version`) stays the registry's."""
        version = super().model_version
        if self.runtime == ONNX:
            return version
        return f"{self.network_version}+{INT8_VERSION}{version.removeprefix(self.network_version)}"

    @property
    def threads(self) -> int:
        """The session's intra-op thread count (0: ONNX Runtime chose it)."""
        return self.session.get_session_options().intra_op_num_threads

    @property
    def lanes(self) -> int:
        """How many single-thread sessions share a batch at most: one per thread of the session, up to
        `MAX_LANES` (each holds its own copy of the network); 1: batches run whole."""
        return min(self.threads or os.cpu_count() or 1, MAX_LANES)

    def _batch_lanes(self, count: int) -> tuple[ThreadPoolExecutor, list[ort.InferenceSession]]:
        """The pool the lanes run in and `count` lanes, made as a batch first needs them."""
        while len(self._lanes) < count:
            self._lanes.append(cpu_session(self.exported.path, 1))
        if self._lane_pool is None:
            self._lane_pool = ThreadPoolExecutor(self.lanes, thread_name_prefix="onnx-lane")
        return self._lane_pool, self._lanes[:count]

    def run_network(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The network alone on (B, H, W, 3) RGB uint8 images at its input size: curves (B, M, 2, k+1) and
        scores (B, M); a batch of two or more is split between the lanes."""
        if len(batch) < 2 or self.lanes < 2:
            curves, scores = self.session.run(list(OUTPUT_NAMES), {INPUT_NAME: batch})
            return curves, scores
        pool, lanes = self._batch_lanes(min(self.lanes, len(batch)))
        runs = [pool.submit(lane.run, list(OUTPUT_NAMES), {INPUT_NAME: part})
                for lane, part in zip(lanes, np.array_split(batch, len(lanes)), strict=True)]
        outputs = [run.result() for run in runs]
        return np.concatenate([curves for curves, _ in outputs]), np.concatenate([scores for _, scores in outputs])

    def _forward(self, images: list[ModelImage], intermediates: bool
                 ) -> tuple[torch.Tensor, torch.Tensor, RowDetrOutput | None]:
        if intermediates:
            raise ValueError(NO_ONNX_INTERMEDIATES)
        curves, scores = self.run_network(np.stack([image.pixels for image in images]))
        return torch.from_numpy(curves), torch.from_numpy(scores), None


__all__ = ["INT8_VERSION", "MAX_LANES", "NO_ONNX_INTERMEDIATES", "OnnxPredictor", "cpu_session", "is_onnx_file",
           "session_options"]
