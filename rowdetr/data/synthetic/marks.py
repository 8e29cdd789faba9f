"""Marks laid on the ground: wheel ruts along the rows and the shadow of the camera's vehicle.

Both are shapes in ground coordinates, evaluated at the ground point every pixel sees (`GroundMap`),
so they get exact perspective; their edges are softened over at least a pixel's footprint, so they
do not alias far away. Neither touches the ground truth: ruts run between sown rows (or over rows the
scene leaves unsown), and a shadow only darkens what lies under it.
"""

from __future__ import annotations

import math

import numpy as np

from rowdetr.data.synthetic.canopy import row_coordinates
from rowdetr.data.synthetic.scene import SceneParams, VehicleShadow
from rowdetr.data.synthetic.textures import GroundMap, row_chunks

_RUT_EDGE_M = 0.04  # how sharply a rut's side falls off
_TREAD_PERIOD_M = 0.35  # lugs of a tractor tyre, pressed into the rut


def _ramp(x: np.ndarray) -> np.ndarray:
    """0 below -0.5, 1 above 0.5, smooth between."""
    t = np.clip(x + np.float32(0.5), 0.0, 1.0)
    return t * t * (np.float32(3.0) - np.float32(2.0) * t)


def ruts(scene: SceneParams, gmap: GroundMap) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 maps: how much of each pixel is rut (0-1), and a signed shading in about [-1, 1]
    for the tread pattern and the raised lips along the rut's sides."""
    H, W = gmap.X.shape
    cover = np.zeros((H, W), np.float32)
    shading = np.zeros((H, W), np.float32)
    for rows in row_chunks(0, H, W):
        d, t = row_coordinates(scene, gmap.X[rows], gmap.Y[rows])
        soft = np.maximum(gmap.footprint_m[rows], np.float32(_RUT_EDGE_M))
        fade = np.clip(np.float32(1.0) - gmap.footprint_m[rows] * np.float32(4.0 / _TREAD_PERIOD_M), 0.0, 1.0)
        tread = np.sin(t * np.float32(2.0 * math.pi / _TREAD_PERIOD_M)) * fade
        for centre, width in scene.ruts:
            off = np.abs(d - np.float32(centre)) - np.float32(width / 2.0)
            inside = _ramp(-off / soft)
            lip = np.exp(-np.square(off / np.float32(0.06))) * (np.float32(1.0) - inside)
            cover[rows] = np.maximum(cover[rows], inside)
            shading[rows] += np.float32(0.35) * inside * tread + np.float32(0.6) * lip
    return cover, shading


def vehicle_shadow(shadow: VehicleShadow, gmap: GroundMap) -> np.ndarray:
    """(H, W) float32 umbra cover (0-1) of the vehicle's shadow, its edge blurred over the penumbra."""
    H, W = gmap.X.shape
    out = np.zeros((H, W), np.float32)
    s, c = np.float32(math.sin(shadow.direction)), np.float32(math.cos(shadow.direction))
    for rows in row_chunks(0, H, W):
        x = gmap.X[rows] - np.float32(shadow.x0)
        y = gmap.Y[rows]
        along = x * s + y * c
        across = x * c - y * s
        fp = gmap.footprint_m[rows]
        soft = np.sqrt(fp * fp + np.float32(shadow.penumbra_m**2))
        cover = np.zeros(x.shape, np.float32)
        # The far edges wave a little: wheels, hood and cab do not throw straight lines.
        phase = across * np.float32(shadow.wave_per_m) + np.float32(shadow.wave_phase)
        wave = np.float32(shadow.wave_m) * np.sin(phase)
        for lo, hi, end in shadow.boxes:
            outside = np.maximum(np.maximum(np.float32(lo) - across, across - np.float32(hi)), along - end - wave)
            np.maximum(cover, _ramp(-outside / soft), out=cover)
        out[rows] = cover * gmap.ground[rows]
    return out


__all__ = ["ruts", "vehicle_shadow"]
