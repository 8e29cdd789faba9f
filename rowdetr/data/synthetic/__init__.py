"""Procedural crop-row field images with exact ground truth.

A pinhole camera (height, pitch, roll, yaw, lateral offset) looks over a flat or gently tilted field
whose rows are parallel curves (straight, circular arcs, gentle sinusoids). The label of a row is its
planting line projected into the image, so it is exact, not drawn by hand. See `generate`,
`write_dataset` and the presets in `PRESETS`: `field` trains for real crop fields, `heldout` is for
evaluation only (its settings lie outside every training range).
"""

from rowdetr.data.synthetic.dataset import image_seed, write_dataset
from rowdetr.data.synthetic.generator import SyntheticSample, generate, sample_parameters
from rowdetr.data.synthetic.presets import PRESETS, SynthPreset, get_preset
from rowdetr.data.synthetic.scene import LookParams, SceneParams
from rowdetr.data.synthetic.truth import ground_truth_rows

__all__ = [
    "PRESETS",
    "LookParams",
    "SceneParams",
    "SynthPreset",
    "SyntheticSample",
    "generate",
    "get_preset",
    "ground_truth_rows",
    "image_seed",
    "sample_parameters",
    "write_dataset",
]
