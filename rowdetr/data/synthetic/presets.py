"""Presets: the parameter ranges a synthetic field is drawn from.

A preset holds ranges, never values: `generate` draws one camera, one scene and one look from it
per seed. Each range is a (low, high) pair sampled uniformly; a probability says how often a
nuisance (weeds, gaps, residue, shadows, blur) is present at all, so a preset can mix clean and
messy images. Lengths are metres, angles degrees, pixel sizes are for a 640-px-wide image and
scale with the width (so one scene rendered at two sizes has the same ground truth, scaled).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

Range = tuple[float, float]


@dataclass(frozen=True)
class SynthPreset:
    """Every parameter range of one kind of synthetic field image."""

    name: str
    # camera
    camera_height_m: Range = (0.6, 1.6)
    pitch_deg: Range = (15.0, 45.0)  # downwards from the horizontal
    roll_deg: Range = (-2.0, 2.0)
    yaw_deg: Range = (-4.0, 4.0)  # camera heading relative to the rows
    hfov_deg: Range = (60.0, 90.0)
    lateral_offset_frac: Range = (-0.35, 0.35)  # camera position between two rows, in row spacings
    ground_slope_deg: Range = (0.0, 0.0)  # tilt of the ground plane (random direction)
    # rows
    shape_weights: tuple[float, float, float] = (1.0, 0.0, 0.0)  # straight, circular arc, sinusoid
    arc_radius_m: Range = (25.0, 80.0)
    sine_amplitude_m: Range = (0.3, 1.5)  # clipped so the radius of curvature stays >= 25 m
    sine_wavelength_m: Range = (20.0, 45.0)
    row_spacing_m: Range = (0.45, 0.76)
    row_jitter_m: Range = (0.0, 0.02)  # std of each row's lateral offset from the regular grid
    # plants
    crop_kinds: tuple[str, ...] = ("corn", "broadleaf")
    plant_spacing_m: Range = (0.12, 0.25)
    plant_radius_m: Range = (0.10, 0.22)  # leaf reach from the stem
    plant_height_m: Range = (0.03, 0.15)  # height of the highest leaf attachment
    plant_size_jitter: Range = (0.1, 0.25)  # relative std of plant size
    missing_plant_prob: Range = (0.0, 0.03)
    gap_prob: float = 0.0  # probability that an image has gaps (missing stretches) in its rows
    gap_rate_per_m: Range = (0.02, 0.08)  # gaps per metre of row
    gap_length_m: Range = (0.3, 2.0)
    # clutter between the rows
    weed_prob: float = 0.0
    weed_density_per_m2: Range = (0.5, 3.0)
    weed_reach_m: Range = (0.02, 0.08)  # leaf reach of single weeds, drawn per weed
    residue_prob: float = 0.0
    residue_density_per_m2: Range = (5.0, 40.0)
    shadow_prob: float = 0.0
    shadow_count: Range = (1.0, 3.0)
    shadow_strength: Range = (0.3, 0.55)  # fraction of light removed
    # image formation
    exposure: Range = (0.85, 1.15)
    blur_prob: float = 0.2
    motion_blur_px: Range = (1.0, 4.0)
    defocus_sigma_px: Range = (0.3, 1.0)
    noise_sigma: Range = (1.0, 4.0)  # grey levels
    jpeg_quality: Range = (70.0, 95.0)
    # ground truth
    max_gt_distance_m: Range = (12.0, 20.0)
    min_row_separation_px: float = 6.0  # stop a row where a neighbour comes closer than this
    horizon_margin_frac: float = 0.02  # ... or where it gets closer than this × H to the horizon
    min_row_extent_frac: float = 0.10  # drop rows whose vertical extent is below this × H


_EASY = SynthPreset(
    name="easy",
    roll_deg=(-1.0, 1.0),
    yaw_deg=(-3.0, 3.0),
    plant_radius_m=(0.14, 0.24),
    plant_height_m=(0.02, 0.08),
    plant_size_jitter=(0.05, 0.15),
    missing_plant_prob=(0.0, 0.0),
    blur_prob=0.0,
    noise_sigma=(1.0, 2.5),
    jpeg_quality=(85.0, 95.0),
)

_CURVED = replace(
    _EASY,
    name="curved",
    shape_weights=(0.0, 0.5, 0.5),
    missing_plant_prob=(0.0, 0.02),
    blur_prob=0.1,
)

_WEEDY = SynthPreset(
    name="weedy",
    plant_radius_m=(0.10, 0.20),
    missing_plant_prob=(0.02, 0.08),
    gap_prob=1.0,
    weed_prob=1.0,
    weed_density_per_m2=(3.0, 10.0),
    weed_reach_m=(0.02, 0.12),
    residue_prob=1.0,
    shadow_prob=1.0,
    blur_prob=0.3,
    noise_sigma=(2.0, 5.0),
    jpeg_quality=(60.0, 90.0),
)

_MIXED = SynthPreset(
    name="mixed",
    roll_deg=(-3.0, 3.0),
    yaw_deg=(-6.0, 6.0),
    ground_slope_deg=(0.0, 3.0),
    shape_weights=(0.5, 0.25, 0.25),
    arc_radius_m=(25.0, 120.0),
    plant_radius_m=(0.08, 0.25),
    plant_height_m=(0.02, 0.2),
    missing_plant_prob=(0.0, 0.08),
    gap_prob=0.5,
    weed_prob=0.5,
    weed_density_per_m2=(0.5, 8.0),
    weed_reach_m=(0.02, 0.12),
    residue_prob=0.4,
    shadow_prob=0.4,
    exposure=(0.7, 1.3),
    blur_prob=0.35,
    noise_sigma=(1.0, 6.0),
    jpeg_quality=(50.0, 95.0),
)

PRESETS: dict[str, SynthPreset] = {p.name: p for p in (_EASY, _CURVED, _WEEDY, _MIXED)}


def get_preset(preset: str | SynthPreset) -> SynthPreset:
    """A preset by name (or the preset itself), with a message listing the known names."""
    if isinstance(preset, SynthPreset):
        return preset
    try:
        return PRESETS[preset]
    except KeyError:
        raise KeyError(f"unknown synthetic preset {preset!r}; known: {', '.join(PRESETS)}") from None


__all__ = ["PRESETS", "Range", "SynthPreset", "get_preset"]
