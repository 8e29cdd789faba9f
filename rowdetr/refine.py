"""Move predicted rows onto the plants they stand for, at the resolution of the photo.

The network sees a small copy of the image (320×192 for the demo model), so on a large photo its
rows are several pixels off the plants even when it found the right row. Refinement keeps each
row's polynomial as the prior and asks the plant evidence (`rowdetr.vegetation`) where the row
really lies:

1. each row is sampled at `samples` points evenly spaced in arc length; at each sample the evidence
   is read along the row's normal out to 1.2 times the sample's bound (one `cv2.remap` for all
   rows: a straightened band around each row), and smoothed along the row, so that a line of plants
   outweighs single plants and weeds, and across it, so that a wide plant's centre is its peak. The
   bound is a share (`neighbour_share` < 1/2) of the distance to the nearest other row, so two rows
   never meet, and at most `max_shift_frac` of the image width where no row is near; reading the
   band in units of the bound makes every row's band the same shape, so all rows are refined as
   one array;
2. the strongest response within the bound is the sample's target;
3. the displacements are fitted as a low-degree polynomial of arc length by iteratively
   reweighted least squares (Tukey's biweight), so a gap in the plants (no target) is bridged by
   its neighbours and a weed off the line is outvoted; a row with too little support is left as
   it was;
4. the displaced samples are refitted with `fit_row`, so the result is again U(λ), V(λ) in the
   chord-length parameter, and its evidence score is the mean evidence along the refined row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter
from scipy.spatial.distance import cdist

from rowdetr.geometry import RowGeometryError, fit_row, polyval
from rowdetr.vegetation import PlantEvidence

_DENSE_LAMBDAS = np.linspace(0.0, 1.0, 257)
_BAND_REACH = 1.2  # the band spans ±this × the bound, so a peak at the bound is still a peak
_TUKEY_C = 4.685  # biweight constant: 95 % efficiency on Gaussian residuals
_IRLS_ITERATIONS = 5
_STRAIGHT_PENALTY = 1e6  # on the curved terms of a row supported over too little of its length
_BOUND_STRIDE = 6  # every sixth sample measures its distance to the other rows


@dataclass(frozen=True)
class RefineSettings:
    """How far and how a row may move; distances in pixels of the evidence map."""

    neighbour_share: float = 0.35  # of the distance to the nearest other row
    max_shift_frac: float = 0.05  # of the image width
    samples: int = 48  # along each row
    band_steps: int = 33  # across each row, over ±1.2 bounds
    along_sigma: float = 1.5  # samples: smoothing of the evidence along the row
    across_sigma: float = 0.25  # bounds: smoothing across the row (a bound is ~1/3 of the row spacing)
    min_peak: float = 0.15  # smoothed evidence a sample's best response needs to count
    min_support: float = 0.2  # share of the row's samples with a response before it is moved
    min_scale_px: float = 1.0  # floor of the robust scale of the displacements
    min_span: float = 0.5  # support over less than this share of the row is fitted as a straight shift
    passes: int = 1  # a second pass, from the moved row, barely changes where rows end up
    degree: int | None = None  # of the refined rows' U(λ), V(λ); None keeps each prior's degree


@dataclass(frozen=True)
class RefinedCurve:
    coeffs: np.ndarray  # (2, k+1) normalized to the original image, like the prior
    evidence: float  # mean plant evidence along the refined row, in [0, 1]
    moved: bool  # False: too little support, the prior is returned as it was
    shift_px: float  # median |displacement|, in pixels of the original image


def _scale(size: tuple[int, int], evidence: PlantEvidence) -> np.ndarray:
    return np.array([evidence.width / size[0], evidence.height / size[1]])


def _sample(curves: np.ndarray, size: tuple[int, int], evidence: PlantEvidence, count: int) -> np.ndarray:
    """(R, count, 2) evidence-pixel points evenly spaced in arc length along each curve (R, 2, k+1).

    Pixel centres sit at whole coordinates in both the image and the evidence map.
    """
    scale = _scale(size, evidence)
    to_px = lambda normalized: (normalized * np.array(size) + 0.5) * scale - 0.5  # noqa: E731
    dense = to_px(np.moveaxis(polyval(curves, _DENSE_LAMBDAS), 1, 2))  # (R, 257, 2)
    lengths = np.concatenate([np.zeros((len(curves), 1)),
                              np.cumsum(np.linalg.norm(np.diff(dense, axis=1), axis=2), axis=1)], axis=1)
    arc = np.linspace(0.0, 1.0, count)
    lam = np.stack([np.interp(arc * length[-1], length, _DENSE_LAMBDAS) for length in lengths])
    return to_px(np.stack([polyval(c, t).T for c, t in zip(curves, lam, strict=True)]))


def _normals(points: np.ndarray) -> np.ndarray:
    """Unit normals (R, n, 2) of polylines (R, n, 2), from central differences."""
    tangents = np.gradient(points, axis=1)
    tangents /= np.maximum(np.linalg.norm(tangents, axis=2, keepdims=True), 1e-12)
    return np.stack([-tangents[..., 1], tangents[..., 0]], axis=2)


def _neighbour_bounds(points: np.ndarray, max_shift: float, share: float) -> np.ndarray:
    """(R, n) largest displacement allowed at each sample: a share of the distance to the nearest other row."""
    rows, count, _ = points.shape
    if rows < 2:
        return np.full((rows, count), max_shift)
    coarse, targets = points[:, ::_BOUND_STRIDE], points[:, ::2]  # sparse sources, denser targets
    distance = cdist(coarse.reshape(-1, 2), targets.reshape(-1, 2)).reshape(rows, -1, rows, targets.shape[1])
    distance[np.arange(rows), :, np.arange(rows), :] = np.inf
    nearest = distance.min(axis=(2, 3))
    at = np.linspace(0.0, 1.0, count)[::_BOUND_STRIDE]
    dense = np.stack([np.interp(np.linspace(0.0, 1.0, count), at, n) for n in nearest])
    return np.minimum(share * dense, max_shift)


def _bands(evidence: PlantEvidence, points: np.ndarray, normals: np.ndarray, bounds: np.ndarray,
           settings: RefineSettings) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed evidence across every sample of every row: (units (m,), band (R, n, m)); units × bound = px."""
    units = np.linspace(-_BAND_REACH, _BAND_REACH, settings.band_steps)
    across = units.astype(np.float32)[None, None, :] * bounds.astype(np.float32)[..., None]  # (R, n, m) px
    x = points[..., 0, None].astype(np.float32) + across * normals[..., 0, None].astype(np.float32)
    y = points[..., 1, None].astype(np.float32) + across * normals[..., 1, None].astype(np.float32)
    band = evidence.sample(x.reshape(-1, settings.band_steps), y.reshape(-1, settings.band_steps)).reshape(x.shape)
    step = units[1] - units[0]
    smoothed = gaussian_filter(band, sigma=(0.0, settings.along_sigma, settings.across_sigma / step), mode="nearest")
    return units, smoothed


def _peaks(units: np.ndarray, band: np.ndarray, low: np.ndarray, high: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Per sample the sub-step position (in bounds) of the strongest response in [low, high], and its strength."""
    allowed = (units >= low[..., None] - 1e-9) & (units <= high[..., None] + 1e-9)
    masked = np.where(allowed, band, -1.0)
    best = np.argmax(masked, axis=2)[..., None]
    strength = np.take_along_axis(masked, best, axis=2)[..., 0]
    left = np.take_along_axis(masked, np.maximum(best - 1, 0), axis=2)[..., 0]
    right = np.take_along_axis(masked, np.minimum(best + 1, len(units) - 1), axis=2)[..., 0]
    curvature = left - 2 * strength + right
    interior = (left >= 0) & (right >= 0) & (curvature < 0)
    shift = np.where(interior, 0.5 * (left - right) / np.where(interior, curvature, -1.0), 0.0)
    step = units[1] - units[0]
    position = units[best[..., 0]] + np.clip(shift, -0.5, 0.5) * step
    return np.clip(position, low, high), np.maximum(strength, 0.0)


def _robust_fit(arc: np.ndarray, target: np.ndarray, weights: np.ndarray, scale_px: np.ndarray,
                settings: RefineSettings) -> np.ndarray:
    """Every row's displacement (R, n) as a polynomial of arc length (degree ≥ 2), by Tukey-biweight IRLS.

    `target` is in pixels; rows whose support spans little of their length get a straight shift
    (less than `min_span`) or a constant one (less than half of it).
    """
    terms = max(settings.degree or 2, 2) + 1
    design = np.vander(arc, terms)  # (n, terms), highest power first
    supported = weights > 0
    span = np.where(supported.any(axis=1),
                    np.max(np.where(supported, arc, 0.0), axis=1) - np.min(np.where(supported, arc, 1.0), axis=1), 0.0)
    penalty = np.zeros((len(target), terms, terms))
    for power in range(terms - 1, 0, -1):
        short = settings.min_span if power > 1 else settings.min_span / 2
        column = terms - 1 - power
        penalty[:, column, column] = np.where(span < short, _STRAIGHT_PENALTY, 0.0)
    penalty += 1e-9 * np.eye(terms)
    robust = np.ones_like(target)
    fitted = np.zeros_like(target)
    for _ in range(_IRLS_ITERATIONS):
        w = weights * robust
        normal = np.einsum("ni,rn,nj->rij", design, w, design) + penalty * np.maximum(w.sum(axis=1), 1.0)[:, None, None]
        coeffs = np.linalg.solve(normal, np.einsum("ni,rn->ri", design, w * target)[..., None])[..., 0]
        fitted = coeffs @ design.T
        residual = target - fitted
        # Mean absolute deviation × 1.2533 estimates σ like the MAD does, at a fraction of a median's cost.
        spread = np.sum(w * np.abs(residual), axis=1) / np.maximum(w.sum(axis=1), 1e-12)
        scale = np.maximum(1.2533 * spread, np.maximum(scale_px, settings.min_scale_px))
        u = residual / (_TUKEY_C * scale[:, None])
        robust = np.where(np.abs(u) < 1.0, (1.0 - u**2) ** 2, 0.0)
    return fitted


def refine_curves(evidence: PlantEvidence, curves: list[np.ndarray], size: tuple[int, int],
                  settings: RefineSettings | None = None) -> list[RefinedCurve]:
    """Each curve (normalized to the `size` = (W, H) image) moved onto the plants of `evidence`.

    All rows are refined together: each one's bounds depend on where the others are. Curves of
    different degrees are refined in groups of one degree.
    """
    settings = settings or RefineSettings()
    by_degree: dict[int, list[int]] = {}
    for i, c in enumerate(curves):
        by_degree.setdefault(np.asarray(c).shape[1], []).append(i)
    if len(by_degree) > 1:
        results: list[RefinedCurve | None] = [None] * len(curves)
        for members in by_degree.values():
            for i, result in zip(members, refine_curves(evidence, [curves[i] for i in members], size, settings),
                                 strict=True):
                results[i] = result
        return [r for r in results if r is not None]
    if not curves:
        return []
    priors = np.stack([np.asarray(c, dtype=np.float64) for c in curves])
    points = _sample(priors, size, evidence, settings.samples)
    bounds = np.maximum(_neighbour_bounds(points, settings.max_shift_frac * evidence.width, settings.neighbour_share),
                        1e-3)
    arc = np.linspace(0.0, 1.0, settings.samples)
    applied = np.zeros(bounds.shape)  # px along each sample's normal, so far
    moved = np.zeros(len(curves), dtype=bool)
    evidence_along = np.zeros(len(curves))
    for _ in range(settings.passes):
        normals = _normals(points)
        units, band = _bands(evidence, points, normals, bounds, settings)
        low = np.minimum(-1.0 - applied / bounds, 0.0)
        high = np.maximum(1.0 - applied / bounds, 0.0)
        position, strength = _peaks(units, band, low, high)
        weights = np.where(strength >= settings.min_peak, strength, 0.0)
        support = np.mean(weights > 0, axis=1)
        active = support >= settings.min_support
        displacement = _robust_fit(arc, position * bounds, weights, np.zeros(len(curves)), settings)
        displacement = np.clip(displacement, low * bounds, high * bounds) * active[:, None]
        column = np.clip(np.round((displacement / bounds - units[0]) / (units[1] - units[0])).astype(int),
                         0, len(units) - 1)
        evidence_along = np.clip(np.take_along_axis(band, column[..., None], axis=2)[..., 0], 0, 1).mean(axis=1)
        points = points + displacement[..., None] * normals
        applied += displacement
        moved |= active
    return [_refit(prior, sample_points, size, evidence, was_moved, score, shift, settings.degree)
            for prior, sample_points, was_moved, score, shift
            in zip(priors, points, moved, evidence_along, np.median(np.abs(applied), axis=1), strict=True)]


def _refit(prior: np.ndarray, points: np.ndarray, size: tuple[int, int], evidence: PlantEvidence, moved: bool,
           score: float, shift: float, degree: int | None) -> RefinedCurve:
    """The moved samples fitted again as U(λ), V(λ) in the original image's pixels."""
    if not moved:
        return RefinedCurve(coeffs=prior, evidence=float(score), moved=False, shift_px=0.0)
    scale = _scale(size, evidence)
    try:
        fit = fit_row((points + 0.5) / scale - 0.5, size[0], size[1], degree=degree or prior.shape[1] - 1)
    except RowGeometryError:  # moved far outside the image: keep the prior
        return RefinedCurve(coeffs=prior, evidence=float(score), moved=False, shift_px=0.0)
    return RefinedCurve(coeffs=fit.coeffs, evidence=float(score), moved=True, shift_px=float(shift / scale[0]))


__all__ = ["RefineSettings", "RefinedCurve", "refine_curves"]
