"""Soil relief tiles: the crack network of dry clay and the shaded clods of tilled ground.

Both start from a tileable Voronoi partition of the tile (cells are the plates between cracks, or the
clods) and the distance of every texel to the nearest cell border. Cracks are dark, ragged lines along
the borders with plates of slightly different tone; clods are domes lit from one side, with dark
crevices between them. A tile is a zero-mean luminance change (unit std) for `1 + relief · tile`, laid
on the ground like the other textures (`textures.GroundTexture`), so perspective and mip-mapping
treat it like any other soil detail. Tiles are made once per process from fixed seeds, as the noise
banks are.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from rowdetr.data.synthetic.textures import fractal_noise, pyramid

RELIEF_KINDS = ("cracked", "cloddy")
_SIZE = 512
_COUNT = 4
_CELLS = {"cracked": 70, "cloddy": 260}  # per tile: plates of ~0.25 m, clods of ~0.12 m at 4 mm a texel


def _cells(rng: np.random.Generator, size: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Tileable Voronoi cells: the cell index of every texel (size, size) and each texel's distance to
    the nearest cell border, in texels. Seeds are repeated 3 × 3 so that the centre tile wraps."""
    seeds = rng.uniform(0, size, size=(count, 2))
    canvas = np.full((3 * size, 3 * size), 255, np.uint8)
    owner = np.zeros((3 * size, 3 * size), np.int32)
    for dy in range(3):
        for dx in range(3):
            pts = np.floor(seeds + [dx * size, dy * size]).astype(np.int64)
            canvas[pts[:, 1], pts[:, 0]] = 0
            owner[pts[:, 1], pts[:, 0]] = np.arange(count)
    _, labels = cv2.distanceTransformWithLabels(canvas, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    # Each seed texel has its own label; map labels back to the seed's cell.
    zero = canvas == 0
    label_cell = np.zeros(int(labels.max()) + 1, np.int32)
    label_cell[labels[zero]] = owner[zero]
    cell = label_cell[labels][size : 2 * size, size : 2 * size]
    border = np.ones((size, size), np.uint8)
    border[cell != np.roll(cell, -1, axis=1)] = 0
    border[cell != np.roll(cell, -1, axis=0)] = 0
    # Distances to the border, wrapped: computed on a 3 × 3 repeat, the centre kept.
    big = np.tile(border, (3, 3))
    dist = cv2.distanceTransform(big, cv2.DIST_L2, 5)[size : 2 * size, size : 2 * size]
    return cell, dist


def _cracked(rng: np.random.Generator, size: int) -> np.ndarray:
    cell, dist = _cells(rng, size, _CELLS["cracked"])
    wobble = fractal_noise(rng, size, 2.2)
    width = 1.2 + 0.9 * np.tanh(fractal_noise(rng, size, 2.5))  # texels: cracks widen and narrow
    crack = np.exp(-np.square(np.maximum(dist + 0.8 * wobble, 0.0) / np.maximum(width, 0.3)))
    plate = rng.normal(0.0, 0.15, size=int(cell.max()) + 1)[cell]  # each plate its own tone
    curl = np.exp(-dist / 5.0)  # plate edges curl up and catch light
    return (-3.0 * crack + plate + 0.4 * curl).astype(np.float32)


def _cloddy(rng: np.random.Generator, size: int) -> np.ndarray:
    cell, dist = _cells(rng, size, _CELLS["cloddy"])
    radius = np.float32(0.5 * size / math.sqrt(_CELLS["cloddy"]))
    # Round domes: a circular profile from the border in, smoothed (on a 3 × 3 repeat, to stay
    # tileable) so that the ridges of the distance field do not show as facets.
    dome = np.sqrt(1.0 - np.square(1.0 - np.clip(dist / radius, 0.0, 1.0)))
    sigma = 0.25 * float(radius)
    dome = cv2.GaussianBlur(np.tile(dome, (3, 3)), (0, 0), sigma)[size : 2 * size, size : 2 * size]
    height = dome * rng.uniform(0.6, 1.4, size=int(cell.max()) + 1)[cell] + 0.08 * fractal_noise(rng, size, 2.0)
    # Lit from one side of the tile (the tile's angle on the ground turns the light per image).
    gx = (np.roll(height, -1, axis=1) - np.roll(height, 1, axis=1)) * 0.5
    gy = (np.roll(height, -1, axis=0) - np.roll(height, 1, axis=0)) * 0.5
    shade = -(0.8 * gx + 0.6 * gy) * float(radius)
    crevice = np.exp(-dist / 1.5)
    tone = rng.normal(0.0, 0.25, size=int(cell.max()) + 1)[cell]
    return (shade - 1.5 * crevice + tone).astype(np.float32)


@functools.lru_cache(maxsize=4)
def _bank(kind: str) -> tuple[list[np.ndarray], ...]:
    rng = np.random.default_rng([_SIZE, _COUNT, RELIEF_KINDS.index(kind)])
    make = _cracked if kind == "cracked" else _cloddy
    tiles = []
    for _ in range(_COUNT):
        tile = make(rng, _SIZE)
        tile = (tile - tile.mean()) / max(float(tile.std()), 1e-6)
        tiles.append(pyramid(tile.astype(np.float32)))
    return tuple(tiles)


def relief_tile(kind: str, rng: np.random.Generator) -> list[np.ndarray]:
    """The mip levels of one of the fixed tiles of this kind, chosen by rng (shared: do not modify)."""
    if kind not in RELIEF_KINDS:
        raise ValueError(f"unknown soil relief {kind!r}; known: {', '.join(RELIEF_KINDS)}")
    bank = _bank(kind)
    return bank[int(rng.integers(len(bank)))]


__all__ = ["RELIEF_KINDS", "relief_tile"]
