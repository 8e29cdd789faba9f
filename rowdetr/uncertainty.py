"""How unsure the model is about an image: the measure the uncertainty-first labeling queue sorts by.

The uncertainty of an image is a count of rows the model may be wrong about, two kinds added up:

- ambiguous rows: candidate rows whose score lies within `AMBIGUOUS_BAND` of the threshold, where a
  small change of the weights turns a row on or off;
- flip disagreements: the rows (scoring at least the threshold) found on the image but not on its
  mirror image, or on the mirror but not on the image. A crop row stays a crop row when the photo is
  mirrored, so a model that is sure of its rows finds the same ones in both; each row of one pass is
  matched to at most one row of the other within `MATCH_FRACTION` of the image width.

Both kinds count rows, so the sum reads as "rows a person will most likely have to fix". It costs one
extra forward pass (the mirror image) besides the prediction the editor needs anyway.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

AMBIGUOUS_BAND = 0.2  # a score this close to the threshold (either side) is a coin toss
MATCH_FRACTION = 0.03  # two rows closer than this share of the image width, on average, are one row
SAMPLES = 16  # points each row is resampled to before two rows are compared


@dataclass(frozen=True)
class ScoredRow:
    score: float
    polyline: np.ndarray  # (n, 2) image pixels


def ambiguous_rows(rows: Sequence[ScoredRow], threshold: float) -> int:
    return sum(abs(row.score - threshold) <= AMBIGUOUS_BAND for row in rows)


def mirrored(rows: Sequence[ScoredRow], width: float) -> list[ScoredRow]:
    """Rows predicted on the horizontally flipped image, drawn back in the image's own frame."""
    return [ScoredRow(row.score, np.column_stack([width - row.polyline[:, 0], row.polyline[:, 1]])) for row in rows]


def _resampled(polyline: np.ndarray) -> np.ndarray:
    """`SAMPLES` points evenly spaced along the polyline by arc length."""
    steps = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    if arc[-1] == 0:
        return np.repeat(polyline[:1], SAMPLES, axis=0)
    targets = np.linspace(0.0, arc[-1], SAMPLES)
    return np.column_stack([np.interp(targets, arc, polyline[:, 0]), np.interp(targets, arc, polyline[:, 1])])


def row_distance(a: np.ndarray, b: np.ndarray) -> float:
    """The mean distance from each point of one row to the nearest point of the other, both ways (pixels)."""
    pa, pb = _resampled(a), _resampled(b)
    gaps = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)
    return float((gaps.min(axis=1).mean() + gaps.min(axis=0).mean()) / 2)


def flip_disagreements(rows: Sequence[ScoredRow], flipped_back: Sequence[ScoredRow], threshold: float,
                       width: float) -> int:
    """The confident rows of either pass that have no partner in the other (`flipped_back`: already mirrored)."""
    ours = [row.polyline for row in rows if row.score >= threshold and len(row.polyline) >= 2]
    theirs = [row.polyline for row in flipped_back if row.score >= threshold and len(row.polyline) >= 2]
    tolerance = MATCH_FRACTION * width
    pairs = sorted((row_distance(a, b), i, j) for i, a in enumerate(ours) for j, b in enumerate(theirs))
    used_ours, used_theirs = set(), set()
    for distance, i, j in pairs:  # closest pairs first: each row is matched at most once
        if distance > tolerance:
            break
        if i not in used_ours and j not in used_theirs:
            used_ours.add(i)
            used_theirs.add(j)
    return len(ours) + len(theirs) - 2 * len(used_ours)


def uncertainty(rows: Sequence[ScoredRow], flipped: Sequence[ScoredRow], threshold: float, width: float) -> float:
    """The image's uncertainty: `rows` are its candidate rows (every score the model gave), `flipped` the
    prediction on the mirror image as the model drew it (in the mirror's frame)."""
    return float(ambiguous_rows(rows, threshold)
                 + flip_disagreements(rows, mirrored(flipped, width), threshold, width))
