"""One synthetic field: the camera, the rows on the ground, and how the image will look.

Everything random about an image is drawn here, from a preset, before anything is rendered, so the
ground truth depends only on `CameraParams` + `SceneParams` and the tests can check it without pixels.

Rows are parallel curves on the ground. A reference curve c(t) starts at the world origin heading +Y
(forward); row k is the offset curve c(t) + d_k·n(t), with n the unit normal to the right and d_k the
row's lateral offset. Offset curves of a circle are concentric circles, so arcs stay exact; for
sinusoids the offset curve is the true parallel curve (not a shifted sinusoid), so neighbouring rows
keep their spacing everywhere, as planted rows do. t is arc length for straight rows and arcs and
the forward coordinate Y for sinusoids (they differ by a few per cent). "bend" rows (S-curves and
headland turns, see `bends`) are chains of lines and arcs, t their arc length.

The options that make images look like real fields (narrow rows, steep views, seedlings, bends, rows
that start ahead of the camera, tramlines, vehicle shadows, soils, casts) draw from streams of their
own, so presets that leave them off draw exactly the images they always did.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from rowdetr.data.camera import PinholeCamera
from rowdetr.data.synthetic import bends
from rowdetr.data.synthetic.presets import Range, SynthPreset

SHAPES = ("straight", "arc", "sine")
RGB = tuple[float, float, float]

# The highest pitch + half vertical field of view: the bottom of the image then looks a little behind
# the camera's foot, as a camera on a boom ahead of the vehicle does.
_MAX_DOWN_DEG = 100.0
_MAX_HALF_VFOV_DEG = 35.0
_RENDER_DISTANCE_M = 60.0  # rows are drawn this far; ground truth stops much earlier
_GAP_HORIZON_M = 35.0  # gaps further away are invisible, so none are drawn there
_MIN_RADIUS_M = 25.0  # sharpest bend of any arc or sinusoid (bends have their own radii)
_MIN_BEND_VIEW_M = 5.0  # views of less ground depth than this show no bend, so get none
_BEND_REACH = 0.85  # rows reach at most this share of a bend's radius to its inner side


@dataclass(frozen=True)
class VehicleShadow:
    """The shadow of the vehicle carrying the camera, laid on the ground from under the camera.

    Its outline is a union of boxes in a frame turned to the shadow's direction: with along and across
    the ground coordinates from (x0, 0) along and across it, box i covers across_lo < across <
    across_hi and along < along_end (so it reaches back under the vehicle).
    """

    x0: float  # lateral position of the vehicle (its shadow starts under the camera)
    direction: float  # radians from +Y towards +X: where the shadow points, away from the sun
    boxes: tuple[tuple[float, float, float], ...]  # (across_lo, across_hi, along_end) metres
    penumbra_m: float
    strength: float  # fraction of light removed in the umbra
    wave_m: float = 0.0  # the far edges wave by this much ...
    wave_per_m: float = 1.0  # ... at this angular frequency across the shadow
    wave_phase: float = 0.0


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
    bend_knots: bends.Knots = ()  # shape "bend": (t where a piece starts, its curvature)
    row_starts_m: tuple[float, ...] = ()  # per row: t where its plants begin (empty: behind the camera)
    unsown_rows: tuple[int, ...] = ()  # tramlines: rows never sown, so no plants and no ground truth
    ruts: tuple[tuple[float, float], ...] = ()  # wheel ruts along the rows: (offset d of centre, width)
    vehicle_shadow: VehicleShadow | None = None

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
    soil_texture: str = "plain"  # "plain", "cracked" (crack network) or "cloddy" (shaded clods)
    relief: float = 0.0  # strength of the crack or clod pattern
    relief_texel_m: float = 0.004  # its scale on the ground
    grain: float = 0.0  # strength of pixel-scale soil grain (drawn at full resolution)
    rut_darkness: float = 0.0  # light removed on compacted wheel ruts
    cast_rgb: RGB = (1.0, 1.0, 1.0)  # colour cast, a gain per channel on top of the white balance
    saturation: float = 1.0  # of the whole image, around its grey
    gamma: float = 1.0  # tone curve applied by the camera (< 1 lifts the mid-tones)
    shadow_rgb: RGB = (1.0, 1.0, 1.0)  # share of each channel a shadow removes (skylight is blue)


class RowField:
    """The geometry of the rows of a scene: points on row k at parameters t, in ground (X, Y)."""

    def __init__(self, scene: SceneParams):
        self.scene = scene
        self.offsets = np.asarray(scene.row_offsets_m, dtype=np.float64)  # (rows,)

    def reference(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reference curve points (n, 2) and unit right normals (n, 2) at parameters t (n,)."""
        t = np.asarray(t, dtype=np.float64)
        s = self.scene
        if s.shape == "bend":
            return bends.reference(s.bend_knots, t)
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
        self, camera: PinholeCamera, t: np.ndarray, offsets: np.ndarray | None = None, height_m: float = 0.0
    ) -> np.ndarray:
        """The same points (rows, n, 3) lifted onto the ground plane, and `height_m` above it."""
        xy = self.points(t, offsets)
        z = camera.ground_z(xy[..., 0], xy[..., 1]) + height_m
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


def nearest_ground_t(camera: PinholeCamera) -> float:
    """The smallest forward coordinate Y of the ground the image shows (negative when the bottom edge
    looks behind the camera's foot): a linear-fractional function over the image is smallest at a
    corner, so the corners that see the ground tell."""
    w, h = camera.width - 0.5, camera.height - 0.5
    corners = np.array([[-0.5, -0.5], [w, -0.5], [-0.5, h], [w, h]])
    ground = corners[camera.below_horizon_px(corners) > 1.0]
    if ground.size == 0:
        return 0.0
    back = camera.image_to_ground @ np.vstack([ground.T, np.ones(len(ground))])
    return float((back[1] / back[2]).min())


def _visible_ground(camera: PinholeCamera, reach_m: float) -> np.ndarray:
    """Ground points (n, 2) seen on a coarse grid of the image, within reach_m of the camera's foot."""
    u, v = np.meshgrid(np.linspace(0, camera.width - 1, 7), np.linspace(0, camera.height - 1, 7))
    uv = np.column_stack([u.ravel(), v.ravel()])
    uv = uv[camera.below_horizon_px(uv) > 1.0]
    back = camera.image_to_ground @ np.vstack([uv.T, np.ones(len(uv))])
    xy = (back[:2] / back[2]).T
    near = np.hypot(xy[:, 0] - camera.lateral_offset_m, xy[:, 1]) <= reach_m
    return xy[near] if near.any() else xy[:1]


def _labelled_depth(preset: SynthPreset, camera: PinholeCamera) -> tuple[float, float]:
    """The stretch [near, far] of forward ground the image shows, up to where labels always reach."""
    near = max(0.0, nearest_ground_t(camera))
    far = float(_visible_ground(camera, 20.0 * camera.height_m)[:, 1].max())
    return near, max(near, min(far, preset.max_gt_distance_m[0]))


def _bend_knots(preset: SynthPreset, rng: np.random.Generator, camera: PinholeCamera) -> bends.Knots:
    """One arc (a headland turn) or two bending opposite ways (an S-curve), then straight again,
    beginning within the labelled part of the view."""
    near, far = _labelled_depth(preset, camera)
    start = near + _uniform(rng, preset.bend_start_frac) * (far - near)
    sign = float(rng.choice([-1.0, 1.0]))
    knots: list[tuple[float, float]] = []
    for _ in range(2 if rng.random() < preset.s_curve_prob else 1):
        radius = _uniform(rng, preset.bend_radius_m)
        angle = math.radians(_uniform(rng, preset.bend_angle_deg))
        knots.append((start, sign / radius))
        start, sign = start + angle * radius, -sign
    knots.append((start, 0.0))
    return tuple(knots)


def _row_starts(
    preset: SynthPreset, rng: np.random.Generator, camera: PinholeCamera, offsets: np.ndarray
) -> tuple[float, ...]:
    """Where each row's plants begin: along a field edge across the rows, a little ragged, somewhere
    in the nearer part of the view."""
    near = nearest_ground_t(camera)
    depth = min(6.0, float(_visible_ground(camera, 20.0 * camera.height_m)[:, 1].max()) - near)
    edge = near + _uniform(rng, preset.row_start_frac) * max(depth, 0.0)
    slope = math.tan(math.radians(_uniform(rng, preset.row_start_angle_deg)))
    ragged = _uniform(rng, preset.row_start_ragged_m)
    starts = edge + slope * (offsets - camera.lateral_offset_m) + rng.normal(0.0, ragged, offsets.size)
    return tuple(float(t) for t in starts)


def _tracks(
    preset: SynthPreset, rng: np.random.Generator, camera: PinholeCamera, offsets: np.ndarray, spacing: float
) -> tuple[tuple[tuple[float, float], ...], tuple[int, ...]]:
    """Wheel ruts (centre offset, width) of the vehicle's own pass and, often, of an earlier one, and
    the rows their tramlines leave unsown. Ruts run midway between rows, as wheels are set to the row
    spacing; narrow rows under a rut are not sown, as in cereal tramlines."""
    track = _uniform(rng, preset.track_width_m)
    width = _uniform(rng, preset.rut_width_m)
    centres = [camera.lateral_offset_m - track / 2, camera.lateral_offset_m + track / 2]
    if rng.random() < 0.5:  # the previous pass, a boom width to one side
        shift = float(rng.choice([-1.0, 1.0])) * rng.uniform(6.0, 24.0)
        centres += [c + shift for c in centres[:2]]
    ruts = tuple((float(round(c / spacing) * spacing), width) for c in centres)
    unsown = {int(k) for c, w in ruts for k in np.flatnonzero(np.abs(offsets - c) < w / 2)}
    return ruts, tuple(sorted(unsown))


def _vehicle_shadow(preset: SynthPreset, rng: np.random.Generator, camera: PinholeCamera) -> VehicleShadow:
    """The vehicle's shadow thrown ahead or aslant by a low sun behind it: body, cab and a mast,
    long enough to enter the view from the edge nearest the vehicle. Directions whose body would miss
    the view are drawn again (a few times), so that the shadow is seen."""
    x0 = camera.lateral_offset_m
    xy = _visible_ground(camera, 6.0 * camera.height_m)
    body = rng.uniform(1.8, 3.0)
    for _ in range(4):
        direction = rng.uniform(-math.radians(60.0), math.radians(60.0))
        s, c = math.sin(direction), math.cos(direction)
        along = (xy[:, 0] - x0) * s + xy[:, 1] * c
        across = (xy[:, 0] - x0) * c - xy[:, 1] * s
        lo, hi = float(along.min()), float(along.max())
        body_end = lo + rng.uniform(0.15, 0.7) * (hi - lo)
        if np.any((np.abs(across) < body / 2) & (along < body_end)):
            break
    cab = body * rng.uniform(0.35, 0.65)
    cab_x = rng.uniform(-0.5, 0.5) * (body - cab)
    cab_end = body_end + rng.uniform(0.1, 0.35) * (hi - lo)
    boxes = [(-body / 2, body / 2, body_end), (cab_x - cab / 2, cab_x + cab / 2, cab_end)]
    if rng.random() < 0.5:
        mast_x = rng.uniform(-body / 2, body / 2)
        mast = rng.uniform(0.04, 0.15)
        boxes.append((mast_x - mast / 2, mast_x + mast / 2, body_end + rng.uniform(0.3, 0.9) * (hi - lo)))
    return VehicleShadow(
        x0=x0,
        direction=float(direction),
        boxes=tuple((float(a), float(b), float(c)) for a, b, c in boxes),
        penumbra_m=float(rng.uniform(0.02, 0.1) * camera.height_m),
        strength=_uniform(rng, preset.vehicle_shadow_strength),
        wave_m=float(rng.uniform(0.0, 0.06) * (hi - lo)),
        wave_per_m=float(rng.uniform(1.5, 6.0)),
        wave_phase=float(rng.uniform(0.0, 2.0 * math.pi)),
    )


def sample_scene(
    preset: SynthPreset,
    rng: np.random.Generator,
    camera: PinholeCamera,
    row_spacing_m: float,
    extra: np.random.Generator | None = None,
) -> SceneParams:
    """Draw the rows (as many as fill the view) and what grows between them.

    extra: the stream the real-field layout options draw from (bends, row starts, tracks, vehicle
    shadow); without it they stay off."""
    spacing = row_spacing_m
    layout = extra.random(4) if extra is not None else np.ones(4)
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
    knots: bends.Knots = ()
    reach = 0.5
    if layout[0] < preset.bend_prob and np.ptp(_labelled_depth(preset, camera)) >= _MIN_BEND_VIEW_M:
        shape, curvature, amplitude, wavelength, phase = "bend", 0.0, 0.0, 1.0, 0.0
        knots = _bend_knots(preset, extra, camera)
        max_curvature, reach = bends.max_curvature(knots), _BEND_REACH

    # Enough rows to fill the view out to the render distance, but never so far out that an offset
    # curve bends much more than the reference (|d| well inside the radius of curvature; beyond it
    # offset curves fold over themselves). Further out the canopy painter tints the ground anyway.
    half_angle = math.atan((camera.width / 2.0) / camera.focal_px) + math.radians(abs(camera.yaw_deg) + 5.0)
    half_width = _RENDER_DISTANCE_M * math.tan(min(half_angle, math.radians(80.0))) + abs(
        camera.lateral_offset_m
    )
    if max_curvature > 0.0:
        half_width = min(half_width, reach / max_curvature)
    # At most 100 rows a side, or 25 m a side where rows are narrow (cereals seen from high up).
    per_side = max(2, min(max(100, math.ceil(25.0 / spacing)), math.ceil(half_width / spacing)))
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
    starts: tuple[float, ...] = ()
    if layout[1] < preset.row_start_prob:
        starts = _row_starts(preset, extra, camera, offsets)
    ruts: tuple[tuple[float, float], ...] = ()
    unsown: tuple[int, ...] = ()
    if layout[2] < preset.track_prob:
        ruts, unsown = _tracks(preset, extra, camera, offsets, spacing)
    vehicle = _vehicle_shadow(preset, extra, camera) if layout[3] < preset.vehicle_shadow_prob else None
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
        plant_spacing_m=min(_uniform(rng, preset.plant_spacing_m), preset.max_plant_spacing_rows * spacing),
        plant_radius_m=min(_uniform(rng, preset.plant_radius_m), preset.max_plant_radius_rows * spacing),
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
        bend_knots=knots,
        row_starts_m=starts,
        unsown_rows=unsown,
        ruts=ruts,
        vehicle_shadow=vehicle,
    )
    return scene


def _jitter_rgb(rng: np.random.Generator, base: RGB, spread: float) -> RGB:
    gain = rng.uniform(1.0 - spread, 1.0 + spread)
    tint = rng.uniform(1.0 - spread / 2, 1.0 + spread / 2, size=3)
    return tuple(float(np.clip(c * gain * t, 0, 255)) for c, t in zip(base, tint, strict=True))


# Base soil colours by kind, each jittered per image. "red" (tropical oxisols) is kept out of training.
SOIL_PALETTES: dict[str, tuple[RGB, ...]] = {
    "loam": ((118.0, 92.0, 68.0), (150.0, 128.0, 100.0), (88.0, 66.0, 50.0), (135.0, 105.0, 78.0)),
    "light": ((200.0, 162.0, 118.0), (210.0, 178.0, 135.0), (185.0, 150.0, 108.0), (215.0, 188.0, 150.0)),
    "grey": ((145.0, 125.0, 102.0), (160.0, 140.0, 115.0), (125.0, 108.0, 90.0)),
    "wet": ((72.0, 58.0, 47.0), (60.0, 50.0, 43.0), (86.0, 70.0, 56.0)),
    "red": ((155.0, 92.0, 68.0), (170.0, 106.0, 80.0), (135.0, 80.0, 60.0)),
}


def sample_look(preset: SynthPreset, rng: np.random.Generator) -> LookParams:
    """Draw colours and image-formation nuisances."""
    soils = SOIL_PALETTES["loam"]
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


def cast_gains(hue_deg: float, strength: float) -> RGB:
    """Per-channel gains of a colour cast of this hue (0 red, 120 green, 240 blue), mean gain 1."""
    h = math.radians(hue_deg)
    return tuple(1.0 + strength * math.cos(h - math.radians(a)) for a in (0.0, 120.0, 240.0))


def _desaturate(rgb: RGB, amount: float) -> RGB:
    grey = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]
    return tuple(grey + amount * (c - grey) for c in rgb)


def sample_field_look(preset: SynthPreset, rng: np.random.Generator, look: LookParams) -> LookParams:
    """The real-field look options on top of `sample_look`'s draw: soil kind and texture, crop
    chroma, casts, saturation, tone curve and bluish shadows. Options a preset leaves off keep the
    base look's values exactly."""
    u = rng.random(3)
    changes: dict[str, object] = {}
    if preset.soil_palettes:
        palette = preset.soil_palettes[int(u[0] * len(preset.soil_palettes))]
        colours = SOIL_PALETTES[palette]
        changes["soil_rgb"] = _jitter_rgb(rng, colours[int(rng.integers(len(colours)))], 0.08)
        if palette == "wet":
            changes["moisture"] = float(rng.uniform(0.15, 0.35))
        elif palette in ("light", "grey"):
            changes["moisture"] = float(rng.uniform(0.0, 0.12))
    weights = np.cumsum(preset.soil_texture_weights) / np.sum(preset.soil_texture_weights)
    texture = preset.soil_textures[int(np.searchsorted(weights, u[1], side="right"))]
    if texture != "plain":
        changes.update(
            soil_texture=texture,
            relief=_uniform(rng, preset.relief),
            relief_texel_m=float(rng.uniform(0.003, 0.006)),
        )
    if preset.grain[1] > 0:
        changes["grain"] = _uniform(rng, preset.grain)
    if preset.track_prob > 0:
        changes["rut_darkness"] = _uniform(rng, preset.rut_darkness)
    if preset.crop_saturation != (1.0, 1.0):
        changes["crop_rgb"] = _desaturate(look.crop_rgb, _uniform(rng, preset.crop_saturation))
    if u[2] < preset.cast_prob:
        changes["cast_rgb"] = cast_gains(_uniform(rng, preset.cast_hue_deg), _uniform(rng, preset.cast_strength))
    if preset.saturation != (1.0, 1.0):
        changes["saturation"] = _uniform(rng, preset.saturation)
    if preset.gamma != (1.0, 1.0):
        changes["gamma"] = _uniform(rng, preset.gamma)
    if preset.shadow_blue != (1.0, 1.0):
        blue = _uniform(rng, preset.shadow_blue)
        changes["shadow_rgb"] = (1.0, (1.0 + blue) / 2.0, blue)
    return replace(look, **changes) if changes else look
