"""A training-free crop-row detector: plant evidence, band profiles, peaks followed from the camera up.

`ClassicalDetector` answers like `rowdetr.inference.Predictor` (`prepare`, `predict`, `predict_batch`,
the same `Prediction` and `PredictedRow`), so every tool can offer it as a baseline beside the network.

1. The image is decoded at a working width and turned into plant evidence (`rowdetr.vegetation`).
2. It is cut into horizontal bands of one fixed height, counted from the bottom. Fixed, not growing
   upwards: towards the horizon rows crowd together and lean more, so a taller band there would mix
   neighbouring rows, while a thin one already holds all of a row's evidence once it is sheared.
3. Rows meet at a vanishing point (straight ones exactly, gently curved ones nearly). Each band is
   sheared along the rays to that point, which lines a leaning row up within the band, so a row
   running out through a side of the image still gives a sharp peak in the band's column profile.
   The point is the one whose shear makes the profiles most concentrated; the lines through the
   tracks it yields then give it again, more exactly (see `find_vanishing_points`).
4. The dominant row spacing is the first strong peak of the autocorrelation of the lowest planted bands'
   profile, rescaled along the rays; perspective shrinks it linearly towards the vanishing point.
   Each band's profile is smoothed in proportion to the spacing and its peaks kept half a spacing
   apart; where rows come closer than a few pixels, following them stops.
5. Peaks are linked from band to band: a track predicts its next position along its own recent slope
   (which follows a curve) and takes the nearest peak within a fraction of the spacing; a few bands
   without a peak are a gap in the plants, not the end of the row.
6. Each track with enough support is fitted robustly as x(y), carried on to the bottom edge (and to
   the horizon if it was still alive where rows became too close to separate), and converted to
   the λ-polynomial with `rowdetr.geometry.fit_row`. Where the bottom of the image is bare soil for
   more than a gap, the rows start ahead of the camera: they are followed from where their plants
   begin and carried down only to there.

A row's score is the share of the bands it crosses (from the lowest planted one) in which its track had
a peak, times its mean peak evidence (the band's average plant evidence at the peak, full from
`FULL_EVIDENCE` up), in [0, 1].
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.polynomial import Polynomial
from scipy.optimize import linear_sum_assignment
from scipy.signal import find_peaks

from rowdetr.geometry import RowGeometryError, fit_row
from rowdetr.inference import (
    DEFAULT_THRESHOLD,
    ImageInput,
    ModelImage,
    PredictedRow,
    Prediction,
    decode_image,
    decode_reduced,
    rows_from_curves,
)
from rowdetr.vegetation import plant_evidence

MODEL_VERSION = "classical-3"
NO_INTERMEDIATES = "the classical detector has no network intermediates"

WORK_WIDTH = 640  # working resolution: a far row's plants are still a few pixels wide
DECODE_MIN_SIDE = 480  # a JPEG is decoded reduced to no less: at least 640 wide for 4:3 and wider photos
BANDS = 32  # band height = working height / BANDS ...
MIN_BAND_PX = 6  # ... but no less
# Vanishing point search: candidates over (x, q = 1 / height of the bottom above the point; 0 = parallel)
VP_GRID = (9, 10)  # x from -W/2 to 3W/2, q up to VP_MAX_Q / H; each winner refined twice, steps / 3
VP_REFINEMENTS = 2
VP_MAX_Q = 0.97  # the point lies above the image's top
VP_CONVERGING_Q = 0.5  # rows meeting within twice the height above the bottom converge clearly
VP_COARSE_STEP = 8  # the grid reads every 8th pixel line, the refinements every 3rd ...
VP_FINE_STEP = 3
VP_BIN_PX = 2  # ... into columns this wide (whole lines: skipping columns would favour the unsheared grid)
VP_MIN_EVIDENCE = 0.1
VP_TRACK_PEAKS = 8  # tracks with this many peaks give the point again, from their lowest this many
VP_MIN_SLOPE_SPREAD = 0.05  # tracks leaning alike (spread of dx/dy below this) do not say where they meet
MAX_RAY_SLOPE = 6.0  # |dx/dy| of a ray beyond this is a row lying nearly flat: no band can follow it
# Spacing and peaks
SPACING_BANDS = 8  # the spacing comes from at least these bottom bands ...
MIN_SPACING_SCALE = 0.4  # ... and from every band up to where perspective shrank the rows to this scale
ACF_MIN_PEAK = 0.05
PLANTED_SHARE = 0.2  # a band with less than this share of the richest band's evidence holds no row's plants
BARE_SHARE = 0.02  # more than a gap of bands at the bottom below this share is bare: the rows start ahead
MIN_SPACING_PX = 5.0  # rows closer than this (working pixels) cannot be told apart: following stops
SMOOTH_FRACTION = 0.08  # profile smoothing: σ as a share of the local spacing
PEAK_SEPARATION = 0.5  # peaks at least this share of the local spacing apart
PEAK_PROMINENCE = 0.1  # in mean evidence: lower bumps are weeds and clods
# Tracks
MATCH_TOLERANCE = 0.4  # a track takes a peak within this share of the local spacing of its prediction
MAX_GAP_BANDS = 3  # bands without a peak a track survives
SLOPE_POINTS = 4  # a track's own slope comes from its last this many peaks
MIN_PEAKS = 4  # tracks with fewer peaks are noise ...
MIN_COVERAGE = 0.5  # ... and so are those with a peak in fewer than this share of the bands their row crosses
# Fits
TUKEY_SPACINGS = 0.25  # a peak further than this (in local spacings) from the fit has no say in it
CURVE_GAIN = 0.7  # a row bends only where a parabola leaves less than this share of the line's robust cost
SAMPLE_STEP_PX = 6.0  # the fit goes to the λ-polynomial as points this far apart in y
HORIZON_MARGIN_PX = 1.0  # a row carried on to the horizon stops this far below it
FULL_EVIDENCE = 0.5  # a peak whose band averages this much plant evidence is as sure as a peak gets
FAINT_EVIDENCE = 0.2  # ... or, where the rows are faint on clean soil, this much: twice a peak's least prominence
CLEAN_SOIL = 0.05  # soil is clean where three in four points of the band profiles average less evidence
DUPLICATE_FRACTION = 0.3  # two fitted rows closer than this share of the spacing are one


class ClassicalDetector:
    """Crop rows from plant evidence alone: no weights, no training, answers shaped like a `Predictor`'s."""

    model_version = MODEL_VERSION

    def prepare(self, image: ImageInput | ModelImage) -> ModelImage:
        """The image at the working width (never enlarged) and its original size; safe on any thread."""
        if isinstance(image, ModelImage):
            return image
        if isinstance(image, np.ndarray):
            pixels = decode_image(image)
            width, height = pixels.shape[1], pixels.shape[0]
        else:
            pixels, width, height = decode_reduced(image, DECODE_MIN_SIDE)
        if pixels.shape[1] > WORK_WIDTH:
            work_height = max(1, round(pixels.shape[0] * WORK_WIDTH / pixels.shape[1]))
            pixels = cv2.resize(pixels, (WORK_WIDTH, work_height), interpolation=cv2.INTER_AREA)
        return ModelImage(pixels=pixels, width=width, height=height)

    def predict_batch(
        self,
        images: list[ImageInput | ModelImage],
        threshold: float = DEFAULT_THRESHOLD,
        intermediates: bool = False,
        batch_size: int = 8,
    ) -> list[Prediction]:
        """One `Prediction` per image, in order, rows scoring at least `threshold`, best first.

        `batch_size` is taken for the callers' sake: images are worked on one at a time.
        """
        if intermediates:
            raise ValueError(NO_INTERMEDIATES)
        results = []
        for image in images:
            began = time.perf_counter()
            prepared = self.prepare(image)
            rows = [row for row in detect_rows(prepared) if row.score >= threshold]
            results.append(Prediction(width=prepared.width, height=prepared.height, model_version=self.model_version,
                                      rows=rows, elapsed_ms=(time.perf_counter() - began) * 1000))
        return results

    def predict(self, image: ImageInput | ModelImage, threshold: float = DEFAULT_THRESHOLD,
                intermediates: bool = False) -> Prediction:
        return self.predict_batch([image], threshold, intermediates, batch_size=1)[0]


@dataclass(frozen=True)
class VanishingPoint:
    """Where the rows meet, in working pixels; `y` None means parallel vertical rows."""

    x: float
    y: float | None

    def slope(self, x: float, y: float) -> float:
        """dx/dy of the ray through (x, y): how a row there leans."""
        if self.y is None:
            return 0.0
        return float(np.clip((x - self.x) / (y - self.y), -MAX_RAY_SLOPE, MAX_RAY_SLOPE))

    def sheared(self, xs: np.ndarray, ys: np.ndarray, to_y: np.ndarray) -> np.ndarray:
        """x of pixels (xs, ys) moved along their rays to the heights `to_y`."""
        if self.y is None:
            return xs
        return self.x + (xs - self.x) * (to_y - self.y) / (ys - self.y)


@dataclass(frozen=True)
class Bands:
    """The bands of a working image: band k spans rows [top[k], top[k] + height), k = 0 at the bottom."""

    height: int
    count: int
    image_height: int

    @property
    def top(self) -> np.ndarray:
        return self.image_height - (np.arange(self.count) + 1) * self.height

    @property
    def centre(self) -> np.ndarray:
        return self.top + (self.height - 1) / 2.0

    def below(self, vanishing: VanishingPoint) -> Bands:
        """Only the bands wholly below the vanishing point."""
        if vanishing.y is None:
            return self
        return Bands(self.height, int(np.sum(self.top > vanishing.y)), self.image_height)

    def of_rows(self) -> np.ndarray:
        """The band of every pixel row, -1 above the last band."""
        index = (self.image_height - 1 - np.arange(self.image_height)) // self.height
        return np.where(index < self.count, index, -1)

    def at(self, y: np.ndarray) -> np.ndarray:
        """The band whose centre line is y."""
        return np.rint((self.centre[0] - np.asarray(y)) / self.height).astype(np.int64)


@dataclass
class Track:
    """One row being followed up the image: a peak (x, y, evidence) in each band it was found in."""

    xs: list[float] = field(default_factory=list)
    ys: list[float] = field(default_factory=list)
    evidence: list[float] = field(default_factory=list)
    first_band: int = 0
    last_band: int = 0
    misses: int = 0
    reached_limit: bool = False  # still alive where the rows became too close to separate

    def add(self, band: int, x: float, y: float, evidence: float) -> None:
        if not self.xs:
            self.first_band = band
        self.xs.append(x)
        self.ys.append(y)
        self.evidence.append(evidence)
        self.last_band = band
        self.misses = 0

    def predict(self, y: float, vanishing: VanishingPoint) -> float:
        """Where the row crosses height y: along its own recent slope once it has one, else along its ray."""
        if len(self.xs) >= 3:  # least squares over a few points: plain floats beat numpy's overhead here
            ys, xs = self.ys[-SLOPE_POINTS:], self.xs[-SLOPE_POINTS:]
            my, mx = sum(ys) / len(ys), sum(xs) / len(xs)
            slope = sum((y - my) * (x - mx) for y, x in zip(ys, xs, strict=True)) / sum((y - my) ** 2 for y in ys)
        else:
            slope = vanishing.slope(self.xs[-1], self.ys[-1])
        return self.xs[-1] + slope * (y - self.ys[-1])


@dataclass(frozen=True)
class FittedRow:
    """A track's row as points of its fit (working pixels, bottom first) and its score."""

    xs: np.ndarray
    ys: np.ndarray
    score: float


@dataclass(frozen=True)
class RowModel:
    """A row as x(y): a line, or a parabola in y where the row clearly bends.

    Beyond the peaks it was fitted to, a parabola goes on along its tangent: its own extrapolation runs away.
    """

    coeffs: np.ndarray  # highest power first
    span: tuple[float, float]  # (top, bottom) y of the peaks

    def x_at(self, y: np.ndarray) -> np.ndarray:
        y = np.asarray(y, dtype=np.float64)
        clamped = np.clip(y, *self.span)
        return np.polyval(self.coeffs, clamped) + np.polyval(np.polyder(self.coeffs), clamped) * (y - clamped)

    @classmethod
    def fit(cls, ys: np.ndarray, xs: np.ndarray, spacing: np.ndarray, may_bend: bool) -> RowModel:
        """Tukey-weighted least squares with residuals in row spacings; a parabola only if clearly better.

        A peak's error grows with the plants' size, which follows the spacing, so that is the scale: a
        leaf reaching towards the next row near the camera counts as little as a weed near the horizon.
        """
        span = (float(ys.min()), float(ys.max()))
        line, line_cost = _tukey_fit(ys, xs, spacing, 1)
        if may_bend:
            parabola, parabola_cost = _tukey_fit(ys, xs, spacing, 2)
            if parabola_cost < CURVE_GAIN * line_cost:
                return cls(parabola, span)
        return cls(np.concatenate([[0.0], line]), span)


def detect_rows(image: ModelImage) -> list[PredictedRow]:
    """Every row found in a prepared image, best first, in the original image's pixels."""
    strength = plant_evidence(image.pixels).strength
    h, w = strength.shape
    band_height = max(MIN_BAND_PX, round(h / BANDS))
    bands = Bands(band_height, h // band_height, h)
    if bands.count < MIN_PEAKS or not np.any(strength > VP_MIN_EVIDENCE):
        return []
    fitted = sorted(best_rows(strength, bands), key=lambda row: -row.score)
    curves, scores = [], []
    for row in fitted:
        points = np.stack([(row.xs + 0.5) * image.width / w - 0.5, (row.ys + 0.5) * image.height / h - 0.5], axis=1)
        points = points[(points[:, 0] >= 0) & (points[:, 0] <= image.width - 1)]
        if len(points) < 3:
            continue
        try:
            curves.append(fit_row(points, image.width, image.height, degree=2).coeffs)
        except RowGeometryError:
            continue
        scores.append(row.score)
    if not curves:
        return []
    return rows_from_curves(np.stack(curves), np.array(scores), list(range(len(curves))), image.width, image.height)


def best_rows(strength: np.ndarray, bands: Bands) -> list[FittedRow]:
    """The rows of whichever candidate vanishing point lets them be followed best (most total score)."""
    best: list[FittedRow] = []
    for vanishing in find_vanishing_points(strength, bands):
        followed = follow_rows(strength, bands, vanishing)
        if followed is not None and (refined := vanishing_from_tracks(followed.tracks, bands.image_height)) is not None:
            followed = follow_rows(strength, bands, refined) or followed
        if followed is None:
            continue
        rows = [row for track in followed.tracks if (row := fit_track(track, followed, strength.shape[1]))]
        rows = drop_duplicates(rows, followed.spacing, followed.bands)
        if sum(row.score for row in rows) > sum(row.score for row in best):
            best = rows
    return best


@dataclass(frozen=True)
class FollowedField:
    """The rows followed under one vanishing point: the bands below it, their spacing, and where plants begin."""

    tracks: list[Track]
    bands: Bands
    spacing: np.ndarray  # working pixels, per band
    vanishing: VanishingPoint
    first_planted: int  # the lowest band with plants; above 0 where the rows start ahead of the camera
    profiles: np.ndarray  # (bands, W) each band's evidence profile along the rays
    full_evidence: float  # a peak this strong is as sure as a peak gets in this photo
    bottom: float  # where the rows begin: the bottom edge, or above it where the ground below is bare


def follow_rows(strength: np.ndarray, bands: Bands, vanishing: VanishingPoint) -> FollowedField | None:
    """The tracks under one vanishing point, with the bands below it and their spacing; None if no rows."""
    bands = bands.below(vanishing)
    if bands.count < MIN_PEAKS:
        return None
    profiles = band_profiles(strength, bands, vanishing)
    first, bare = planted_bands(profiles)
    spacing = band_spacing(profiles, bands, vanishing, first)
    if spacing is None:
        return None
    bottom = float(bands.top[bare] + bands.height - 1)  # the bottom edge where no band is bare
    tracks = track_rows(profiles, bands, spacing, vanishing)
    return FollowedField(tracks, bands, spacing, vanishing, first, profiles, full_evidence(tracks, profiles), bottom)


def find_vanishing_points(strength: np.ndarray, bands: Bands) -> list[VanishingPoint]:
    """The point whose shear concentrates the band profiles most, and the best one where rows clearly converge.

    Concentration is the sum of squared column sums. Shearing only moves a pixel within its band, so
    every candidate keeps the same evidence and none is favoured by the measure itself; bands reaching
    above a candidate add nothing for it. Near the camera big plants dominate the sums, and parallel
    rows can win there by a hair over the true point: the caller follows the rows under both.
    A coarse grid on few pixel lines finds the neighbourhood, finer steps on more lines the point.
    """
    h, w = strength.shape
    columns, pad = w // VP_BIN_PX, w // (2 * VP_BIN_PX)
    row_band = bands.of_rows()

    def evidence_pixels(step: int) -> tuple[np.ndarray, ...]:
        sample = strength[::step]
        ys, xs = np.nonzero(sample > VP_MIN_EVIDENCE)
        weights = sample[ys, xs].astype(np.float64)
        band = row_band[ys * step]
        keep = band >= 0
        return xs[keep].astype(np.float64), (ys[keep] * step).astype(np.float64), weights[keep], band[keep]

    def concentration(candidate: tuple[float, float], pixels: tuple[np.ndarray, ...]) -> float:
        xs, ys, weights, band = pixels
        vanishing = _from_grid(candidate, h)
        if vanishing.y is not None:
            below = bands.top[band] > vanishing.y
            xs, ys, weights, band = xs[below], ys[below], weights[below], band[below]
        sums = _column_sums(vanishing.sheared(xs, ys, bands.centre[band]), band, weights, bands.count, columns, pad,
                            VP_BIN_PX)
        return float(np.sum(sums * sums))

    coarse, fine = evidence_pixels(VP_COARSE_STEP), evidence_pixels(VP_FINE_STEP)
    x_step, q_step = 2.0 * w / (VP_GRID[0] - 1), VP_MAX_Q / h / (VP_GRID[1] - 1)
    grid = {(-0.5 * w + i * x_step, j * q_step): 0.0 for i in range(VP_GRID[0]) for j in range(VP_GRID[1])}
    for candidate in grid:
        grid[candidate] = concentration(candidate, coarse)
    overall = max(grid, key=grid.__getitem__)
    converging = max((c for c in grid if c[1] * h >= VP_CONVERGING_Q), key=grid.__getitem__)
    found = []
    for best in dict.fromkeys([overall, converging]):
        dx, dq = x_step, q_step
        for _ in range(VP_REFINEMENTS):
            dx, dq = dx / 3.0, dq / 3.0
            around = [(best[0] + i * dx, max(0.0, best[1] + j * dq)) for i in (-1, 0, 1) for j in (-1, 0, 1)]
            best = max(around, key=lambda c: concentration(c, fine))
        found.append(_from_grid(best, h))
    return found


def _from_grid(candidate: tuple[float, float], height: int) -> VanishingPoint:
    x, q = candidate
    return VanishingPoint(x, None if q <= 0 else height - 1.0 / q)


def vanishing_from_tracks(tracks: list[Track], height: int) -> VanishingPoint | None:
    """Where the lines through the long tracks' lowest peaks meet, or None if they barely converge.

    The lowest peaks give a curved row's tangent at the camera, so a curved field gets the point its
    nearest rows head for. Least squares over x_v - slope_i y_v = offset_i, once more without the
    lines that miss it by far (a stray track).
    """
    lines, weights = [], []
    for track in tracks:
        if len(track.xs) >= VP_TRACK_PEAKS:
            lines.append(np.polyfit(track.ys[:VP_TRACK_PEAKS], track.xs[:VP_TRACK_PEAKS], 1))
            weights.append(float(len(track.xs)))
    if len(lines) < 3:
        return None
    slopes, offsets = np.array(lines).T
    weight = np.array(weights)
    mean_slope = np.average(slopes, weights=weight)
    if np.sqrt(np.average((slopes - mean_slope) ** 2, weights=weight)) < VP_MIN_SLOPE_SPREAD:
        return None
    design = np.stack([np.ones_like(slopes), -slopes], axis=1)
    for _ in range(2):
        root = np.sqrt(weight)
        solution = np.linalg.lstsq(design * root[:, None], offsets * root, rcond=None)[0]
        miss = np.abs(design @ solution - offsets)
        weight = np.where(miss <= 3.0 * np.median(miss) + 1.0, weight, 0.0)
    x_v, y_v = (float(v) for v in solution)
    if not (np.isfinite(x_v) and np.isfinite(y_v)) or y_v > height - height / VP_MAX_Q:
        return None
    return VanishingPoint(x_v, y_v)


def _column_sums(xs: np.ndarray, band: np.ndarray, weights: np.ndarray | None, count: int, columns: int,
                 pad: int = 0, bin_px: int = 1) -> np.ndarray:
    """(count, columns + 2 pad) sums of `weights` (None: pixel counts) per band and column of `bin_px`
    pixels, column 0 at x = -pad bins; pixels off that range are left out."""
    column = np.floor((xs + 0.5) / bin_px).astype(np.int64) + pad
    keep = (column >= 0) & (column < columns + 2 * pad)
    flat = band[keep] * (columns + 2 * pad) + column[keep]
    sums = np.bincount(flat, weights=None if weights is None else weights[keep], minlength=count * (columns + 2 * pad))
    return sums.reshape(count, columns + 2 * pad)


def band_profiles(strength: np.ndarray, bands: Bands, vanishing: VanishingPoint) -> np.ndarray:
    """(bands, W) mean evidence along the rays through each column of each band's centre line (NaN where
    a column's rays leave the image)."""
    h, w = strength.shape
    top = int(bands.top[-1])
    ys = np.arange(top, h, dtype=np.float64)
    centres = bands.centre[bands.of_rows()[top:]]
    columns = np.arange(w, dtype=np.float64)
    if vanishing.y is None:
        source_x = np.broadcast_to(columns, (len(ys), w))
    else:  # the pixel on line y whose ray passes through column u at its band's centre line
        ratio = (ys - vanishing.y) / (centres - vanishing.y)
        source_x = vanishing.x + (columns[None, :] - vanishing.x) * ratio[:, None]
    source_y = np.broadcast_to(ys[:, None], (len(ys), w))
    sampled = cv2.remap(strength, source_x.astype(np.float32), source_y.astype(np.float32), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    inside = ((source_x >= 0) & (source_x <= w - 1)).astype(np.float32)
    sums = sampled.reshape(bands.count, bands.height, w).sum(axis=1)
    counts = inside.reshape(bands.count, bands.height, w).sum(axis=1)
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)[::-1]


def band_spacing(profiles: np.ndarray, bands: Bands, vanishing: VanishingPoint, first: int = 0
                 ) -> np.ndarray | None:
    """The row spacing (working pixels) at each band; None when the profiles show no periodic rows.

    The lowest planted bands' profiles (from band `first` up) are rescaled along the rays to the bottom
    band's scale, where parallel rows keep one spacing, and averaged: higher bands see more of the field,
    so even a close-up with two rows across the bottom gets several. The first strong peak of the
    average's autocorrelation is the spacing; that estimate falls off with the lag, which keeps chance
    matches at long lags low.
    """
    width = profiles.shape[1]
    centres = bands.centre
    scale = np.ones(bands.count) if vanishing.y is None else (centres - vanishing.y) / (centres[0] - vanishing.y)
    grid = np.arange(width, dtype=np.float64)
    u = np.arange(-width, 2 * width, dtype=np.float64)  # positions at the bottom band's scale
    total, seen = np.zeros_like(u), np.zeros_like(u)
    for k in range(first, bands.count):
        if k >= first + SPACING_BANDS and scale[k] < MIN_SPACING_SCALE * scale[first]:
            break
        x = vanishing.x + (u - vanishing.x) * scale[k]
        inside = (x >= 0) & (x <= width - 1)
        total[inside] += np.interp(x[inside], grid, np.nan_to_num(profiles[k]))
        seen[inside] += 1
    valid = seen > 0
    if not np.any(valid):
        return None
    centred = np.where(valid, total / np.maximum(seen, 1), 0.0)
    centred[valid] -= centred[valid].mean()
    if not np.any(centred):
        return None
    spectrum = np.fft.rfft(centred, n=2 * len(u))
    autocorrelation = np.fft.irfft(spectrum * np.conj(spectrum), n=2 * len(u))[:width]
    autocorrelation /= autocorrelation[0]
    lags, _ = find_peaks(autocorrelation, height=ACF_MIN_PEAK)
    lags = lags[lags >= 2 * MIN_SPACING_PX]
    if len(lags) == 0:
        return None
    first_strong = lags[autocorrelation[lags] >= 0.5 * autocorrelation[lags].max()][0]
    return float(first_strong) * scale


def planted_bands(profiles: np.ndarray) -> tuple[int, int]:
    """The lowest band whose mean evidence is a fair share of the richest band's, and the number of bare
    bands at the bottom, more than a gap in the plants: there the rows start ahead of the camera."""
    means = np.nan_to_num(profiles).mean(axis=1)
    if not np.any(means > 0):
        return 0, 0
    share = means / means.max()
    bare = int(np.argmax(share >= BARE_SHARE))
    return int(np.argmax(share >= PLANTED_SHARE)), bare if bare > MAX_GAP_BANDS else 0


def band_peaks(profile: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Peak columns of one band's profile, at least half a spacing apart, and their evidence."""
    sigma = max(1.0, SMOOTH_FRACTION * spacing)
    smooth = cv2.GaussianBlur(np.nan_to_num(profile).reshape(1, -1), (0, 0), sigmaX=sigma,
                              borderType=cv2.BORDER_REPLICATE).ravel()
    peaks, _ = find_peaks(smooth, distance=max(1.0, PEAK_SEPARATION * spacing), prominence=PEAK_PROMINENCE)
    return peaks.astype(np.float64), smooth[peaks]


def track_rows(profiles: np.ndarray, bands: Bands, spacing: np.ndarray, vanishing: VanishingPoint) -> list[Track]:
    """The bands' peaks linked into tracks, bottom band first (one-to-one by distance to each prediction)."""
    alive: list[Track] = []
    ended: list[Track] = []
    for k in range(bands.count):
        if spacing[k] < MIN_SPACING_PX:
            break
        y = float(bands.centre[k])
        peaks, heights = band_peaks(profiles[k], spacing[k])
        taken = np.zeros(len(peaks), dtype=bool)
        matched = np.zeros(len(alive), dtype=bool)
        if alive and len(peaks):
            predicted = np.array([track.predict(y, vanishing) for track in alive])
            distance = np.abs(predicted[:, None] - peaks[None, :])
            gate = MATCH_TOLERANCE * spacing[k]
            for r, c in zip(*linear_sum_assignment(np.where(distance <= gate, distance, 1e6)), strict=True):
                if distance[r, c] <= gate:
                    alive[r].add(k, float(peaks[c]), y, float(heights[c]))
                    taken[c] = matched[r] = True
        still = []
        for track, found in zip(alive, matched, strict=True):
            track.misses += 0 if found else 1
            (still if track.misses <= MAX_GAP_BANDS else ended).append(track)
        for x, height in zip(peaks[~taken], heights[~taken], strict=True):
            track = Track()
            track.add(k, float(x), y, float(height))
            still.append(track)
        alive = still
    for track in alive:
        track.reached_limit = True
    return ended + alive


def fit_track(track: Track, field: FollowedField, width: int) -> FittedRow | None:
    """The track's row along a robust fit x(y) and its score; None if the track is too weak.

    Coverage is the share of the bands the fitted row crosses inside the image, among all the bands
    followed from where the field's plants begin, in which the track had a peak: a short stray track
    scores low however regular its few peaks are, and so does a row that the plants show only in part.
    """
    if len(track.xs) < MIN_PEAKS:
        return None
    bands, spacing, vanishing = field.bands, field.spacing, field.vanishing
    ys, xs = np.array(track.ys), np.array(track.xs)
    model = RowModel.fit(ys, xs, spacing[bands.at(ys)],
                         may_bend=track.last_band - track.first_band + 1 >= bands.count / 3)
    followed = int(np.argmax(spacing < MIN_SPACING_PX)) if np.any(spacing < MIN_SPACING_PX) else bands.count
    crossing = model.x_at(bands.centre[:followed])
    inside = np.flatnonzero((crossing >= 0) & (crossing <= width - 1))
    start = row_start(track, field, crossing)
    inside = inside[inside >= start]
    expected = int(inside[-1]) - int(inside[0]) + 1 if len(inside) else len(track.xs)
    coverage = min(1.0, len(track.xs) / expected)
    if coverage < MIN_COVERAGE:
        return None
    # Down to where the field's rows begin: the bottom edge (where the row comes from, or from a side,
    # which the caller's clipping finds) unless they start ahead of the camera; and, if the rows only
    # became too close to separate, on to the horizon.
    bottom, top = field.bottom, float(ys.min()) - (bands.height - 1) / 2.0
    if track.reached_limit:
        top = 0.0 if vanishing.y is None else max(0.0, vanishing.y + HORIZON_MARGIN_PX)
    sample_y = np.linspace(bottom, top, max(8, int(abs(bottom - top) / SAMPLE_STEP_PX)))
    evidence = np.minimum(np.array(track.evidence) / field.full_evidence, 1.0)
    return FittedRow(model.x_at(sample_y), sample_y, float(np.clip(coverage * evidence.mean(), 0.0, 1.0)))


def full_evidence(tracks: list[Track], profiles: np.ndarray) -> float:
    """`FULL_EVIDENCE`, or less where the rows are faint on clean soil (small seedlings): the median peak of the
    long tracks, but at least `FAINT_EVIDENCE`. Soil strewn with residue or weeds keeps the full level."""
    peaks = [e for track in tracks if len(track.xs) >= MIN_PEAKS for e in track.evidence]
    if not peaks or np.percentile(np.nan_to_num(profiles), 75) >= CLEAN_SOIL:
        return FULL_EVIDENCE
    return float(np.clip(np.median(peaks), FAINT_EVIDENCE, FULL_EVIDENCE))


def row_start(track: Track, field: FollowedField, crossing: np.ndarray) -> int:
    """The band a row's plants begin in: its first peak where the bands below it are bare along the row (it
    starts later than its neighbours), else the field's lowest planted band."""
    start = min(field.first_planted, track.first_band)
    below = np.arange(start, track.first_band)
    columns = np.rint(crossing[below]).astype(np.int64)
    inside = (columns >= 0) & (columns < field.profiles.shape[1])
    along = np.nan_to_num(field.profiles[below[inside], columns[inside]])
    return track.first_band if len(along) and along.max() < PEAK_PROMINENCE else start


def _tukey_fit(ys: np.ndarray, xs: np.ndarray, spacing: np.ndarray, degree: int, iterations: int = 5
               ) -> tuple[np.ndarray, float]:
    """Polynomial x(y) by iteratively reweighted least squares with Tukey's biweight; its mean ρ as the cost."""
    scale = 1.0 / (np.maximum(spacing, MIN_SPACING_PX) * TUKEY_SPACINGS)
    centre, span = ys.mean(), max(float(np.ptp(ys)), 1.0)  # a well-conditioned basis in (y - centre) / span
    basis = np.vander((ys - centre) / span, degree + 1)
    weights = np.ones_like(xs)
    for _ in range(iterations):
        root = np.sqrt(weights) * scale
        local = np.linalg.lstsq(basis * root[:, None], xs * root, rcond=None)[0]
        residual = (xs - basis @ local) * scale
        weights = np.clip(1.0 - residual ** 2, 0.0, 1.0) ** 2
        if weights.sum() < degree + 2:
            break
    in_y = Polynomial(local[::-1])(Polynomial([-centre / span, 1.0 / span])).coef  # back to powers of y
    coeffs = np.pad(in_y, (0, degree + 1 - len(in_y)))[::-1]
    return coeffs, float(np.mean(1.0 - np.clip(1.0 - residual ** 2, 0.0, 1.0) ** 3))


def drop_duplicates(rows: list[FittedRow], spacing: np.ndarray, bands: Bands) -> list[FittedRow]:
    """The better of any two rows that run within a fraction of the spacing of each other."""
    kept: list[FittedRow] = []
    for row in sorted(rows, key=lambda r: -r.score):
        if not any(_same_row(row, other, spacing, bands) for other in kept):
            kept.append(row)
    return kept


def _same_row(a: FittedRow, b: FittedRow, spacing: np.ndarray, bands: Bands) -> bool:
    low, high = max(a.ys.min(), b.ys.min()), min(a.ys.max(), b.ys.max())
    if high - low < bands.height:
        return False
    ys = np.linspace(low, high, 16)  # the rows' ys run bottom first: reversed for np.interp
    apart = np.abs(np.interp(ys, a.ys[::-1], a.xs[::-1]) - np.interp(ys, b.ys[::-1], b.xs[::-1]))
    local = np.interp(ys, bands.centre[::-1], spacing[::-1])
    return bool(np.median(apart / np.maximum(local, MIN_SPACING_PX)) < DUPLICATE_FRACTION)


__all__ = ["MODEL_VERSION", "NO_INTERMEDIATES", "ClassicalDetector", "detect_rows"]
