"""Drawing rows on images: overlays for `rowdetr predict`, the README gallery and reviews.

Rows are drawn as anti-aliased polylines (sub-pixel positions kept) with a dot at the camera end
(λ = 0), so the orientation the model learned is visible at a glance; predicted rows can carry
their score.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

Color = tuple[int, int, int]
GROUND_TRUTH: Color = (255, 255, 255)
_SHIFT = 4  # fractional bits for OpenCV's sub-pixel drawing
# Distinct, saturated colours that read on soil and on green plants.
PALETTE: tuple[Color, ...] = (
    (255, 40, 40),
    (40, 160, 255),
    (255, 220, 0),
    (255, 0, 200),
    (0, 240, 240),
    (255, 130, 0),
    (170, 90, 255),
    (255, 255, 255),
)


def draw_rows(
    image_rgb: np.ndarray,
    rows: Sequence[np.ndarray],
    color: Color | None = None,
    thickness: int = 2,
    endpoint_radius: int | None = None,
    scores: Sequence[float] | None = None,
) -> np.ndarray:
    """A copy of the RGB image with each (n, 2) pixel polyline drawn and its camera end marked.

    color: one RGB colour for every row, or None to give each row its own from PALETTE.
    """
    out = np.ascontiguousarray(image_rgb).copy()
    if out.ndim == 2:
        out = cv2.cvtColor(out, cv2.COLOR_GRAY2RGB)
    radius = endpoint_radius if endpoint_radius is not None else max(2, 2 * thickness)
    one = 1 << _SHIFT
    for i, row in enumerate(rows):
        points = np.asarray(row, dtype=np.float64).reshape(-1, 2)
        if len(points) == 0:
            continue
        c = color if color is not None else PALETTE[i % len(PALETTE)]
        fixed = np.round(points * one).astype(np.int32)
        if len(points) > 1:
            cv2.polylines(out, [fixed], False, c, thickness, cv2.LINE_AA, _SHIFT)
        cv2.circle(out, (int(fixed[0, 0]), int(fixed[0, 1])), radius * one, c, -1, cv2.LINE_AA, _SHIFT)
        if scores is not None:
            x, y = (int(v) for v in points[0])
            cv2.putText(out, f"{scores[i]:.2f}", (x + 5, max(y - 6, 12)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, c, 1,
                        cv2.LINE_AA)
    return out


def tile(images: Sequence[np.ndarray], columns: int) -> np.ndarray:
    """Images of one size in a grid, row-major; missing cells are black."""
    height, width = images[0].shape[:2]
    rows = -(-len(images) // columns)
    grid = np.zeros((rows * height, columns * width, 3), dtype=np.uint8)
    for i, image in enumerate(images):
        r, c = divmod(i, columns)
        grid[r * height : (r + 1) * height, c * width : (c + 1) * width] = image
    return grid
