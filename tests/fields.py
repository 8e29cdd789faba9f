"""Fields drawn by hand for the refinement tests: round green plants centred on known lines over textured
brown soil, so where each row lies is known exactly (the generator's plants have height, which moves
their visible centre off the planting line)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rowdetr.geometry import fit_row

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


# A converging field: rows equally spaced along every image row, meeting at a vanishing point above the image.

WIDTH, HEIGHT = 640, 384
VANISHING_Y = -200.0  # above the image, where every row of the field meets
CENTRE_X = 320.0
SPACING = 120.0  # between neighbouring rows on the image's bottom edge
Shape = Callable[[np.ndarray], np.ndarray]  # the field's bend: x offset of its rows at image rows y


def straight(ys: np.ndarray) -> np.ndarray:
    return np.zeros_like(ys)


def bent(ys: np.ndarray) -> np.ndarray:
    """The field curves to the right with distance: 50 px at the top edge."""
    return 50.0 * ((HEIGHT - 1 - ys) / (HEIGHT - 1)) ** 2


def row_points(index: float, shape: Shape = straight, y_range: tuple[float, float] = (0.0, HEIGHT - 1.0)
               ) -> np.ndarray:
    """Pixel points of the row at lattice `index` (0 at x = 80 on the bottom edge), bottom first.

    Every row's spacing to the next shrinks linearly towards the vanishing point; the bend moves all
    rows alike, so the field keeps its spacing law.
    """
    ys = np.linspace(y_range[1], y_range[0], 60)
    depth = (ys - VANISHING_Y) / (HEIGHT - 1 - VANISHING_Y)
    xs = CENTRE_X + shape(ys) + (80.0 + SPACING * index - CENTRE_X) * depth
    return np.stack([xs, ys], axis=1)


def render(planted: list[float], shape: Shape = straight, plants_until: dict[float, float] | None = None
           ) -> np.ndarray:
    """A field with plants on the rows at the `planted` indices; `plants_until` ends a row's plants at image row y."""
    image = soil(WIDTH, HEIGHT)
    for k, index in enumerate(planted):
        low = (plants_until or {}).get(index, HEIGHT - 1.0)
        plant_row(image, row_points(index, shape, (0.0, low)), radius=6, step=12, seed=k)
    return image


def curve(index: float, shape: Shape = straight, y_range: tuple[float, float] = (0.0, HEIGHT - 1.0)) -> np.ndarray:
    return fit_row(row_points(index, shape, y_range), WIDTH, HEIGHT).coeffs
