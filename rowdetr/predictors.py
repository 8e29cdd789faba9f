"""Which row detector a tool runs: the shipped demo network, a checkpoint, or the classical baseline.

Both kinds answer `prepare`, `predict` and `predict_batch` alike and carry a `model_version`, so
`rowdetr predict` and `rowdetr serve` take either from one `--model` option. A network runs in torch or
in ONNX Runtime (`--runtime`, `RUNTIMES`). Importing this module is cheap (torch and the detectors load
on first use), so command lines may check `--model` and `--runtime` early.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rowdetr.classical import ClassicalDetector
    from rowdetr.inference import Predictor

    RowPredictor = Predictor | ClassicalDetector

CLASSICAL = "classical"  # the --model value that picks the training-free detector
TORCH, ONNX, ONNX_INT8 = "torch", "onnx", "onnx-int8"
RUNTIMES = (TORCH, ONNX, ONNX_INT8)  # what --runtime takes; onnx-int8 is the network quantized (`rowdetr.quantize`)


def runtime_refusal(model: str | Path | None, runtime: str) -> str | None:
    """Why `model` cannot run on `runtime`, or None if it can: a check a command line makes before loading."""
    if runtime not in RUNTIMES:
        return f"--runtime {runtime}: choose one of {', '.join(RUNTIMES)}"
    if model == CLASSICAL and runtime != TORCH:
        return f"--runtime {runtime}: the classical detector has no network to run in ONNX Runtime"
    if model is not None and runtime == TORCH and Path(model).suffix.lower() == ".onnx":
        return f"--model {model}: an exported ONNX network runs with --runtime {ONNX} (or {ONNX_INT8})"
    return None


def load_predictor(model: str | Path | None, refine: bool = False, field_prior: bool = False,
                   runtime: str = TORCH, threads: int | None = None, with_classical: bool = False) -> RowPredictor:
    """None: the shipped demo checkpoint; "classical": the training-free detector; else a checkpoint's path
    (or, with the ONNX runtimes, an ONNX file from `rowdetr export-onnx`, or for int8 from `rowdetr quantize`).

    Only that string picks the classical detector: a `Path` is always a file. `refine`, `with_classical` and
    `field_prior` are the network's post-processes (`rowdetr.refine`, `rowdetr.fusion`, `rowdetr.field_prior`);
    the classical detector finds its rows on the plant evidence already and takes none. `runtime` runs the
    network in torch or in ONNX Runtime, fp32 or int8 (the checkpoint's ONNX file exported, and quantized,
    into a cache folder on first use); `threads` is ONNX Runtime's intra-op thread count (torch's is the
    caller's `torch.set_num_threads`).
    """
    from rowdetr.checkpoint import CheckpointError
    from rowdetr.classical import ClassicalDetector
    from rowdetr.inference import Predictor
    from rowdetr.weights import default_checkpoint

    refusal = runtime_refusal(model, runtime)
    if refusal is not None:
        raise ValueError(refusal)
    if isinstance(model, str) and model == CLASSICAL:
        return ClassicalDetector()
    if model is not None and not Path(model).is_file():
        raise CheckpointError(model, f"no such checkpoint file (or {CLASSICAL!r} for the training-free detector)")
    path = default_checkpoint() if model is None else Path(model)
    if runtime in (ONNX, ONNX_INT8):
        from rowdetr.onnx_predictor import OnnxPredictor

        return OnnxPredictor.load(path, threads=threads, refine=refine, field_prior=field_prior,
                                  int8=runtime == ONNX_INT8, with_classical=with_classical)
    return Predictor.from_checkpoint(path, refine=refine, field_prior=field_prior, with_classical=with_classical)


def runtime_of(predictor: RowPredictor) -> str | None:
    """What runs the predictor's network (`RUNTIMES`), or None for the classical detector, which has none."""
    return getattr(predictor, "runtime", None)


def intermediates_refusal(predictor: RowPredictor) -> str | None:
    """Why this predictor cannot show network intermediates (which inspection needs), or None if it can."""
    from rowdetr.classical import NO_INTERMEDIATES, ClassicalDetector

    if isinstance(predictor, ClassicalDetector):
        return NO_INTERMEDIATES
    if runtime_of(predictor) in (ONNX, ONNX_INT8):
        from rowdetr.onnx_predictor import NO_ONNX_INTERMEDIATES

        return NO_ONNX_INTERMEDIATES
    return None


__all__ = ["CLASSICAL", "ONNX", "ONNX_INT8", "RUNTIMES", "TORCH", "intermediates_refusal", "load_predictor",
           "runtime_of", "runtime_refusal"]
