"""Tileable textures laid on the ground plane with perspective, mip-mapped so that they do not alias.

A texture is a square tile repeated over the ground with a given size per texel (metres). Every image
pixel knows which ground point it sees (the inverse ground homography), so sampling a tile at that
point with `cv2.remap` lays the texture with exact perspective for the cost of one remap. Far away one
pixel covers many texels; sampling the sharp tile there would alias into glitter, so each pixel reads
the pyramid level whose texel matches its footprint on the ground (blending the two nearest levels).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np


def fractal_noise(rng: np.random.Generator, size: int, beta: float) -> np.ndarray:
    """A tileable (size, size) float32 noise with power spectrum ∝ 1/f^beta, zero mean, unit std.

    Built in the Fourier domain, so it wraps around seamlessly: beta ≈ 1.5–2 looks like clumpy soil,
    larger is smoother (moisture patches, weed patches).
    """
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f = np.hypot(fx, fy)
    f[0, 0] = np.inf
    amp = f ** (-beta / 2.0)
    spectrum = amp * (rng.standard_normal(f.shape) + 1j * rng.standard_normal(f.shape))
    img = np.fft.irfft2(spectrum, s=(size, size))
    img -= img.mean()
    img /= max(float(img.std()), 1e-12)
    return img.astype(np.float32)


_MAX_LEVEL = 6
_CHUNK_BYTES = 96 * 1024


def row_chunks(r0: int, r1: int, width: int) -> list[slice]:
    """Slices of image rows [r0, r1) small enough that a float32 array of them stays under ~100 KB.

    Per-pixel work done on whole images makes many megabyte-sized temporaries, and the allocator
    hands each one fresh pages from the kernel (page faults cost as much as the arithmetic). Under
    that size, temporaries are recycled from the heap and stay in cache.
    """
    step = max(1, _CHUNK_BYTES // (4 * max(1, width)))
    return [slice(a, min(a + step, r1)) for a in range(r0, r1, step)]


def pyramid(tile: np.ndarray) -> list[np.ndarray]:
    """Mip levels of a tile, each half the previous by 2×2 averaging (which keeps them tileable)."""
    levels = [tile]
    while levels[-1].shape[0] > 4:
        levels.append(cv2.resize(levels[-1], None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
    return levels


@functools.lru_cache(maxsize=16)
def _noise_bank(size: int, betas: tuple[float, ...], weights: tuple[float, ...], count: int) -> tuple:
    rng = np.random.default_rng([size, count, *(round(b * 1000) for b in betas)])
    tiles = []
    for _ in range(count):
        tile = sum(w * fractal_noise(rng, size, b) for b, w in zip(betas, weights, strict=True))
        tiles.append(pyramid(np.asarray(tile, dtype=np.float32)))
    return tuple(tiles)


def bank_noise(
    rng: np.random.Generator,
    size: int,
    beta: float | tuple[float, ...],
    weights: tuple[float, ...] = (1.0,),
    count: int = 8,
) -> list[np.ndarray]:
    """The mip levels of one of `count` fixed noise tiles, chosen by rng (shared: do not modify).

    A tile is a weighted sum of fractal noises with the given spectral exponents (one per scale of
    detail, so one texture lookup serves them all). Making a tile costs FFTs; a small bank made once
    per process (from fixed seeds, so every process has the same bank) and laid with a random angle
    and offset varies as much, at no cost per image.
    """
    betas = (float(beta),) if isinstance(beta, int | float) else tuple(float(b) for b in beta)
    return _noise_bank(size, betas, tuple(float(w) for w in weights), count)[int(rng.integers(count))]


@dataclass
class GroundTexture:
    """A tile and its mip pyramid (each level half the size of the previous, by 2×2 averaging, which
    keeps it tileable), with the ground size of one texel of level 0."""

    levels: list[np.ndarray]
    texel_m: float
    angle: float = 0.0  # rotation of the tile on the ground (radians), so tiles do not line up

    @classmethod
    def from_tile(cls, tile: np.ndarray, texel_m: float, angle: float = 0.0) -> GroundTexture:
        return cls(levels=pyramid(tile), texel_m=texel_m, angle=angle)


@dataclass
class GroundMap:
    """For every pixel: the ground point it sees, its footprint, its distance from the camera.

    Above the horizon the values are those of a point very far away (the sky is painted over them).
    """

    X: np.ndarray  # (H, W) float32 metres
    Y: np.ndarray  # (H, W) float32
    footprint_m: np.ndarray  # (H, W) float32: sqrt of the ground area one pixel covers
    log2_footprint: np.ndarray  # (H, W) float32
    distance_m: np.ndarray  # (H, W) float32: ground distance from the camera's foot
    ground: np.ndarray  # (H, W) bool: the pixel sees the ground (below the horizon)
    below_horizon_px: np.ndarray  # (H, W) float32: signed distance below the horizon line


def ground_map(
    image_to_ground: np.ndarray, horizon: np.ndarray, foot: np.ndarray, size: tuple[int, int]
) -> GroundMap:
    """Per-pixel ground coordinates through the inverse homography G.

    The third homogeneous coordinate w of G·(u, v, 1) vanishes on the horizon and has one sign on the
    ground; G is scaled to det G = 1 and w > 0 there. The footprint then has a closed form, from the
    Jacobian of the homography: |det J| = 1 / w³.
    """
    width, height = size
    G = image_to_ground / np.cbrt(np.linalg.det(image_to_ground))
    if G[2] @ np.array([(width - 1) / 2.0, height - 1.0, 1.0]) < 0:  # the bottom centre sees the ground
        G = -G
    G = G.astype(np.float32)
    out = {name: np.empty((height, width), np.float32) for name in ("X", "Y", "fp", "log", "dist", "below")}
    u = np.arange(width, dtype=np.float32)[None, :]
    for rows in row_chunks(0, height, width):
        v = np.arange(rows.start, rows.stop, dtype=np.float32)[:, None]
        out["below"][rows] = horizon[0] * u + horizon[1] * v + np.float32(horizon[2])
        inv_w = np.float32(1.0) / np.maximum(G[2, 0] * u + G[2, 1] * v + G[2, 2], np.float32(1e-4))
        X = out["X"][rows]
        Y = out["Y"][rows]
        np.multiply(G[0, 0] * u + G[0, 1] * v + G[0, 2], inv_w, out=X)
        np.multiply(G[1, 0] * u + G[1, 1] * v + G[1, 2], inv_w, out=Y)
        fp = out["fp"][rows]
        np.multiply(inv_w, np.sqrt(inv_w), out=fp)
        np.log2(fp, out=out["log"][rows])
        dx, dy = X - np.float32(foot[0]), Y - np.float32(foot[1])
        np.sqrt(dx * dx + dy * dy, out=out["dist"][rows])
    return GroundMap(
        X=out["X"],
        Y=out["Y"],
        footprint_m=out["fp"],
        log2_footprint=out["log"],
        distance_m=out["dist"],
        ground=out["below"] > 0,
        below_horizon_px=out["below"],
    )


def _wrap(coord: np.ndarray, period: float) -> np.ndarray:
    """coord mod period, in float32."""
    return coord - np.floor(coord * np.float32(1.0 / period)) * np.float32(period)


def texel_coords(
    texture: GroundTexture, X: np.ndarray, Y: np.ndarray, offset: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Level-0 texel coordinates of ground points: shifted by offset, rotated by the texture's angle."""
    inv_texel = np.float32(1.0 / texture.texel_m)
    gx = X + np.float32(offset[0])
    gy = Y + np.float32(offset[1])
    if texture.angle == 0.0:
        return gx * inv_texel, gy * inv_texel
    c, s = np.float32(np.cos(texture.angle) * inv_texel), np.float32(np.sin(texture.angle) * inv_texel)
    return c * gx - s * gy, s * gx + c * gy


def lookup(texture: GroundTexture, X: np.ndarray, Y: np.ndarray, offset: tuple[float, float]) -> np.ndarray:
    """Nearest-texel values of level 0 at ground points (for placing objects where the map says)."""
    tx, ty = texel_coords(texture, X, Y, offset)
    tile = texture.levels[0]
    n_y, n_x = tile.shape[:2]
    return tile[np.floor(ty).astype(np.int64) % n_y, np.floor(tx).astype(np.int64) % n_x]


def sample(
    textures: list[GroundTexture], gmap: GroundMap, offset: tuple[float, float] = (0.0, 0.0)
) -> list[np.ndarray]:
    """Textures that share texel size, tile size and angle, as seen by every pixel: (H, W) float32 each.

    Work goes by chunks of image rows; in each, only the pyramid levels its footprints need are read
    (the level goes with distance, hence mostly with the image row), blended linearly.
    """
    first = textures[0]
    # Beyond _MAX_LEVEL a tile is about uniform; blending in further levels would only cost time.
    top = min(len(first.levels) - 1, _MAX_LEVEL)
    log_texel = np.float32(np.log2(first.texel_m))
    outs = [np.zeros(gmap.X.shape, dtype=np.float32) for _ in textures]
    for rows in row_chunks(0, gmap.X.shape[0], gmap.X.shape[1]):
        tx, ty = texel_coords(first, gmap.X[rows], gmap.Y[rows], offset)
        level = np.clip(gmap.log2_footprint[rows] - log_texel, 0.0, top)
        for i in range(int(level.min()), int(np.ceil(level.max())) + 1):
            weight = np.clip(np.float32(1.0) - np.abs(level - np.float32(i)), 0.0, 1.0)
            size = first.levels[i].shape[0]
            scale = np.float32(0.5**i)
            # Wrapped here, though remap can wrap: its fixed-point maps overflow on large coordinates,
            # and coordinates outside the tile take a path several times slower.
            mx, my = _wrap(tx * scale, size), _wrap(ty * scale, size)
            for out, tex in zip(outs, textures, strict=True):
                got = cv2.remap(tex.levels[i], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
                out[rows] += got * weight
    return outs
