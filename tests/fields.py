"""Fields drawn by hand for the refinement tests: round green plants centred on known lines over textured
brown soil, so where each row lies is known exactly (the generator's plants have height, which moves
their visible centre off the planting line)."""

from __future__ import annotations

import numpy as np

SOIL_RGB = (128, 96, 66)
PLANT_RGB = (70, 140, 50)


def soil(width: int, height: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    texture = rng.normal(0.0, 14.0, (height, width, 1))
    return np.clip(np.array(SOIL_RGB) + texture, 0, 255).astype(np.uint8)


def line(x_bottom: float, x_top: float, height: int) -> np.ndarray:
    """A straight row as pixel points from the image bottom to its top."""
    ys = np.linspace(height - 1, 0, 40)
    return np.stack([x_bottom + (x_top - x_bottom) * (height - 1 - ys) / (height - 1), ys], axis=1)


def plant_row(image: np.ndarray, row: np.ndarray, radius: float, step: float, gap: tuple[float, float] | None = None,
              seed: int = 1) -> None:
    """Round plants centred on the row every `step` px of arc; none between the `gap`'s arc fractions."""
    rng = np.random.default_rng(seed)
    lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(row, axis=0), axis=1))])
    yy, xx = np.mgrid[: image.shape[0], : image.shape[1]]
    for at in np.arange(step / 2, lengths[-1], step):
        if gap is not None and gap[0] <= at / lengths[-1] <= gap[1]:
            continue
        x = np.interp(at, lengths, row[:, 0])
        y = np.interp(at, lengths, row[:, 1])
        r = radius * rng.uniform(0.8, 1.2)
        image[(xx - x) ** 2 + (yy - y) ** 2 <= r**2] = PLANT_RGB
