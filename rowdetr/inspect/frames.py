"""What both viewers show, independent of either: one image with its prediction and intermediates.

Conventions shared by the rerun recording and the viser view, so that they read the same:

- Query q (0..M-1) is the decoder query initialised from the encoder's rank-q proposal, so one id
  links a proposal, its curve in every decoder layer, its PolySampler points and its attention points.
  Each query keeps one colour everywhere (`query_color`), as in the paper's figures.
- Everything is drawn in the original image's pixels: the model's normalized (u, v) times (W, H).
- An attention point's size is proportional to its attention weight (`ATTENTION_RADIUS`).
"""

from __future__ import annotations

import colorsys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from rowdetr.inference import Intermediates, Prediction
from rowdetr.visualize import PALETTE

CURVE_SAMPLES = 24  # points per drawn curve: a degree-2 curve is smooth at this many
LEVEL_STRIDES = (8, 16, 32)
# An attention point's radius in pixels is weight * ATTENTION_RADIUS * image width: a head that puts
# all its weight (1.0, summed over levels and points) on one point gets a disc of radius 3 % of the
# image width; the uniform weight of 1/18 (3 levels x 6 points) gives ~1 px at 640 px.
ATTENTION_RADIUS = 0.03
VIDEO_SUFFIXES = frozenset({".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg"})


class QuerySelectionError(ValueError):
    """A query list that does not name queries of this model (the server answers 422)."""


@dataclass(frozen=True)
class InspectFrame:
    """One image as the viewers take it. `prediction` must carry intermediates."""

    name: str
    image: np.ndarray  # (H, W, 3) RGB uint8, the original image
    prediction: Prediction
    ground_truth: Sequence[np.ndarray] = field(default_factory=tuple)  # (n, 2) pixel polylines

    def __post_init__(self) -> None:
        if self.prediction.intermediates is None:
            raise ValueError(f"{self.name}: the prediction has no intermediates (predict(..., intermediates=True))")

    @property
    def inter(self) -> Intermediates:
        assert self.prediction.intermediates is not None
        return self.prediction.intermediates

    @property
    def width(self) -> int:
        return self.prediction.width

    @property
    def height(self) -> int:
        return self.prediction.height

    @property
    def num_queries(self) -> int:
        return int(self.inter.encoder_scores.shape[0])

    @property
    def num_layers(self) -> int:
        return len(self.inter.layer_curves)

    def scale(self) -> np.ndarray:
        """(2,) normalized (u, v) -> pixels."""
        return np.array([self.width, self.height], dtype=np.float32)


# ------------------------------------------------------------------------------------------------
# Colours


def query_color(q: int) -> tuple[int, int, int]:
    """The colour of query q: the overlay palette first, then golden-ratio hues (distinct neighbours)."""
    if q < len(PALETTE) - 1:  # PALETTE's last colour is white, kept for the ground truth
        return PALETTE[q]
    hue = (0.13 + q * 0.618033988749895) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.85, 1.0)
    return int(r * 255), int(g * 255), int(b * 255)


def query_colors(queries: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 colours of the given query ids."""
    return np.array([query_color(int(q)) for q in queries], dtype=np.uint8).reshape(-1, 3)


# ------------------------------------------------------------------------------------------------
# Geometry


def curve_points(curves: np.ndarray, samples: int = CURVE_SAMPLES) -> np.ndarray:
    """Curves (..., 2, k+1), highest power first -> (..., samples, 2) points at equidistant λ in [0, 1]."""
    k1 = curves.shape[-1]
    lam = np.linspace(0.0, 1.0, samples, dtype=np.float32)
    powers = lam[:, None] ** np.arange(k1 - 1, -1, -1, dtype=np.float32)  # (samples, k+1)
    return np.einsum("...ck,sk->...sc", curves.astype(np.float32), powers)


def parse_queries(text: str | None, num_queries: int) -> np.ndarray | None:
    """"3,17,42" -> array([3, 17, 42]); None or "" -> None (every query).

    Raises QuerySelectionError for anything that is not a list of query ids in [0, num_queries).
    """
    if text is None or not text.strip():
        return None
    try:
        ids = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise QuerySelectionError(f"queries must be comma-separated integers, got {text!r}") from None
    bad = [q for q in ids if not 0 <= q < num_queries]
    if bad:
        raise QuerySelectionError(f"queries {bad} are not in 0..{num_queries - 1} (this model has "
                                  f"{num_queries} queries)")
    if not ids:
        raise QuerySelectionError(f"queries must name at least one query, got {text!r}")
    return np.array(sorted(set(ids)), dtype=np.int64)


# ------------------------------------------------------------------------------------------------
# Sources: images and video frames


@dataclass(frozen=True)
class SourceImage:
    name: str
    image: np.ndarray  # (H, W, 3) RGB uint8


def is_video(path: Path) -> bool:
    return path.suffix.lower() in VIDEO_SUFFIXES


def video_frames(path: Path, every: int = 1) -> Iterator[SourceImage]:
    """Every `every`-th frame of a video file (OpenCV), named `<stem>_f<index>`; frame 0 first."""
    if every < 1:
        raise ValueError(f"every must be at least 1, got {every}")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise ValueError(f"{path}: OpenCV cannot open this video")
    try:
        index = 0
        while True:
            if index % every == 0:
                ok, frame = capture.read()
                if not ok:
                    break
                yield SourceImage(f"{path.stem}_f{index:06d}", cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
            elif not capture.grab():  # skip without decoding into an array
                break
            index += 1
    finally:
        capture.release()
