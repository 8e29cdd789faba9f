"""Plant evidence: how surely each pixel is a plant, from colour alone, with no training.

Rows are refined onto plants (`rowdetr.refine`) and found without a network (`rowdetr.classical`)
from the same evidence map. It is built from a vegetation index on chromatic coordinates (each
channel over the sum of the three), so shade and exposure change it little. Which index separates
plants from soil best differs between photos (excess green on dark soil, ExG − ExR where the soil
is reddish, CIVE under a colour cast), so each image gets the index whose Otsu split separates its
histogram best: Otsu's own criterion η, the between-class share of the variance.

The evidence is then gated by greenness relative to the image's own soil (a low percentile of ExG,
since soil covers most of a field photo), so a bare field, whose best split only divides soil from
soil, yields no evidence at all instead of a strong map of clods.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# Each index as weights on the chromatic (r, g, b); larger is greener.
INDEX_WEIGHTS: dict[str, tuple[float, float, float]] = {
    "exg": (-1.0, 2.0, -1.0),  # excess green, Woebbecke et al. 1995
    "exgr": (-2.4, 3.0, -1.0),  # ExG − ExR, ExR = 1.4 r − g (Meyer & Neto 2008)
    "cive": (-0.441, 0.811, -0.385),  # colour index of vegetation extraction, sign flipped
}
SOIL_PERCENTILE = 20.0  # ExG below which a field photo is surely soil (plants rarely cover 80 %)
GREEN_MARGIN = 0.03  # how much greener than that soil a pixel must be to count at all ...
GREEN_RAMP = 0.07  # ... and over how much more its evidence rises from 0 to 1
DARK_SUM = 40.0  # R+G+B below which chromatic coordinates are noise: such pixels count as soil
SELECTION_SIDE = 160  # the index is chosen on a copy this small: the histogram's shape needs no more
HISTOGRAM_BINS = 256


@dataclass(frozen=True)
class PlantEvidence:
    """Per-pixel plant evidence of one image, at the resolution it was computed on."""

    strength: np.ndarray  # (h, w) float32 in [0, 1]: 0 soil, 1 surely a plant
    index: str  # the vegetation index chosen for this image
    separability: float  # Otsu's η of that index on this image, in [0, 1]
    plant_fraction: float  # share of pixels with strength ≥ 0.5

    @property
    def height(self) -> int:
        return int(self.strength.shape[0])

    @property
    def width(self) -> int:
        return int(self.strength.shape[1])


def _chromatic_indices(rgb: np.ndarray, *weights: tuple[float, float, float]) -> list[np.ndarray]:
    """Σ weight·channel / Σ channels per pixel for each set of weights, float32; dark pixels count as grey."""
    mix = np.array([*weights, (1.0, 1.0, 1.0)], dtype=np.float32)
    planes = cv2.split(cv2.transform(rgb.astype(np.float32), mix))
    total = planes[-1]
    dark = total < DARK_SUM
    inverse = 1.0 / np.maximum(total, 1.0)
    indices = []
    for plane, w in zip(planes[:-1], weights, strict=True):
        index = plane * inverse
        index[dark] = sum(w) / 3.0
        indices.append(index)
    return indices


def otsu_separability(values: np.ndarray) -> tuple[float, float]:
    """(threshold, η) of Otsu's split of `values`: η is the between-class share of the variance.

    Taken on every other pixel of each other line: a histogram's shape needs no more.
    """
    flat = values[::2, ::2].ravel() if values.ndim == 2 else values.ravel()
    low, high = float(flat.min()), float(flat.max())
    if high - low < 1e-6:
        return low, 0.0
    counts, edges = np.histogram(flat, bins=HISTOGRAM_BINS, range=(low, high))
    centres = (edges[:-1] + edges[1:]) / 2
    p = counts / counts.sum()
    omega = np.cumsum(p)
    mu = np.cumsum(p * centres)
    mu_total = mu[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mu_total * omega - mu) ** 2 / (omega * (1.0 - omega))
    between = np.nan_to_num(between[:-1], nan=0.0, posinf=0.0)
    best = int(np.argmax(between))
    variance = float(np.sum(p * (centres - mu_total) ** 2))
    return float(edges[best + 1]), float(between[best] / variance) if variance > 0 else 0.0


def choose_index(rgb: np.ndarray) -> tuple[str, float]:
    """The index that separates this image's plants from its soil best, and its η."""
    scale = SELECTION_SIDE / max(rgb.shape[:2])
    small = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else rgb
    indices = _chromatic_indices(small, *INDEX_WEIGHTS.values())
    rated = {name: otsu_separability(values)[1] for name, values in zip(INDEX_WEIGHTS, indices, strict=True)}
    best = max(rated, key=rated.__getitem__)
    return best, rated[best]


def plant_evidence(rgb: np.ndarray, index: str | None = None) -> PlantEvidence:
    """The plant evidence of an RGB uint8 (H, W, 3) image; `index` forces one of INDEX_WEIGHTS."""
    if index is not None and index not in INDEX_WEIGHTS:
        raise ValueError(f"unknown vegetation index {index!r}; known: {', '.join(INDEX_WEIGHTS)}")
    name, separability = choose_index(rgb) if index is None else (index, float("nan"))
    values, greenness = _chromatic_indices(rgb, INDEX_WEIGHTS[name], INDEX_WEIGHTS["exg"])
    threshold, eta = otsu_separability(values)
    if index is not None:
        separability = eta
    sample = values[::2, ::2]
    below = sample[sample < threshold]
    above = sample[sample >= threshold]
    soil_level = float(below.mean()) if below.size else threshold
    plant_level = float(above.mean()) if above.size else threshold
    relative = (values - soil_level) * (1.0 / max(plant_level - soil_level, 1e-6))
    soil_green = float(np.percentile(greenness[::4, ::4], SOIL_PERCENTILE))
    gate = (greenness - (soil_green + GREEN_MARGIN)) * (1.0 / GREEN_RAMP)
    strength = np.clip(relative, 0.0, 1.0) * np.clip(gate, 0.0, 1.0)
    return PlantEvidence(strength=strength, index=name, separability=float(separability),
                         plant_fraction=float(np.mean(strength >= 0.5)))


__all__ = ["INDEX_WEIGHTS", "PlantEvidence", "choose_index", "otsu_separability", "plant_evidence"]
