"""Refinement's arithmetic, compiled with numba: sampling the rows, their bounds and normals, finding each
sample's peak in the evidence band and fitting the displacements robustly.

`rowdetr.refine` says what each step means and does the steps that are OpenCV's (reading the evidence
along the band and smoothing it). These are loops over a few rows of a few dozen samples each: written
as numpy array operations, refinement spent most of its time in the overhead of a few hundred small
calls an image. The rules are those of the array version (numpy's `interp`, `gradient` and
`linalg.solve`), so results match it to rounding.

Compiled once per machine and cached beside this file, as `rowdetr.row_kernels` is; the server loads
them at start (`warm_up`), so that no labeler's first pre-label waits for a compiler.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")

_DENSE_SAMPLES = 257  # λ steps along which a row's arc length is measured
_BOUND_STRIDE = 6  # every sixth sample measures its distance to the other rows
_TARGET_STRIDE = 2  # ... to every second sample of theirs
_TUKEY_C = 4.685  # biweight constant: 95 % efficiency on Gaussian residuals
_IRLS_ITERATIONS = 5
_STRAIGHT_PENALTY = 1e6  # on the curved terms of a row supported over too little of its length
_MAD_FROM_MEAN = 1.2533  # mean absolute deviation × this estimates σ like the MAD does


@_jit
def _horner(coeffs: np.ndarray, lam: float) -> float:
    value = 0.0
    for c in coeffs:
        value = value * lam + c
    return value


@_jit
def sample_rows(curves: np.ndarray, width: float, height: float, scale_x: float, scale_y: float,
                count: int) -> np.ndarray:
    """(R, count, 2) evidence-pixel points evenly spaced in arc length along each curve (R, 2, k+1),
    normalized to a `width` × `height` image; the evidence map is `scale_*` times that image."""
    rows = curves.shape[0]
    lambdas = np.linspace(0.0, 1.0, _DENSE_SAMPLES)
    arc = np.linspace(0.0, 1.0, count)
    points = np.empty((rows, count, 2))
    dense_x, dense_y, lengths = np.empty(_DENSE_SAMPLES), np.empty(_DENSE_SAMPLES), np.empty(_DENSE_SAMPLES)
    for r in range(rows):
        for k in range(_DENSE_SAMPLES):
            dense_x[k] = (_horner(curves[r, 0], lambdas[k]) * width + 0.5) * scale_x - 0.5
            dense_y[k] = (_horner(curves[r, 1], lambdas[k]) * height + 0.5) * scale_y - 0.5
            lengths[k] = 0.0 if k == 0 else lengths[k - 1] + math.hypot(dense_x[k] - dense_x[k - 1],
                                                                         dense_y[k] - dense_y[k - 1])
        lam = np.interp(arc * lengths[-1], lengths, lambdas)
        for i in range(count):
            points[r, i, 0] = (_horner(curves[r, 0], lam[i]) * width + 0.5) * scale_x - 0.5
            points[r, i, 1] = (_horner(curves[r, 1], lam[i]) * height + 0.5) * scale_y - 0.5
    return points


@_jit
def neighbour_bounds(points: np.ndarray, max_shift: float, share: float) -> np.ndarray:
    """(R, n) largest displacement allowed at each sample: `share` of the distance to the nearest other row
    (measured at every sixth sample against every second one of the others, interpolated between), at
    most `max_shift`, at least a thousandth of a pixel."""
    rows, count = points.shape[0], points.shape[1]
    bounds = np.empty((rows, count))
    if rows < 2:
        bounds[:] = max(max_shift, 1e-3)
        return bounds
    at = np.linspace(0.0, 1.0, count)
    coarse = np.arange(0, count, _BOUND_STRIDE)
    nearest = np.empty(len(coarse))
    for r in range(rows):
        for c in range(len(coarse)):
            x, y = points[r, coarse[c], 0], points[r, coarse[c], 1]
            best = np.inf  # squared: one square root at the end
            for s in range(rows):
                if s == r:
                    continue
                for t in range(0, count, _TARGET_STRIDE):
                    dx, dy = points[s, t, 0] - x, points[s, t, 1] - y
                    best = min(best, dx * dx + dy * dy)
            nearest[c] = math.sqrt(best)
        dense = np.interp(at, at[coarse], nearest)
        for i in range(count):
            bounds[r, i] = max(min(share * dense[i], max_shift), 1e-3)
    return bounds


@_jit
def normals(points: np.ndarray) -> np.ndarray:
    """Unit normals (R, n, 2) of polylines (R, n, 2), from numpy's `gradient` (central differences inside,
    one-sided at the ends)."""
    rows, count = points.shape[0], points.shape[1]
    result = np.empty((rows, count, 2))
    for r in range(rows):
        for i in range(count):
            if i == 0:
                tx, ty = points[r, 1, 0] - points[r, 0, 0], points[r, 1, 1] - points[r, 0, 1]
            elif i == count - 1:
                tx, ty = points[r, i, 0] - points[r, i - 1, 0], points[r, i, 1] - points[r, i - 1, 1]
            else:
                tx = (points[r, i + 1, 0] - points[r, i - 1, 0]) / 2.0
                ty = (points[r, i + 1, 1] - points[r, i - 1, 1]) / 2.0
            norm = max(math.hypot(tx, ty), 1e-12)
            result[r, i, 0], result[r, i, 1] = -ty / norm, tx / norm
    return result


@_jit
def band_coordinates(points: np.ndarray, row_normals: np.ndarray, bounds: np.ndarray, units: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Map coordinates (R·n, m) float32 of the band across every sample: `units` × the sample's bound
    along its normal, as OpenCV's remap takes them."""
    rows, count, steps = points.shape[0], points.shape[1], units.shape[0]
    x = np.empty((rows * count, steps), dtype=np.float32)
    y = np.empty((rows * count, steps), dtype=np.float32)
    for r in range(rows):
        for i in range(count):
            for j in range(steps):
                across = np.float32(units[j]) * np.float32(bounds[r, i])
                x[r * count + i, j] = np.float32(points[r, i, 0]) + across * np.float32(row_normals[r, i, 0])
                y[r * count + i, j] = np.float32(points[r, i, 1]) + across * np.float32(row_normals[r, i, 1])
    return x, y


@_jit
def peaks(units: np.ndarray, band: np.ndarray, low: np.ndarray, high: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """Per sample the sub-step position (in bounds) of the strongest response within [low, high], by a
    parabola through it and its neighbours, and that response (0 where nothing is allowed)."""
    rows, count, steps = band.shape
    step = units[1] - units[0]
    position, strength = np.empty((rows, count)), np.empty((rows, count))
    masked = np.empty(steps)
    for r in range(rows):
        for i in range(count):
            best = 0
            for j in range(steps):
                allowed = low[r, i] - 1e-9 <= units[j] <= high[r, i] + 1e-9
                masked[j] = band[r, i, j] if allowed else -1.0
                if masked[j] > masked[best]:
                    best = j
            top = masked[best]
            left, right = masked[max(best - 1, 0)], masked[min(best + 1, steps - 1)]
            curvature = left - 2.0 * top + right
            shift = 0.5 * (left - right) / curvature if left >= 0 and right >= 0 and curvature < 0 else 0.0
            at = units[best] + min(max(shift, -0.5), 0.5) * step
            position[r, i] = min(max(at, low[r, i]), high[r, i])
            strength[r, i] = max(top, 0.0)
    return position, strength


@_jit
def robust_fit(arc: np.ndarray, target: np.ndarray, weights: np.ndarray, terms: int, min_span: float,
               min_scale_px: float) -> np.ndarray:
    """Every row's displacement (R, n) as a polynomial of arc length with `terms` coefficients, by
    iteratively reweighted least squares with Tukey's biweight; rows supported over less than `min_span`
    of their length get a straight shift, less than half of it a constant one."""
    rows, count = target.shape
    design = np.empty((count, terms))  # numpy's vander: highest power first
    for i in range(count):
        for c in range(terms):
            design[i, c] = arc[i] ** (terms - 1 - c)
    fitted = np.zeros((rows, count))
    for r in range(rows):
        low_arc, high_arc, supported = 1.0, 0.0, False
        for i in range(count):
            if weights[r, i] > 0:
                low_arc, high_arc, supported = min(low_arc, arc[i]), max(high_arc, arc[i]), True
        span = high_arc - low_arc if supported else 0.0
        penalty = np.zeros(terms)
        for power in range(terms - 1, 0, -1):
            short = min_span if power > 1 else min_span / 2
            penalty[terms - 1 - power] = _STRAIGHT_PENALTY if span < short else 0.0
        robust = np.ones(count)
        for _ in range(_IRLS_ITERATIONS):
            w = weights[r] * robust
            total = w.sum()
            normal = np.zeros((terms, terms))
            right = np.zeros(terms)
            for i in range(count):
                for a in range(terms):
                    right[a] += design[i, a] * w[i] * target[r, i]
                    for b in range(terms):
                        normal[a, b] += design[i, a] * w[i] * design[i, b]
            for a in range(terms):
                normal[a, a] += (penalty[a] + 1e-9) * max(total, 1.0)
            coeffs = np.linalg.solve(normal, right)
            spread = 0.0
            for i in range(count):
                value = 0.0
                for c in range(terms):
                    value += coeffs[c] * design[i, c]
                fitted[r, i] = value
                spread += w[i] * abs(target[r, i] - value)
            scale = max(_MAD_FROM_MEAN * spread / max(total, 1e-12), min_scale_px)
            for i in range(count):
                u = (target[r, i] - fitted[r, i]) / (_TUKEY_C * scale)
                robust[i] = (1.0 - u * u) ** 2 if abs(u) < 1.0 else 0.0
    return fitted


@_jit
def move_rows(units: np.ndarray, band: np.ndarray, points: np.ndarray, row_normals: np.ndarray,
              bounds: np.ndarray, applied: np.ndarray, terms: int, min_peak: float, min_support: float,
              min_span: float, min_scale_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One pass: each sample's target in its band, the robust fit of the displacements, kept within the
    bounds (less what earlier passes moved). Returns the moved points, the displacement applied so far,
    which rows had the support to move, and the mean smoothed evidence along each moved row."""
    rows, count, steps = band.shape
    low, high = np.empty((rows, count)), np.empty((rows, count))
    for r in range(rows):
        for i in range(count):
            low[r, i] = min(-1.0 - applied[r, i] / bounds[r, i], 0.0)
            high[r, i] = max(1.0 - applied[r, i] / bounds[r, i], 0.0)
    position, strength = peaks(units, band, low, high)
    weights = np.where(strength >= min_peak, strength, 0.0)
    target = position * bounds
    displacement = robust_fit(np.linspace(0.0, 1.0, count), target, weights, terms, min_span, min_scale_px)
    active = np.empty(rows, dtype=np.bool_)
    along = np.empty(rows)
    moved_points, moved = points.copy(), applied.copy()
    step = units[1] - units[0]
    for r in range(rows):
        active[r] = np.mean(weights[r] > 0) >= min_support
        total = 0.0
        for i in range(count):
            shift = min(max(displacement[r, i], low[r, i] * bounds[r, i]), high[r, i] * bounds[r, i])
            shift = shift if active[r] else 0.0
            column = min(max(int(np.rint((shift / bounds[r, i] - units[0]) / step)), 0), steps - 1)
            total += min(max(band[r, i, column], 0.0), 1.0)
            moved_points[r, i, 0] += shift * row_normals[r, i, 0]
            moved_points[r, i, 1] += shift * row_normals[r, i, 1]
            moved[r, i] += shift
        along[r] = total / count
    return moved_points, moved, active, along


@_jit
def median_magnitudes(values: np.ndarray) -> np.ndarray:
    """(R,) median of |values| along each row of (R, n), as numpy's `median` takes it."""
    medians = np.empty(values.shape[0])
    for r in range(values.shape[0]):
        medians[r] = np.median(np.abs(values[r]))
    return medians


def warm_up() -> None:
    """Compile every kernel for the types `rowdetr.refine` calls them with, and the evidence rule's that
    refinement reads through (or load them from the cache)."""
    from rowdetr.vegetation import plant_evidence

    plant_evidence(np.random.default_rng(0).integers(0, 256, (16, 24, 3), dtype=np.uint8)).strength  # noqa: B018
    curves = np.array([[[0.0, 0.1, 0.3], [0.0, -1.0, 1.0]], [[0.0, 0.1, 0.6], [0.0, -1.0, 1.0]]])
    points = sample_rows(curves, 640.0, 384.0, 1.0, 1.0, 48)
    bounds = neighbour_bounds(points, 32.0, 0.35)
    row_normals = normals(points)
    units = np.linspace(-1.2, 1.2, 33)
    band_coordinates(points, row_normals, bounds, units)
    band = np.random.default_rng(0).random((2, 48, 33), dtype=np.float32)
    moved = move_rows(units, band, points, row_normals, bounds, np.zeros(bounds.shape), 3, 0.15, 0.2, 0.5, 1.0)[1]
    median_magnitudes(moved)


if __name__ == "__main__":
    warm_up()
    print("refinement kernels compiled and cached")
