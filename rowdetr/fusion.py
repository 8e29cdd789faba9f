"""The network's rows and the classical detector's, merged: each fills in what the other misses.

On a field unlike its training data the network finds most rows but may run beside the plants, or skip
a row between two it found; the classical detector (`rowdetr.classical`) reads rows straight off the
plant evidence, finds fewer, and invents some at the image's edges. The merge takes from each what the
photo's plant evidence backs:

1. the row spacing is the median gap between neighbouring network rows near the image bottom;
2. a network row with a classical row within `pair_share` of a spacing of it (the mean horizontal gap
   over the lower half of the image rows both reach, where rows are far apart) takes that row's course
   when more plant evidence lies along it; it keeps its own score and query;
3. a classical row farther than `fill_share` of a spacing from every network row, and lying between the
   outermost network rows, joins them: a row the network skipped inside the field it found. Beyond the
   outermost network rows the classical detector's extra rows are mostly edge ghosts, so none is taken.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from rowdetr.classical import ClassicalDetector, detect_rows
from rowdetr.geometry import RowGeometryError, fit_row
from rowdetr.inference import FUSION_VERSION, row_polyline
from rowdetr.vegetation import PlantEvidence

_SAMPLES = 40  # image rows, top to bottom, at which a row's x is read


@dataclass(frozen=True)
class FusionSettings:
    pair_share: float = 0.35  # of the row spacing: a classical row this close stands for the same row
    fill_share: float = 0.5  # of the row spacing: a classical row this far from every network row is another row
    evidence_samples: int = 100  # along a row, where its plant evidence is read


@dataclass(frozen=True)
class _Line:
    polyline: np.ndarray  # (n, 2) pixels of the original image, clipped to it
    xs: np.ndarray  # x at each of the `_SAMPLES` image rows, top to bottom, NaN where the row does not reach

    @classmethod
    def of(cls, polyline: np.ndarray, height: int) -> _Line:
        ys = np.linspace(0.0, height - 1.0, _SAMPLES)
        order = np.argsort(polyline[:, 1])
        xs = np.interp(ys, polyline[order, 1], polyline[order, 0], left=np.nan, right=np.nan)
        return cls(polyline=polyline, xs=xs)

    def gap(self, other: _Line) -> float:
        """Mean horizontal distance in pixels over the lower half of the image rows both reach (where rows are
        farthest apart: a row that starts ahead of the camera is compared where it is); infinite where they
        share too little."""
        both = np.flatnonzero(np.isfinite(self.xs) & np.isfinite(other.xs))
        lower = both[len(both) // 2:]
        return float(np.mean(np.abs(self.xs[lower] - other.xs[lower]))) if len(lower) >= 3 else np.inf

    @property
    def centre(self) -> float:
        """Mean x over the lower half of the image rows it reaches."""
        reached = np.flatnonzero(np.isfinite(self.xs))
        return float(np.mean(self.xs[reached[len(reached) // 2:]])) if len(reached) else np.nan


def evidence_along(evidence: PlantEvidence, polyline: np.ndarray, size: tuple[int, int], samples: int) -> float:
    """Mean plant evidence at `samples` points evenly spaced along a polyline in the original image's pixels."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(polyline, axis=0).T))])
    at = np.linspace(0.0, arc[-1], samples)
    scale = np.array([evidence.width / size[0], evidence.height / size[1]])
    x = (np.interp(at, arc, polyline[:, 0]) + 0.5) * scale[0] - 0.5
    y = (np.interp(at, arc, polyline[:, 1]) + 0.5) * scale[1] - 0.5
    return float(np.mean(evidence.sample(x.astype(np.float32)[None], y.astype(np.float32)[None])))


def classical_rows(evidence: PlantEvidence, size: tuple[int, int]) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """The classical detector's rows on the photo the evidence was read from: (coeffs, score, polyline)."""
    at_work_width = ClassicalDetector().prepare(evidence.pixels)  # sized as the detector works on a photo
    rows = detect_rows(replace(at_work_width, width=size[0], height=size[1]))
    return [(row.coeffs, row.score, row.polyline) for row in rows]


def _row_spacing(lines: list[_Line]) -> float | None:
    """Median gap between neighbouring rows near the image bottom (at 0.85 of its height)."""
    at = round(0.85 * (_SAMPLES - 1))
    bottom = np.sort([line.xs[at] for line in lines if np.isfinite(line.xs[at])])
    return float(np.median(np.diff(bottom))) if len(bottom) >= 2 else None


def _in_degree(coeffs: np.ndarray, polyline: np.ndarray, degree: int, size: tuple[int, int]) -> np.ndarray | None:
    if coeffs.shape[1] == degree + 1:
        return coeffs
    try:
        return fit_row(polyline, size[0], size[1], degree=degree).coeffs
    except RowGeometryError:
        return None


def classical_selected(curves: np.ndarray, scores: np.ndarray, queries: list[int], evidence: PlantEvidence,
                       size: tuple[int, int], row_evidence: dict[int, float], threshold: float,
                       settings: FusionSettings | None = None
                       ) -> tuple[np.ndarray, np.ndarray, list[int], dict[int, float]]:
    """A prediction's selected rows merged with the classical detector's, as the predictor hands rows on.

    `curves` (M, 2, k+1) and `scores` (M,) are per query, in the original image's normalized frame; only
    the selected rows scoring at least `threshold` take part, and only classical rows scoring that much.
    Returns the curves and scores with the rows taken from the classical detector appended (as queries
    M, M+1, ...), the queries kept (those rows last), and the evidence of the rows whose course changed.
    """
    settings = settings or FusionSettings()
    degree = curves.shape[2] - 1
    network = {q: polyline for q in queries if scores[q] >= threshold
               and (polyline := row_polyline(curves[q], *size)) is not None}
    network_lines = {q: _Line.of(polyline, size[1]) for q, polyline in network.items()}
    spacing = _row_spacing(list(network_lines.values()))
    if spacing is None or spacing <= 0:
        return curves, scores, queries, row_evidence
    found = [(coeffs, score, polyline, _Line.of(polyline, size[1]))
             for coeffs, score, polyline in classical_rows(evidence, size) if score >= threshold]
    along = lambda polyline: evidence_along(evidence, polyline, size, settings.evidence_samples)  # noqa: E731
    out_curves = np.asarray(curves, dtype=np.float64).copy()
    out_evidence = dict(row_evidence)
    taken: set[int] = set()
    for q, line in network_lines.items():
        gaps = [line.gap(other) for *_, other in found]
        if not gaps or min(gaps) >= settings.pair_share * spacing:
            continue
        best = int(np.argmin(gaps))
        coeffs, _, polyline, _ = found[best]
        own, theirs = along(network[q]), along(polyline)
        taken.add(best)  # it stands for this network row either way: it is not another row
        replacement = _in_degree(coeffs, polyline, degree, size) if theirs > own else None
        if replacement is not None:
            out_curves[q] = replacement
            out_evidence[q] = theirs
    centres = [c for line in network_lines.values() if np.isfinite(c := line.centre)]
    added_curves, added_scores = [], []
    for i, (coeffs, score, polyline, line) in enumerate(found):
        if i in taken or not centres or not min(centres) < line.centre < max(centres):
            continue
        if all(line.gap(other) > settings.fill_share * spacing for other in network_lines.values()):
            replacement = _in_degree(coeffs, polyline, degree, size)
            if replacement is not None:
                out_evidence[len(curves) + len(added_curves)] = along(polyline)
                added_curves.append(replacement)
                added_scores.append(score)
    if added_curves:
        out_curves = np.concatenate([out_curves, np.stack(added_curves)])
    out_scores = np.concatenate([scores, np.asarray(added_scores, dtype=scores.dtype)]).astype(scores.dtype)
    added = list(range(len(curves), len(curves) + len(added_curves)))
    return out_curves, out_scores, list(queries) + added, out_evidence


__all__ = ["FUSION_VERSION", "FusionSettings", "classical_rows", "classical_selected", "evidence_along"]
