"""Which row detector a tool runs: the shipped demo network, a checkpoint, or the classical baseline.

Both kinds answer `prepare`, `predict` and `predict_batch` alike and carry a `model_version`, so
`rowdetr predict` and `rowdetr serve` take either from one `--model` option. Importing this module
is cheap (torch and the detectors load on first use), so command lines may check `--model` early.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rowdetr.classical import ClassicalDetector
    from rowdetr.inference import Predictor

    RowPredictor = Predictor | ClassicalDetector

CLASSICAL = "classical"  # the --model value that picks the training-free detector


def load_predictor(model: str | Path | None, refine: bool = False, field_prior: bool = False) -> RowPredictor:
    """None: the shipped demo checkpoint; "classical": the training-free detector; else a checkpoint's path.

    Only that string picks the classical detector: a `Path` is always a checkpoint file. `refine` and
    `field_prior` are the network's post-processes (`rowdetr.refine`, `rowdetr.field_prior`); the
    classical detector finds its rows on the plant evidence already and takes neither.
    """
    from rowdetr.checkpoint import CheckpointError
    from rowdetr.classical import ClassicalDetector
    from rowdetr.inference import Predictor
    from rowdetr.weights import default_checkpoint

    if model is None:
        return Predictor.from_checkpoint(default_checkpoint(), refine=refine, field_prior=field_prior)
    if isinstance(model, str) and model == CLASSICAL:
        return ClassicalDetector()
    if not Path(model).is_file():
        raise CheckpointError(model, f"no such checkpoint file (or {CLASSICAL!r} for the training-free detector)")
    return Predictor.from_checkpoint(model, refine=refine, field_prior=field_prior)


def intermediates_refusal(predictor: RowPredictor) -> str | None:
    """Why this predictor cannot show network intermediates (which inspection needs), or None if it can."""
    from rowdetr.classical import NO_INTERMEDIATES, ClassicalDetector

    return NO_INTERMEDIATES if isinstance(predictor, ClassicalDetector) else None


__all__ = ["CLASSICAL", "intermediates_refusal", "load_predictor"]
