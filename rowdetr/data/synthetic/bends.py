"""Rows that run straight, then bend hard in the far field: S-curves and headland turns.

The reference curve of a "bend" scene is a chain of pieces of constant curvature (straight, arc,
arc, ..., straight), joined with a common tangent. Offset curves of a circle are concentric circles
and those of a line are lines, so every row of such a field is again a chain of exact arcs and lines:
the ground truth stays an exact projection, and the inverse (which row and where along it a ground
point lies, for the canopy painter) has a closed form per piece.

A chain is given by its knots: (t where a piece starts, curvature of that piece). The first piece
starts at t = 0 from the world origin heading +Y and also extends backwards (t < 0); the last one
runs on without end. Positive curvature bends right, as for the plain arcs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Knots = tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Piece:
    """One piece of the chain: where it starts (t, point, heading) and how it bends."""

    t: float
    x: float
    y: float
    heading: float  # radians from +Y towards +X
    curvature: float
    length: float  # math.inf for the last piece


def pieces(knots: Knots) -> list[Piece]:
    """The pieces of a chain, with each start point and heading integrated from the previous piece."""
    starts = [(0.0, 0.0)] + [k for k in knots if k[0] > 0.0]
    out: list[Piece] = []
    x = y = heading = 0.0
    for i, (t, curvature) in enumerate(starts):
        end = starts[i + 1][0] if i + 1 < len(starts) else math.inf
        out.append(Piece(t, x, y, heading, curvature, end - t))
        if end < math.inf:
            (px, py), heading = _advance(x, y, heading, curvature, end - t), heading + curvature * (end - t)
            x, y = px, py
    return out


def _advance(x: float, y: float, heading: float, curvature: float, u: float) -> tuple[float, float]:
    if curvature == 0.0:
        return x + u * math.sin(heading), y + u * math.cos(heading)
    end = heading + curvature * u
    return (
        x + (math.cos(heading) - math.cos(end)) / curvature,
        y + (math.sin(end) - math.sin(heading)) / curvature,
    )


def reference(knots: Knots, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 2) and unit right normals (n, 2) of the chain at parameters t (n,), t = arc length."""
    t = np.asarray(t, dtype=np.float64)
    chain = pieces(knots)
    index = np.searchsorted(np.array([p.t for p in chain]), t, side="right") - 1
    index = np.clip(index, 0, len(chain) - 1)
    points = np.empty(t.shape + (2,))
    normals = np.empty(t.shape + (2,))
    for i, p in enumerate(chain):
        sel = index == i
        u = t[sel] - p.t
        heading = p.heading + p.curvature * u
        if p.curvature == 0.0:
            points[sel, 0] = p.x + u * math.sin(p.heading)
            points[sel, 1] = p.y + u * math.cos(p.heading)
        else:
            points[sel, 0] = p.x + (math.cos(p.heading) - np.cos(heading)) / p.curvature
            points[sel, 1] = p.y + (np.sin(heading) - math.sin(p.heading)) / p.curvature
        normals[sel, 0] = np.cos(heading)
        normals[sel, 1] = -np.sin(heading)
    return points, normals


def max_curvature(knots: Knots) -> float:
    return max((abs(k) for _, k in knots), default=0.0)


def coordinates(knots: Knots, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(d, t) of ground points (float32 arrays): lateral offset from the chain and arc length along it.

    Each piece gives its own closed-form answer in its local frame; a point belongs to the piece whose
    stretch [start, start + length] contains its foot point, the nearest such piece where several do
    (rows never reach as far from the chain as a bend's radius, so the choice is unambiguous there).
    """
    best_d = best_t = None
    best_abs = None
    for p in pieces(knots):
        c, s = np.float32(math.cos(p.heading)), np.float32(math.sin(p.heading))
        qx, qy = X - np.float32(p.x), Y - np.float32(p.y)
        across = qx * c - qy * s  # along the right normal at the piece's start
        along = qx * s + qy * c  # along its tangent
        if p.curvature == 0.0:
            d, u = across, along
        else:
            k = np.float32(p.curvature)
            r = np.float32(1.0 / p.curvature)
            dx = r - across
            rho = np.sqrt(dx * dx + along * along)
            d = np.float32(math.copysign(1.0, p.curvature)) * (np.float32(abs(r)) - rho)
            u = np.arctan2(along * k, np.float32(1.0) - k * across) / k
        t = u + np.float32(p.t)
        inside = np.ones(X.shape, dtype=bool) if p.t == 0.0 else u >= np.float32(-1e-4)
        if p.length < math.inf:
            inside &= u <= np.float32(p.length + 1e-4)
        score = np.where(inside, np.abs(d), np.float32(np.inf))
        if best_abs is None:
            best_d, best_t, best_abs = d, t, np.where(inside, score, np.float32(1e30))
            continue
        take = score < best_abs
        best_d = np.where(take, d, best_d)
        best_t = np.where(take, t, best_t)
        best_abs = np.where(take, score, best_abs)
    return best_d, best_t


__all__ = ["Knots", "Piece", "coordinates", "max_curvature", "pieces", "reference"]
