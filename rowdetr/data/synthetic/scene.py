"""One synthetic field: the camera, the rows on the ground, and how the image will look.

Everything random about an image is drawn here, from a preset, before anything is rendered, so the
ground truth depends only on `CameraParams` + `SceneParams` and the tests can check it without pixels.

Rows are parallel curves on the ground. A reference curve c(t) starts at the world origin heading +Y
(forward); row k is the offset curve c(t) + d_k·n(t), with n the unit normal to the right and d_k the
row's lateral offset. Offset curves of a circle are concentric circles, so arcs stay exact; for
sinusoids the offset curve is the true parallel curve (not a shifted sinusoid), so neighbouring rows
keep their spacing everywhere, as planted rows do. t is arc length for straight rows and arcs and
the forward coordinate Y for sinusoids (they differ by a few per cent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rowdetr.data.camera import PinholeCamera
from rowdetr.data.synthetic.presets import Range, SynthPreset

SHAPES = ("straight", "arc", "sine")
RGB = tuple[float, float, float]

# The highest pitch + half vertical field of view: beyond it the camera sees the ground under itself.
_MAX_DOWN_DEG = 80.0
_MAX_HALF_VFOV_DEG = 35.0
_RENDER_DISTANCE_M = 60.0  # rows are drawn this far; ground truth stops much earlier
_GAP_HORIZON_M = 35.0  # gaps further away are invisible, so none are drawn there
_MIN_RADIUS_M = 25.0  # sharpest bend of any row's reference curve


@dataclass(frozen=True)
class SceneParams:
    """What is on the ground: rows, plants, clutter, and how far ground truth reaches."""

    shape: str  # one of SHAPES
    curvature_per_m: float  # arcs: 1/radius, positive bends right; 0 otherwise
    sine_amplitude_m: float
    sine_wavelength_m: float
    sine_phase: float
    row_spacing_m: float
    row_offsets_m: tuple[float, ...]  # lateral offset d_k of every row, increasing (left to right)
    crop_kind: str  # "corn" (long narrow leaves) or "broadleaf" (round leaves)
    plant_spacing_m: float
    plant_radius_m: float
    plant_height_m: float
    plant_size_jitter: float
    missing_plant_prob: float
    gaps: tuple[tuple[int, float, float], ...]  # (row index, t start, t end): stretches with no plants
    weed_density_per_m2: float
    weed_reach_m: tuple[float, float]  # range of single weeds' leaf reach
    residue_density_per_m2: float
    shadow_count: int
    shadow_strength: float
    max_gt_distance_m: float
    render_distance_m: float
    min_row_separation_px: float  # already scaled to this image's width
    horizon_margin_px: float
    min_row_extent_px: float

    @property
    def straight(self) -> bool:
        return self.shape == "straight"


@dataclass(frozen=True)
class LookParams:
    """How the image is formed: colours, light, blur, noise, compression."""

    soil_rgb: RGB
    soil_contrast: float
    moisture: float  # strength of the dark/light patches at metre scale
    crop_rgb: RGB
    weed_rgb: RGB
    straw_rgb: RGB
    sky_rgb: RGB  # at the top of the image
    haze_rgb: RGB  # at the horizon
    treeline: bool
    visibility_m: float  # distance at which haze hides 63 % of the scene
    exposure: float
    white_balance: RGB
    vignette: float
    motion_blur_px: float
    motion_blur_angle_deg: float
    defocus_sigma_px: float
    noise_sigma: float
    jpeg_quality: int


class RowField:
    """The geometry of the rows of a scene: points on row k at parameters t, in ground (X, Y)."""

    def __init__(self, scene: SceneParams):
        self.scene = scene
        self.offsets = np.asarray(scene.row_offsets_m, dtype=np.float64)  # (rows,)

    def reference(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reference curve points (n, 2) and unit right normals (n, 2) at parameters t (n,)."""
        t = np.asarray(t, dtype=np.float64)
        s = self.scene
        if s.shape == "arc" and s.curvature_per_m != 0.0:
            k = s.curvature_per_m
            a = k * t
            c = np.stack([(1.0 - np.cos(a)) / k, np.sin(a) / k], axis=-1)
            n = np.stack([np.cos(a), -np.sin(a)], axis=-1)
        elif s.shape == "sine":
            w = 2.0 * math.pi / s.sine_wavelength_m
            A, phi = s.sine_amplitude_m, s.sine_phase
            x = A * (np.sin(w * t + phi) - math.sin(phi))
            slope = A * w * np.cos(w * t + phi)  # dx/dy
            c = np.stack([x, t], axis=-1)
            n = np.stack([np.ones_like(t), -slope], axis=-1) / np.sqrt(1.0 + slope**2)[:, None]
        else:
            c = np.stack([np.zeros_like(t), t], axis=-1)
            n = np.stack([np.ones_like(t), np.zeros_like(t)], axis=-1)
        return c, n

    def points(self, t: np.ndarray, offsets: np.ndarray | None = None) -> np.ndarray:
        """Ground points (rows, n, 2) of the rows with these lateral offsets (default: all rows)."""
        d = self.offsets if offsets is None else np.asarray(offsets, dtype=np.float64)
        c, n = self.reference(t)
        return c[None] + d[:, None, None] * n[None]

    def at(self, t: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Ground points (n, 2) at parameters t (n,) and lateral offsets d (n,), element by element."""
        c, n = self.reference(t)
        return c + np.asarray(d, dtype=np.float64)[:, None] * n

    def points_3d(
        self, camera: PinholeCamera, t: np.ndarray, offsets: np.ndarray | None = None
    ) -> np.ndarray:
        """The same points (rows, n, 3) lifted onto the ground plane."""
        xy = self.points(t, offsets)
        z = camera.ground_z(xy[..., 0], xy[..., 1])
        return np.concatenate([xy, z[..., None]], axis=-1)


def _uniform(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def sample_row_spacing(preset: SynthPreset, rng: np.random.Generator) -> float:
    """Drawn first: the camera's lateral offset is a fraction of it."""
    return _uniform(rng, preset.row_spacing_m)


def sample_camera(
    preset: SynthPreset, rng: np.random.Generator, size: tuple[int, int], row_spacing_m: float
) -> PinholeCamera:
    """Draw a camera; the focal length comes from the horizontal field of view, lengthened where needed
    so that tall images do not see under the camera."""
    width, height = size
    hfov = math.radians(_uniform(rng, preset.hfov_deg))
    focal = (width / 2.0) / math.tan(hfov / 2.0)
    focal = max(focal, (height / 2.0) / math.tan(math.radians(_MAX_HALF_VFOV_DEG)))
    half_vfov = math.degrees(math.atan((height / 2.0) / focal))
    pitch = min(_uniform(rng, preset.pitch_deg), _MAX_DOWN_DEG - half_vfov)
    slope_deg = _uniform(rng, preset.ground_slope_deg)
    slope_dir = rng.uniform(0.0, 2.0 * math.pi)
    slope = math.tan(math.radians(slope_deg))
    return PinholeCamera(
        width=width,
        height=height,
        focal_px=focal,
        height_m=_uniform(rng, preset.camera_height_m),
        pitch_deg=pitch,
        roll_deg=_uniform(rng, preset.roll_deg),
        yaw_deg=_uniform(rng, preset.yaw_deg),
        lateral_offset_m=_uniform(rng, preset.lateral_offset_frac) * row_spacing_m,
        ground_slope=(slope * math.cos(slope_dir), slope * math.sin(slope_dir)),
    )


def _choose(rng: np.random.Generator, names: tuple[str, ...], weights: tuple[float, ...]) -> str:
    w = np.asarray(weights, dtype=np.float64)
    return names[int(rng.choice(len(names), p=w / w.sum()))]


def sample_scene(
    preset: SynthPreset, rng: np.random.Generator, camera: PinholeCamera, row_spacing_m: float
) -> SceneParams:
    """Draw the rows (as many as fill the view) and what grows between them."""
    spacing = row_spacing_m
    shape = _choose(rng, SHAPES, preset.shape_weights)
    curvature = 0.0
    amplitude, wavelength, phase = 0.0, 1.0, 0.0
    max_curvature = 0.0
    if shape == "arc":
        radius = max(_uniform(rng, preset.arc_radius_m), _MIN_RADIUS_M)
        curvature = float(rng.choice([-1.0, 1.0])) / radius
        max_curvature = abs(curvature)
    elif shape == "sine":
        wavelength = _uniform(rng, preset.sine_wavelength_m)
        # Keep the sinusoid gentle whatever the ranges say: a radius of curvature of at least
        # _MIN_RADIUS_M, as on contour-planted fields, and a heading change of at most ~20 degrees.
        w = 2.0 * math.pi / wavelength
        amplitude = min(_uniform(rng, preset.sine_amplitude_m), 1.0 / (_MIN_RADIUS_M * w * w), 0.35 / w)
        phase = float(rng.uniform(0.0, 2.0 * math.pi))
        max_curvature = amplitude * (2.0 * math.pi / wavelength) ** 2

    # Enough rows to fill the view out to the render distance, but never so far out that an offset
    # curve bends much more than the reference (|d| well inside the radius of curvature; beyond it
    # offset curves fold over themselves). Further out the canopy painter tints the ground anyway.
    half_angle = math.atan((camera.width / 2.0) / camera.focal_px) + math.radians(abs(camera.yaw_deg) + 5.0)
    half_width = _RENDER_DISTANCE_M * math.tan(min(half_angle, math.radians(80.0))) + abs(
        camera.lateral_offset_m
    )
    if max_curvature > 0.0:
        half_width = min(half_width, 0.5 / max_curvature)
    per_side = max(2, min(100, math.ceil(half_width / spacing)))
    jitter = _uniform(rng, preset.row_jitter_m)
    k = np.arange(-per_side, per_side, dtype=np.float64)
    offsets = (
        (k + 0.5) * spacing + rng.normal(0.0, jitter, size=k.size) if jitter > 0 else (k + 0.5) * spacing
    )
    offsets = np.sort(offsets)

    gaps: list[tuple[int, float, float]] = []
    if rng.random() < preset.gap_prob:
        rate = _uniform(rng, preset.gap_rate_per_m)
        rows = np.repeat(np.arange(offsets.size), rng.poisson(rate * _GAP_HORIZON_M, size=offsets.size))
        starts = rng.uniform(-1.0, _GAP_HORIZON_M, size=rows.size)
        ends = starts + rng.uniform(*preset.gap_length_m, size=rows.size)
        gaps = [(int(r), float(a), float(b)) for r, a, b in zip(rows, starts, ends, strict=True)]

    weeds = _uniform(rng, preset.weed_density_per_m2) if rng.random() < preset.weed_prob else 0.0
    residue = _uniform(rng, preset.residue_density_per_m2) if rng.random() < preset.residue_prob else 0.0
    shadows = round(_uniform(rng, preset.shadow_count)) if rng.random() < preset.shadow_prob else 0
    px = camera.width / 640.0
    scene = SceneParams(
        shape=shape,
        curvature_per_m=curvature,
        sine_amplitude_m=amplitude,
        sine_wavelength_m=wavelength,
        sine_phase=phase,
        row_spacing_m=spacing,
        row_offsets_m=tuple(float(d) for d in offsets),
        crop_kind=str(rng.choice(list(preset.crop_kinds))),
        plant_spacing_m=_uniform(rng, preset.plant_spacing_m),
        plant_radius_m=_uniform(rng, preset.plant_radius_m),
        plant_height_m=_uniform(rng, preset.plant_height_m),
        plant_size_jitter=_uniform(rng, preset.plant_size_jitter),
        missing_plant_prob=_uniform(rng, preset.missing_plant_prob),
        gaps=tuple(gaps),
        weed_density_per_m2=weeds,
        weed_reach_m=(float(preset.weed_reach_m[0]), float(preset.weed_reach_m[1])),
        residue_density_per_m2=residue,
        shadow_count=int(shadows),
        shadow_strength=_uniform(rng, preset.shadow_strength),
        max_gt_distance_m=_uniform(rng, preset.max_gt_distance_m),
        render_distance_m=_RENDER_DISTANCE_M,
        min_row_separation_px=preset.min_row_separation_px * px,
        horizon_margin_px=preset.horizon_margin_frac * camera.height,
        min_row_extent_px=preset.min_row_extent_frac * camera.height,
    )
    return scene


def _jitter_rgb(rng: np.random.Generator, base: RGB, spread: float) -> RGB:
    gain = rng.uniform(1.0 - spread, 1.0 + spread)
    tint = rng.uniform(1.0 - spread / 2, 1.0 + spread / 2, size=3)
    return tuple(float(np.clip(c * gain * t, 0, 255)) for c, t in zip(base, tint, strict=True))


def sample_look(preset: SynthPreset, rng: np.random.Generator) -> LookParams:
    """Draw colours and image-formation nuisances."""
    soils = [(118.0, 92.0, 68.0), (150.0, 128.0, 100.0), (88.0, 66.0, 50.0), (135.0, 105.0, 78.0)]
    soil = soils[int(rng.integers(len(soils)))]
    crop = _jitter_rgb(rng, (70.0, 125.0, 45.0), 0.18)
    blur = rng.random() < preset.blur_prob
    motion = _uniform(rng, preset.motion_blur_px) if blur and rng.random() < 0.6 else 0.0
    defocus = _uniform(rng, preset.defocus_sigma_px) if blur and motion == 0.0 else 0.0
    wb = rng.uniform(0.92, 1.08, size=3)
    return LookParams(
        soil_rgb=_jitter_rgb(rng, soil, 0.12),
        soil_contrast=float(rng.uniform(0.12, 0.3)),
        moisture=float(rng.uniform(0.0, 0.25)),
        crop_rgb=crop,
        weed_rgb=_jitter_rgb(rng, (95.0, 135.0, 55.0), 0.2),
        straw_rgb=_jitter_rgb(rng, (182.0, 166.0, 124.0), 0.1),
        sky_rgb=_jitter_rgb(rng, (110.0, 150.0, 210.0), 0.15),
        haze_rgb=_jitter_rgb(rng, (205.0, 212.0, 220.0), 0.06),
        treeline=bool(rng.random() < 0.6),
        visibility_m=float(rng.uniform(150.0, 600.0)),
        exposure=_uniform(rng, preset.exposure),
        white_balance=(float(wb[0]), float(wb[1]), float(wb[2])),
        vignette=float(rng.uniform(0.0, 0.35)),
        motion_blur_px=motion,
        motion_blur_angle_deg=float(rng.uniform(-180.0, 180.0)),
        defocus_sigma_px=defocus,
        noise_sigma=_uniform(rng, preset.noise_sigma),
        jpeg_quality=round(_uniform(rng, preset.jpeg_quality)),
    )
