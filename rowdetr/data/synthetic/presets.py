"""Presets: the parameter ranges a synthetic field is drawn from.

A preset holds ranges, never values: `generate` draws one camera, one scene and one look from it
per seed. Each range is a (low, high) pair sampled uniformly; a probability says how often a
nuisance (weeds, gaps, residue, shadows, blur) is present at all, so a preset can mix clean and
messy images. Lengths are metres, angles degrees, pixel sizes are for a 640-px-wide image and
scale with the width (so one scene rendered at two sizes has the same ground truth, scaled).

The options after "real fields" are what real crop-row photos show and the first presets lacked.
Some are sub-populations: with a probability an image draws, say, its pitch and camera height from
the steep ranges instead of the base ones (`draw_variant`), so one preset holds both kinds of view.
Every option defaults to off, and the older presets leave them off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

Range = tuple[float, float]


@dataclass(frozen=True)
class SynthPreset:
    """Every parameter range of one kind of synthetic field image."""

    name: str
    description: str = ""  # what the preset is for, shown with its name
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
    # Plants closer along a row than across, and narrower than the gap, keep rows readable: caps in
    # row spacings (none by default).
    max_plant_spacing_rows: float = math.inf
    max_plant_radius_rows: float = math.inf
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
    # real fields: sub-populations (probability, then the ranges that replace the base ones)
    plain_prob: float = 0.0  # share of images that take no sub-population: the base kind stays common
    steep_view_prob: float = 0.0  # camera pitched far down, high up: no horizon, many rows
    steep_pitch_deg: Range = (50.0, 85.0)  # capped so the bottom edge looks at most 10° behind the foot
    steep_camera_height_m: Range = (1.0, 2.8)
    narrow_rows_prob: float = 0.0  # drilled cereals, beet, vegetables
    narrow_row_spacing_m: Range = (0.1, 0.3)
    seedling_prob: float = 0.0  # just-emerged crops: a few pixels per plant, often sparse
    seedling_radius_m: Range = (0.012, 0.035)
    seedling_height_m: Range = (0.005, 0.03)
    seedling_spacing_m: Range = (0.03, 0.2)
    seedling_missing_prob: Range = (0.05, 0.4)
    # real fields: layout
    bend_prob: float = 0.0  # rows run straight, then bend hard: S-curves and headland turns
    bend_start_frac: Range = (0.2, 0.7)  # where it begins, as a share of the labelled depth in view
    bend_radius_m: Range = (9.0, 30.0)
    bend_angle_deg: Range = (25.0, 75.0)  # heading change of each arc
    s_curve_prob: float = 0.5  # of bends: a second arc bending back
    row_start_prob: float = 0.0  # rows start ahead of the camera (field end, emergence gap)
    row_start_frac: Range = (0.05, 0.5)  # share of the ground depth in view (up to 6 m) rows start at
    row_start_angle_deg: Range = (-25.0, 25.0)  # of the field edge, across the rows
    row_start_ragged_m: Range = (0.0, 0.4)  # std of each row's own start around the edge
    track_prob: float = 0.0  # wheel ruts of earlier passes, parallel to the rows
    track_width_m: Range = (1.4, 2.2)  # wheel centre to wheel centre
    rut_width_m: Range = (0.25, 0.5)
    rut_darkness: Range = (0.1, 0.3)
    vehicle_shadow_prob: float = 0.0  # the vehicle's own shadow, from an image edge
    vehicle_shadow_strength: Range = (0.35, 0.7)
    shadow_blue: Range = (1.0, 1.0)  # share of blue light shadows remove, relative to red (skylight)
    # real fields: soil, colour and exposure
    soil_palettes: tuple[str, ...] = ()  # names in scene.SOIL_PALETTES; empty: the first presets' loams
    soil_textures: tuple[str, ...] = ("plain",)  # "plain", "cracked", "cloddy"
    soil_texture_weights: tuple[float, ...] = (1.0,)  # how often each is drawn
    relief: Range = (0.15, 0.5)  # strength of cracks or clods where drawn
    grain: Range = (0.0, 0.0)  # pixel-scale soil grain
    crop_saturation: Range = (1.0, 1.0)  # crop colour's chroma, relative to the base green
    cast_prob: float = 0.0
    cast_hue_deg: Range = (0.0, 270.0)  # 0 red, 60 yellow, 120 green, 240 blue, 300 magenta
    cast_strength: Range = (0.03, 0.18)
    saturation: Range = (1.0, 1.0)
    gamma: Range = (1.0, 1.0)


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

# Training preset for real fields: `mixed`'s variety plus every real-field option. A fifth of its
# images take none of the sub-populations, so that `mixed`'s kind of view stays common and a model
# trained on `field` keeps working on `mixed`.
_FIELD = replace(
    _MIXED,
    name="field",
    description="training: real crop fields (narrow rows, steep views, seedlings, soils, casts) and mixed's variety",
    camera_height_m=(0.6, 2.0),
    pitch_deg=(18.0, 50.0),
    roll_deg=(-4.0, 4.0),
    yaw_deg=(-12.0, 12.0),
    hfov_deg=(55.0, 95.0),
    plant_radius_m=(0.05, 0.25),
    max_plant_spacing_rows=0.6,
    max_plant_radius_rows=0.4,
    missing_plant_prob=(0.0, 0.12),
    weed_prob=0.45,
    residue_prob=0.35,
    residue_density_per_m2=(5.0, 60.0),
    shadow_prob=0.35,
    shadow_strength=(0.3, 0.7),
    exposure=(0.7, 1.5),
    noise_sigma=(2.0, 8.0),
    plain_prob=0.2,
    steep_view_prob=0.8,
    narrow_rows_prob=0.75,
    seedling_prob=0.8,
    bend_prob=0.6,
    row_start_prob=0.25,
    track_prob=0.3,
    vehicle_shadow_prob=0.25,
    shadow_blue=(0.7, 0.95),
    soil_palettes=("loam", "light", "grey", "wet"),
    soil_textures=("plain", "cracked", "cloddy"),
    soil_texture_weights=(2.0, 1.0, 1.0),
    grain=(0.2, 0.6),
    crop_saturation=(0.4, 0.9),
    cast_prob=0.5,
    saturation=(0.85, 1.2),
    gamma=(0.7, 1.0),
)

# Evaluation only, never train on it: a realistic field whose settings lie outside every range that
# `field` and `mixed` train on, to measure how a model copes with the unseen. Out of range, and how:
#   camera_height_m and steep_camera_height_m 3.0-3.6 (training: at most 2.8): a high cab or mast;
#   hfov_deg 44-52 (training: at least 55): a narrow lens;
#   row_spacing_m 0.80-0.95 (training: 0.10-0.30 and 0.45-0.76): potatoes, cotton; no narrow rows;
#   plant_radius_m 0.27-0.34 (training: at most 0.25): plants near canopy closure, and taller
#   (plant_height_m 0.1-0.3, training at most 0.2); no seedlings;
#   a strong magenta cast, cast_hue_deg 285-345 at strength 0.12-0.22 (training: hues 0-270 and a
#   white balance jitter of at most 8 %): a camera without an infrared filter;
#   red tropical soil, palette "red" (no training preset uses it).
# The rest (pitch, roll, yaw, shapes, clutter, blur, noise) stays within the training ranges.
_HELDOUT = replace(
    _FIELD,
    name="heldout",
    description="evaluation only, never train on it: a realistic field outside every training range",
    camera_height_m=(3.0, 3.6),
    steep_camera_height_m=(3.0, 3.6),
    hfov_deg=(44.0, 52.0),
    row_spacing_m=(0.80, 0.95),
    steep_view_prob=0.4,
    narrow_rows_prob=0.0,
    plant_radius_m=(0.27, 0.34),
    plant_height_m=(0.1, 0.3),
    plant_spacing_m=(0.15, 0.3),
    seedling_prob=0.0,
    soil_palettes=("red",),
    soil_textures=("plain", "cloddy"),
    soil_texture_weights=(1.0, 1.0),
    cast_prob=1.0,
    cast_hue_deg=(285.0, 345.0),
    cast_strength=(0.12, 0.22),
)

PRESETS: dict[str, SynthPreset] = {p.name: p for p in (_EASY, _CURVED, _WEEDY, _MIXED, _FIELD, _HELDOUT)}


def draw_variant(preset: SynthPreset, rng: np.random.Generator) -> SynthPreset:
    """The preset one image draws from: the base ranges, with each sub-population's ranges swapped in
    with its probability. Always draws the same count of numbers from rng, whatever it picks."""
    plain, steep, narrow, seedling = rng.random(4)
    if plain < preset.plain_prob:
        return preset
    changes: dict[str, object] = {}
    if steep < preset.steep_view_prob:
        changes.update(pitch_deg=preset.steep_pitch_deg, camera_height_m=preset.steep_camera_height_m)
    if narrow < preset.narrow_rows_prob:
        changes.update(row_spacing_m=preset.narrow_row_spacing_m)
    if seedling < preset.seedling_prob:
        changes.update(
            plant_radius_m=preset.seedling_radius_m,
            plant_height_m=preset.seedling_height_m,
            plant_spacing_m=preset.seedling_spacing_m,
            missing_plant_prob=preset.seedling_missing_prob,
        )
    return replace(preset, **changes) if changes else preset


def get_preset(preset: str | SynthPreset) -> SynthPreset:
    """A preset by name (or the preset itself), with a message listing the known names."""
    if isinstance(preset, SynthPreset):
        return preset
    try:
        return PRESETS[preset]
    except KeyError:
        raise KeyError(f"unknown synthetic preset {preset!r}; known: {', '.join(PRESETS)}") from None


__all__ = ["PRESETS", "Range", "SynthPreset", "draw_variant", "get_preset"]
