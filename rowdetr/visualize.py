"""Drawing rows on images: overlays for `rowdetr predict`, the README gallery and reviews.

Rows are drawn as anti-aliased polylines with a dot at the camera end (λ = 0), so the
orientation the model learned is visible at a glance; predicted rows carry their score.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

Color = tuple[int, int, int]
GROUND_TRUTH_COLOR: Color = (255, 255, 255)
PREDICTION_COLOR: Color = (255, 40, 200)


def draw_rows(
    image_rgb: np.ndarray,
    rows: Sequence[np.ndarray],
    color: Color = PREDICTION_COLOR,
    thickness: int = 2,
    scores: Sequence[float] | None = None,
) -> np.ndarray:
    """A copy of the RGB image with each (n, 2) pixel polyline drawn, camera end marked."""
    out = np.ascontiguousarray(image_rgb.copy())
    for index, row in enumerate(rows):
        points = np.round(np.asarray(row, dtype=np.float64) * 16).astype(np.int32)  # 4 fractional bits
        if len(points) < 2:
            continue
        cv2.polylines(out, [points], False, color, thickness, cv2.LINE_AA, shift=4)
        cv2.circle(out, tuple(int(v) for v in points[0]), 4 * 16, color, -1, cv2.LINE_AA, shift=4)
        if scores is not None:
            x, y = (int(v) for v in np.asarray(row[0]))
            cv2.putText(out, f"{scores[index]:.2f}", (x + 5, max(y - 6, 12)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                        color, 1, cv2.LINE_AA)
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
