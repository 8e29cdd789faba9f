"""Plants beyond the near zone, painted per pixel on the ground instead of drawn as polygons.

Thousands of plants are visible at mid and far range; drawing each would cost more than the rest of
the image. Instead every pixel asks which plant it may belong to, in the rows' own coordinates:
(d, t) = (lateral offset, position along the row) of the ground point it sees, so row k is d ≈ d_k and
its plants sit at t = T[k, j]. A pixel is canopy when it is within the (ragged) reach of one of the
three nearest plants of its row; the edge is anti-aliased over the pixel's ground footprint. Far away,
where a pixel spans more than a plant or a row, the pattern fades into its mean (a band, then a tint),
so nothing aliases. Plants drawn leaf by leaf have reach 0 in the table and are skipped here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from rowdetr.data.camera import PinholeCamera
from rowdetr.data.synthetic import bends
from rowdetr.data.synthetic.scene import SceneParams
from rowdetr.data.synthetic.textures import GroundMap, row_chunks


@dataclass
class PlantTable:
    """Every plant of every row: T[k, j] its position along the row, and per-plant properties."""

    t0: float  # position of plant 0 before jitter
    spacing: float
    t: np.ndarray  # (rows, J) float32 position along the row
    reach: np.ndarray  # (rows, J) float32 metres; 0 where no plant is painted (gap, missing, near)
    shade: np.ndarray  # (rows, J) float32 colour factor around 1


def row_coordinates(scene: SceneParams, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(d, t) of ground points: lateral offset from the reference curve and parameter along it, with
    c(t) + d·n(t) = (X, Y). Exact for straight rows, arcs and bends; for sinusoids a few Newton steps."""
    if scene.shape == "bend":
        return bends.coordinates(scene.bend_knots, X, Y)
    if scene.shape == "arc" and scene.curvature_per_m != 0.0:
        k = np.float32(scene.curvature_per_m)
        r = np.float32(1.0 / scene.curvature_per_m)
        dx = r - X
        rho = np.sqrt(dx * dx + Y * Y)
        d = np.float32(math.copysign(1.0, scene.curvature_per_m)) * (np.float32(abs(r)) - rho)
        t = np.arctan2(Y * k, np.float32(1.0) - k * X) / k
        return d, t
    if scene.shape == "sine":
        # Newton on F(t) = (p - c(t))·τ(t) = 0, τ the unit tangent (s, 1)/√(1+s²), s = dx/dt:
        # F' = -|c'| + s'·(1+s²)^(-3/2)·((X - x) - s·(Y - t)).
        w = np.float32(2.0 * math.pi / scene.sine_wavelength_m)
        A, phi = np.float32(scene.sine_amplitude_m), np.float32(scene.sine_phase)
        base = A * np.float32(math.sin(scene.sine_phase))
        t = Y.copy()
        for _ in range(3):
            arg = w * t + phi
            sin_a = np.sin(arg)
            dx = X - (A * sin_a - base)
            dy = Y - t
            slope = A * w * np.cos(arg)
            inv = np.float32(1.0) / np.sqrt(np.float32(1.0) + slope * slope)
            value = (dx * slope + dy) * inv
            deriv = -np.float32(1.0) / inv - (A * w * w) * sin_a * inv**3 * (dx - slope * dy)
            t = t - value / deriv
        arg = w * t + phi
        slope = A * w * np.cos(arg)
        d = ((X - (A * np.sin(arg) - base)) - (Y - t) * slope) / np.sqrt(np.float32(1.0) + slope * slope)
        return d, t
    return X, Y


def directional_footprints(
    gmap: GroundMap, foot: tuple[float, float], height_m: float, focal_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Ground footprint of a pixel across the rows (along X) and along them (along Y), in metres.

    A pixel's footprint is an ellipse: `ray / f` wide across the line of sight and stretched along it
    (foreshortening) so that its area matches the homography's. Projected onto X and Y this tells
    when rows (spaced along X) and plants (spaced along Y) get finer than a pixel. The rows' own
    direction differs from Y by their curvature only, which these LOD decisions can ignore.
    """
    dist = np.maximum(gmap.distance_m, np.float32(1e-3))
    fp = np.minimum(gmap.footprint_m, np.float32(1e3))
    across = np.sqrt(dist * dist + np.float32(height_m**2)) * np.float32(1.0 / focal_px)
    along = fp * fp / across
    a = (gmap.X - np.float32(foot[0])) / dist  # X component of the radial direction
    # With (a, b) the unit radial direction: fp_x² = a²·along² + b²·across², fp_y² = b²·along² + a²·across².
    a2 = a * a
    across2, along2 = across * across, along * along
    spread = a2 * (along2 - across2)
    fp_x = np.sqrt(across2 + spread)
    fp_y = np.sqrt(np.maximum(along2 - spread, np.float32(0.0)))
    return fp_x, fp_y


def paint(
    planes: list[np.ndarray],
    gmap: GroundMap,
    coarse: GroundMap,
    camera: PinholeCamera,
    scene: SceneParams,
    table: PlantTable,
    crop_rgb: tuple[float, float, float],
    ragged: np.ndarray,
    region_rows: tuple[int, int],
    cover_out: np.ndarray | None = None,
) -> None:
    """Blend the painted canopy into the colour planes (3 × (H, W) float32), in place, on image rows
    region_rows.

    coarse: the ground map at half resolution (its footprints twice as large), for the smooth
    per-pixel quantities that need not be computed at every pixel.
    ragged: (H, W) float32 noise in about [-1, 1] that frays plant outlines into leaves.
    cover_out: an (H, W) float32 array that receives the canopy cover of those rows, if given.
    """
    r0, r1 = region_rows
    if r1 <= r0:
        return
    H, W = gmap.X.shape
    fp_x, fp_y = (
        cv2.resize(f, (W, H), interpolation=cv2.INTER_LINEAR) * np.float32(0.5)
        for f in directional_footprints(coarse, camera.center[:2], camera.height_m, camera.focal_px)
    )
    fill = float((table.reach > 0).mean()) if table.reach.size else 0.0
    # Position and reach packed as one complex number: one gather instead of two.
    packed = (table.t + 1j * table.reach).astype(np.complex64).ravel()
    # Where a row's plants begin (unsown rows: never): the band and tint that stand in for plants
    # farther away must begin there too, or they would draw plants that are not there.
    begin = None
    if scene.unsown_rows or scene.row_starts_m:
        begin = np.full(table.t.shape[0], -1e9, np.float32)
        if scene.row_starts_m:
            begin[:] = scene.row_starts_m
        begin[list(scene.unsown_rows)] = 1e9
    for rows in row_chunks(r0, r1, W):
        cov = _paint_rows(
            planes, gmap, rows, fp_x[rows], fp_y[rows], scene, table, packed, fill, crop_rgb, ragged, begin
        )
        if cover_out is not None:
            cover_out[rows] = cov


def _paint_rows(
    planes: list[np.ndarray],
    gmap: GroundMap,
    rows: slice,
    fp_x: np.ndarray,
    fp_y: np.ndarray,
    scene: SceneParams,
    table: PlantTable,
    packed: np.ndarray,
    fill: float,
    crop_rgb: tuple[float, float, float],
    ragged: np.ndarray,
    begin: np.ndarray | None,
) -> np.ndarray:
    """`paint` on a few image rows (all arrays here are small, see `row_chunks`); returns their cover."""
    X, Y = gmap.X[rows], gmap.Y[rows]
    inv_fp = np.float32(1.0) / np.clip(gmap.footprint_m[rows], np.float32(1e-4), np.float32(1e3))
    offsets = np.asarray(scene.row_offsets_m, dtype=np.float32)
    d, t = row_coordinates(scene, X, Y)
    n_rows, n_plants = table.t.shape
    s = np.float32(scene.row_spacing_m)
    k = np.clip(np.floor(d / s).astype(np.int32) + n_rows // 2, 0, n_rows - 1)
    delta = d - np.take(offsets, k)
    j = np.rint((t - np.float32(table.t0)) * np.float32(1.0 / table.spacing)).astype(np.int32)
    frayed = np.float32(0.8) + np.float32(0.3) * ragged[rows]
    d2 = delta * delta
    plant_cov = np.zeros(X.shape, np.float32)
    base = k * n_plants
    for dj in (0, -1, 1):
        idx = base + np.clip(j + dj, 0, n_plants - 1)
        plant = np.take(packed, idx)
        dt = t - plant.real
        reach = plant.imag * frayed
        cov = np.clip((reach - np.sqrt(d2 + dt * dt)) * inv_fp + np.float32(0.5), 0.0, 1.0)
        if dj == 0:
            shade = np.take(table.shade.ravel(), idx)
        np.maximum(plant_cov, cov, out=plant_cov)
    # Level of detail: once a pixel spans a good part of the plant spacing (along the rows), plants
    # blur into a band of the row's mean cover; once it spans a good part of the row spacing (across),
    # rows blur into a uniform tint. Both by footprint, so nothing aliases into moiré.
    mean_reach = np.float32(scene.plant_radius_m)
    band_w = np.float32(0.75) * mean_reach
    band = np.clip((band_w - np.abs(delta)) / np.maximum(fp_x, np.float32(1e-4)) + np.float32(0.5), 0.0, 1.0)
    band *= np.float32(min(1.0, fill * 1.3 * mean_reach / table.spacing))
    begun = None
    if begin is not None:
        along = np.maximum(fp_y, np.float32(1e-4))
        begun = np.clip((t - np.take(begin, k)) / along + np.float32(0.5), 0.0, 1.0)
        band *= begun
    to_band = np.clip((fp_y * np.float32(1.0 / table.spacing) - np.float32(0.2)) * np.float32(2.5), 0.0, 1.0)
    cov = plant_cov + to_band * (band - plant_cov)
    tint = np.float32(min(0.85, fill * 1.5 * scene.plant_radius_m / scene.row_spacing_m))
    if begun is not None:
        tint = tint * begun
    to_tint = np.clip((fp_x / s - np.float32(0.2)) * np.float32(2.5), 0.0, 1.0)
    cov += to_tint * (tint - cov)
    lum = shade * (np.float32(0.9) + np.float32(0.2) * ragged[rows])
    for c in range(3):
        region = planes[c][rows]
        region += cov * (lum * np.float32(crop_rgb[c]) - region)
    return cov
