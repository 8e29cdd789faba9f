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

The rule (index, soil and plant levels) is learnt from a small copy of the photo; the evidence is
then computed only where it is read (`PlantEvidence.sample`, a few thousand points along the rows
for refinement), or for the whole photo on first use of `strength`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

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
SELECTION_SIDE = 128  # the index is chosen on a copy this small: the histogram's shape needs no more
HISTOGRAM_BINS = 256


@dataclass(frozen=True)
class EvidenceRule:
    """How one photo's pixels map to plant evidence: its index and where its soil and plants lie on it."""

    index: str  # the vegetation index chosen for this photo
    separability: float  # Otsu's η of that index on this photo, in [0, 1]
    soil_level: float  # mean index of the pixels below Otsu's threshold ...
    plant_level: float  # ... and above it
    soil_green: float  # the photo's soil greenness (ExG percentile)

    def strength(self, rgb: np.ndarray) -> np.ndarray:
        """Evidence in [0, 1] (float32) of RGB pixels (..., 3): relative index level times the greenness gate."""
        values, greenness = _chromatic_indices(rgb, INDEX_WEIGHTS[self.index], INDEX_WEIGHTS["exg"])
        relative = (values - self.soil_level) * (1.0 / max(self.plant_level - self.soil_level, 1e-6))
        gate = (greenness - (self.soil_green + GREEN_MARGIN)) * (1.0 / GREEN_RAMP)
        return np.clip(relative, 0.0, 1.0) * np.clip(gate, 0.0, 1.0)


class PlantEvidence:
    """A photo's plant evidence, read where it is needed; `strength` is the whole map."""

    def __init__(self, pixels: np.ndarray, rule: EvidenceRule):
        self.pixels = pixels  # (h, w, 3) RGB uint8, the resolution evidence is read at
        self.rule = rule

    @property
    def height(self) -> int:
        return int(self.pixels.shape[0])

    @property
    def width(self) -> int:
        return int(self.pixels.shape[1])

    @cached_property
    def strength(self) -> np.ndarray:
        """(h, w) float32 in [0, 1]: 0 soil, 1 surely a plant."""
        return self.rule.strength(self.pixels)

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Evidence at pixel positions (float32 arrays of one shape, 2-D); 0 outside the photo."""
        if "strength" in self.__dict__:  # the map is there already: read it
            return cv2.remap(self.strength, x, y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                             borderValue=0.0)
        rgb = cv2.remap(self.pixels, x, y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=(0, 0, 0))
        return self.rule.strength(rgb)  # black (outside) is dark: soil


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
    """(threshold, η) of Otsu's split of `values`: η is the between-class share of the variance."""
    flat = values.ravel()
    low, high = float(flat.min()), float(flat.max())
    if high - low < 1e-6:
        return low, 0.0
    width = (high - low) / HISTOGRAM_BINS
    bins = np.minimum(((flat - low) * (1.0 / width)).astype(np.intp), HISTOGRAM_BINS - 1)
    counts = np.bincount(bins, minlength=HISTOGRAM_BINS)  # np.histogram's bins, a fraction of its cost
    edges = low + width * np.arange(HISTOGRAM_BINS + 1)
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


def evidence_rule(rgb: np.ndarray, index: str | None = None) -> EvidenceRule:
    """The rule of an RGB uint8 (H, W, 3) photo, learnt on a copy `SELECTION_SIDE` px long.

    `index` forces one of INDEX_WEIGHTS; otherwise the one whose Otsu split separates best.
    """
    if index is not None and index not in INDEX_WEIGHTS:
        raise ValueError(f"unknown vegetation index {index!r}; known: {', '.join(INDEX_WEIGHTS)}")
    scale = SELECTION_SIDE / max(rgb.shape[:2])
    small = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else rgb
    names = list(INDEX_WEIGHTS) if index is None else [index]
    *candidates, greenness = _chromatic_indices(small, *(INDEX_WEIGHTS[n] for n in names), INDEX_WEIGHTS["exg"])
    splits = [otsu_separability(values) for values in candidates]
    best = max(range(len(names)), key=lambda i: splits[i][1])
    values, (threshold, separability) = candidates[best], splits[best]
    below, above = values[values < threshold], values[values >= threshold]
    return EvidenceRule(index=names[best], separability=float(separability),
                        soil_level=float(below.mean()) if below.size else threshold,
                        plant_level=float(above.mean()) if above.size else threshold,
                        soil_green=float(np.percentile(greenness, SOIL_PERCENTILE)))


def plant_evidence(rgb: np.ndarray, index: str | None = None) -> PlantEvidence:
    """The plant evidence of an RGB uint8 (H, W, 3) photo; `index` forces one of INDEX_WEIGHTS."""
    return PlantEvidence(np.ascontiguousarray(rgb), evidence_rule(rgb, index))


__all__ = ["INDEX_WEIGHTS", "EvidenceRule", "PlantEvidence", "evidence_rule", "otsu_separability",
           "plant_evidence"]
