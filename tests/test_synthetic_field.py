"""The real-field options of the synthetic generator (`field`, `heldout`): their ground truth stays
exact where plants are dense, rows stop short, views are steep or rows bend, and `heldout` draws
outside what training sees.

Where pixels matter the checks use the renderer's own crop-plant mask: the labels must run along
the plants it drew, and stop where they stop.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from rowdetr.data.synthetic import PRESETS, generate, ground_truth_rows, sample_parameters
from rowdetr.data.synthetic.canopy import row_coordinates
from rowdetr.data.synthetic.render import render
from rowdetr.data.synthetic.scene import RowField
from rowdetr.geometry import polyline_x_at_y

SIZE = (640, 384)
FIELD = PRESETS["field"]
# A field reduced to its rows: no clutter, plants dense along them, so that a row's line is covered
# by plants wherever it is planted.
_BARE = replace(
    FIELD,
    name="bare-rows",
    plain_prob=0.0,
    weed_prob=0.0,
    residue_prob=0.0,
    gap_prob=0.0,
    seedling_prob=0.0,
    plant_radius_m=(0.03, 0.05),
    plant_height_m=(0.01, 0.03),
    plant_spacing_m=(0.02, 0.03),
    missing_plant_prob=(0.0, 0.0),
    track_prob=0.0,
    bend_prob=0.0,
    row_start_prob=0.0,
    blur_prob=0.0,
)
DENSE = replace(
    _BARE,
    name="dense-rows",
    steep_view_prob=1.0,
    steep_camera_height_m=(2.4, 2.8),
    steep_pitch_deg=(60.0, 70.0),
    hfov_deg=(70.0, 80.0),
    narrow_rows_prob=1.0,
    narrow_row_spacing_m=(0.12, 0.16),
)
# Wide rows, so that no neighbour's leaves reach over a row's bare stretch. Dense plants merge into
# a painted band a little way off; sparse ones, a third of them missing, leave only the row's first
# plant to stand where its label begins.
SHORT = replace(_BARE, name="short-rows", narrow_rows_prob=0.0, row_start_prob=1.0, row_start_ragged_m=(0.1, 0.3))
SHORT_SPARSE = replace(SHORT, name="short-sparse-rows", plant_spacing_m=(0.15, 0.25), missing_plant_prob=(0.3, 0.3))


def _dilated(mask: np.ndarray, px: int) -> np.ndarray:
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel) > 0


def _along(row: np.ndarray, step: float = 1.0) -> np.ndarray:
    """Points every `step` pixels along a polyline."""
    seg = np.linalg.norm(np.diff(row, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(0.0, cum[-1], step)
    return np.stack([np.interp(s, cum, row[:, 0]), np.interp(s, cum, row[:, 1])], axis=-1)


def _hits(mask: np.ndarray, points: np.ndarray) -> np.ndarray:
    ij = np.round(points).astype(int)
    h, w = mask.shape
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    return mask[ij[ok, 1], ij[ok, 0]]


def _projected_row(camera, scene, row: int, t: np.ndarray) -> np.ndarray:
    """Pixels of row `row`'s planting line at parameters t, those in front of the camera."""
    field = RowField(scene)
    uv, depth = camera.project(field.points_3d(camera, t, field.offsets[[row]])[0])
    return uv[depth > 0.05]


# --- dense rows ---------------------------------------------------------------------------------


def test_dense_narrow_rows_are_labelled_along_their_plants_and_not_between_them():
    """20-30 rows across a steep view, 10-15 px apart at 320 px wide: every label runs over plant
    pixels, while the line halfway between two neighbouring labels does not."""
    for seed in range(3):
        sample = generate(DENSE, seed, SIZE, plant_mask=True)
        plants = _dilated(sample.plant_mask, 1)
        rows = sample.rows
        bottom = sorted(r[0, 0] for r in rows if r[0, 1] >= SIZE[1] - 1.5)
        assert len(rows) >= 20, (seed, len(rows))
        assert 8 <= np.median(np.diff(bottom)) / SIZE[0] * 320 <= 16, seed  # px apart at 320 wide
        on, between = [], []
        for left, right in zip(rows[:-1], rows[1:], strict=True):
            on.append(_hits(plants, _along(left)).mean())
            n = min(len(left), len(right))
            if n == len(left) == len(right) and abs(left[0, 1] - right[0, 1]) < 1.0:
                middle = 0.5 * (left + right)
                between.append(_hits(plants, _along(middle)).mean())
        assert np.median(on) >= 0.8, (seed, np.median(on))
        assert between, seed
        assert np.median(between) <= 0.5 * np.median(on), (seed, np.median(between), np.median(on))


# --- rows that stop short -----------------------------------------------------------------------


@pytest.mark.parametrize("preset", [SHORT, SHORT_SPARSE], ids=lambda p: p.name)
def test_rows_that_start_ahead_of_the_camera_are_labelled_from_their_first_plant(preset):
    """Where a field edge or an emergence gap leaves the near end of the rows bare, the label begins
    at the first plant (within its leaves' reach) and the planting line nearer the camera is bare."""
    checked = 0
    for seed in range(4):
        sample = generate(preset, seed, SIZE, plant_mask=True)
        camera, scene = sample.camera, sample.scene
        ys, xs = np.nonzero(sample.plant_mask)
        field = RowField(scene)
        reach = scene.plant_radius_m * math.exp(0.5)  # the largest plant's leaf reach
        for row in sample.rows:
            start = row[0]
            if start[1] >= SIZE[1] - 2 or start[0] <= 1 or start[0] >= SIZE[0] - 2:
                continue  # this row runs out of the image before its plants stop
            h = camera.image_to_ground @ np.array([start[0], start[1], 1.0])
            d, t = row_coordinates(scene, np.float32([h[0] / h[2]]), np.float32([h[1] / h[2]]))
            k = int(np.argmin(np.abs(field.offsets - d[0])))
            assert t[0] == pytest.approx(scene.row_starts_m[k], abs=0.01)
            # The first plant stands on the label's end: its leaves are within its reach of it.
            depth = float(camera.to_camera(field.points_3d(camera, t[:1], field.offsets[[k]])[0])[0, 2])
            reach_px = camera.focal_px * reach / depth
            assert np.hypot(xs - start[0], ys - start[1]).min() <= max(2.0, reach_px), (seed, start)
            # The planting line from 3 plant reaches to 1 m short of the start shows no plants.
            bare = _projected_row(camera, scene, k, np.linspace(t[0] - 1.0, t[0] - 3.0 * reach, 200))
            seen = _hits(_dilated(sample.plant_mask, 0), bare)
            if seen.size >= 10:
                assert seen.mean() <= 0.02, (seed, seen.mean())
            checked += 1
    assert checked >= 10


def test_tramlines_leave_rows_unsown_and_unlabelled():
    preset = replace(DENSE, name="tramlines", track_prob=1.0, track_width_m=(1.4, 1.6), rut_width_m=(0.4, 0.5))
    found = 0
    for seed in range(3):
        sample = generate(preset, seed, SIZE, plant_mask=True)
        camera, scene = sample.camera, sample.scene
        assert scene.unsown_rows, seed
        for k in scene.unsown_rows:
            line = _projected_row(camera, scene, k, np.linspace(0.0, 3.0, 400))
            inside = (line[:, 0] >= 0) & (line[:, 0] < SIZE[0]) & (line[:, 1] >= 0) & (line[:, 1] < SIZE[1])
            if inside.sum() < 50:
                continue
            found += 1
            assert _hits(sample.plant_mask, line).mean() <= 0.02, (seed, k)  # nothing grows there
            # ... and no label runs along it.
            for row in sample.rows:
                gaps = np.linalg.norm(row[:, None, :] - line[None, inside, :], axis=-1).min(axis=1)
                assert np.median(gaps) > 2.0, (seed, k)
    assert found >= 3


# --- steep views, bends -------------------------------------------------------------------------


def test_steep_views_without_a_horizon_are_labelled_from_the_bottom_edge_to_the_top_edge():
    """Pitched 60-85 degrees down the horizon is out of view: every row runs across the whole image,
    entering at the bottom (or a side) and leaving at the top (or a side), even where the bottom edge
    looks at the ground behind the camera's foot."""
    steep = replace(_BARE, name="steep", steep_view_prob=1.0, steep_pitch_deg=(60.0, 85.0))
    pitches, behind = [], 0
    width, height = SIZE
    for seed in range(30):
        camera, scene, _, _ = sample_parameters(steep, seed, SIZE)
        corners = np.array([[0.0, 0.0], [width - 1.0, 0.0]])
        assert (camera.below_horizon_px(corners) > 0).all(), seed  # the horizon is above the frame
        pitches.append(camera.pitch_deg)
        bottom = camera.image_to_ground @ np.array([camera.cx, height - 0.5, 1.0])
        behind += bottom[1] / bottom[2] < 0
        rows = ground_truth_rows(camera, scene)
        assert len(rows) >= 3, seed
        for row in rows:
            first, last = row[0], row[-1]
            on_side = lambda p: p[0] <= 0.5 or p[0] >= width - 1.5  # noqa: E731
            assert first[1] >= height - 1.5 or on_side(first), (seed, first)
            assert last[1] <= 0.5 or on_side(last), (seed, last)
    assert max(pitches) >= 78
    assert behind >= 3  # some bottom edges look behind the camera's foot, and are labelled too


def test_bends_are_exact_projections_and_turn_hard_in_the_far_field():
    bend = replace(FIELD, name="bends", bend_prob=1.0, steep_view_prob=0.0, row_start_prob=0.0)
    turned = shown = 0
    for seed in range(30):
        camera, scene, _, _ = sample_parameters(bend, seed, SIZE)
        if scene.shape != "bend":
            continue  # views too short to show a bend get none
        shown += 1
        field = RowField(scene)
        # Pieces join without a kink or a step: rows are planted as smooth curves.
        knots = np.array([t for t, _ in scene.bend_knots])
        before, n_before = field.reference(knots - 1e-4)
        after, n_after = field.reference(knots + 1e-4)
        assert np.abs(after - before).max() < 2.1e-4, seed
        assert np.abs(n_after - n_before).max() < 1e-4, seed
        worst = 0.0
        for row in ground_truth_rows(camera, scene):
            h = camera.image_to_ground @ np.vstack([row.T, np.ones(len(row))])
            d, t = row_coordinates(scene, (h[0] / h[2]).astype(np.float32), (h[1] / h[2]).astype(np.float32))
            k = int(np.argmin(np.abs(field.offsets - np.median(d))))
            exact, _ = camera.project(field.points_3d(camera, t, field.offsets[[k]])[0])
            worst = max(worst, float(np.abs(exact - row).max()))
            # How far the row's heading turns within the labelled stretch, on the ground.
            _, (a, b) = field.reference(np.array([t.min(), t.max()]))
            turn = math.degrees(abs(math.atan2(a[0] * b[1] - a[1] * b[0], a @ b)))
            turned += turn >= 20.0
        assert worst < 0.15, (seed, worst)
    assert shown >= 10
    assert turned >= 20


# --- held out -----------------------------------------------------------------------------------


def _cast_hue(gains: tuple[float, float, float]) -> float:
    """Hue (degrees) of a cast's gains, the inverse of scene.cast_gains."""
    r, g, b = (x - 1.0 for x in gains)
    x = r - 0.5 * (g + b)
    y = math.sqrt(3.0) / 2.0 * (g - b)
    return math.degrees(math.atan2(y, x)) % 360.0


def _inside(value: float, ranges: list[tuple[float, float]]) -> bool:
    return any(lo <= value <= hi for lo, hi in ranges)


def test_heldout_draws_outside_every_training_range():
    """Camera height, lens, row spacing, plant size, cast hue and soil of every `heldout` image lie
    outside what `field` and `mixed` train on."""
    train = [PRESETS["field"], PRESETS["mixed"]]
    heights = [r for p in train for r in (p.camera_height_m, p.steep_camera_height_m)]
    hfovs = [p.hfov_deg for p in train]
    spacings = [r for p in train for r in (p.row_spacing_m, p.narrow_row_spacing_m)]
    radii = [r for p in train for r in (p.plant_radius_m, p.seedling_radius_m)]
    hues = [p.cast_hue_deg for p in train if p.cast_prob > 0]
    assert not set(PRESETS["heldout"].soil_palettes) & {name for p in train for name in p.soil_palettes or ("loam",)}
    for seed in range(30):
        camera, scene, look, _ = sample_parameters("heldout", seed, SIZE)
        hfov = math.degrees(2.0 * math.atan(camera.width / 2.0 / camera.focal_px))
        assert not _inside(camera.height_m, heights), seed
        assert not _inside(hfov, hfovs), (seed, hfov)
        assert not _inside(scene.row_spacing_m, spacings), seed
        assert not _inside(scene.plant_radius_m, radii), seed
        assert not _inside(_cast_hue(look.cast_rgb), hues), seed
        # The cast is far stronger than the white balance jitter training sees (at most 8 %).
        assert max(look.cast_rgb) - min(look.cast_rgb) > 0.16, seed


# --- looks --------------------------------------------------------------------------------------


def _render(seed: int, **look_changes) -> np.ndarray:
    camera, scene, look, rng = sample_parameters("field", seed, (320, 192))
    scene_changes = look_changes.pop("scene", {})
    return render(camera, replace(scene, **scene_changes), replace(look, **look_changes), rng)


def test_soils_casts_exposure_and_the_vehicle_shadow_change_the_image_as_named():
    seed = 1
    neutral = {"grain": 0.0, "cast_rgb": (1.0, 1.0, 1.0), "saturation": 1.0}
    plain = _render(seed, soil_texture="plain", relief=0.0, **neutral)
    grey = cv2.cvtColor(plain, cv2.COLOR_RGB2GRAY)
    # Cracks and clods (at the strongest relief `field` draws) add detail at the pixel scale.
    strongest = FIELD.relief[1]
    for kind in ("cracked", "cloddy"):
        relief = _render(seed, soil_texture=kind, relief=strongest, **neutral)
        texture = [cv2.Laplacian(cv2.cvtColor(i, cv2.COLOR_RGB2GRAY), cv2.CV_64F).std() for i in (plain, relief)]
        assert texture[1] > 1.5 * texture[0], kind
    # A blue cast makes the image bluer than red, relative to the neutral one.
    blue = _render(seed, soil_texture="plain", relief=0.0, grain=0.0, cast_rgb=(0.85, 1.0, 1.15), saturation=1.0)
    ratio = lambda img: img[..., 2].mean() / max(img[..., 0].mean(), 1e-6)  # noqa: E731
    assert ratio(blue) > 1.15 * ratio(plain)
    # Over-exposure clips; lower saturation lowers HSV saturation.
    bright = _render(seed, soil_texture="plain", relief=0.0, grain=0.0, exposure=3.0, gamma=1.0, saturation=1.0)
    assert (bright.max(axis=2) >= 250).mean() > 0.3 > (plain.max(axis=2) >= 250).mean()
    dull = _render(seed, soil_texture="plain", relief=0.0, grain=0.0, cast_rgb=(1.0, 1.0, 1.0), saturation=0.4)
    sat = [np.median(cv2.cvtColor(i, cv2.COLOR_RGB2HSV)[..., 1]) for i in (plain, dull)]
    assert sat[1] < 0.6 * sat[0]
    assert grey.std() > 0  # not a blank frame
    # The vehicle's shadow darkens a region that reaches an image edge.
    for seed in range(40):
        camera, scene, look, rng = sample_parameters("field", seed, (320, 192))
        if scene.vehicle_shadow is not None:
            break
    camera, scene, look, _ = sample_parameters("field", seed, (320, 192))
    lit = render(camera, replace(scene, vehicle_shadow=None), look, sample_parameters("field", seed, (320, 192))[3])
    shaded = render(camera, scene, look, sample_parameters("field", seed, (320, 192))[3])
    darker = shaded.astype(float).sum(axis=2) < 0.8 * lit.astype(float).sum(axis=2)
    assert darker.mean() > 0.05
    edges = np.concatenate([darker[0], darker[-1], darker[:, 0], darker[:, -1]])
    assert edges.any()


def test_the_plant_mask_costs_no_draws_and_the_first_presets_leave_the_new_options_off():
    with_mask = generate("field", 11, (320, 192), plant_mask=True)
    without = generate("field", 11, (320, 192))
    assert with_mask.image.tobytes() == without.image.tobytes()
    assert with_mask.plant_mask.dtype == bool and with_mask.plant_mask.any()
    for name in ("easy", "curved", "weedy", "mixed"):
        for seed in range(10):
            _, scene, look, _ = sample_parameters(name, seed, SIZE)
            assert scene.shape != "bend" and not scene.row_starts_m and not scene.unsown_rows, (name, seed)
            assert not scene.ruts and scene.vehicle_shadow is None, (name, seed)
            assert (look.soil_texture, look.relief, look.grain) == ("plain", 0.0, 0.0), (name, seed)
            assert (look.cast_rgb, look.saturation, look.gamma) == ((1.0, 1.0, 1.0), 1.0, 1.0), (name, seed)


def test_rows_at_a_height_are_the_planting_lines_lifted_towards_the_same_vanishing_point():
    """The line plants show their row on: beside the planting line on a leaning row, meeting it at the VP."""
    sample = next(s for s in (generate("easy", seed) for seed in range(40)) if s.straight and len(s.rows) >= 4)
    assert [r.tolist() for r in sample.rows_at_height(0.0)] == [r.tolist() for r in sample.rows]

    lifted = sample.rows_at_height(0.15)
    vp = np.array(sample.vanishing_point)
    bottom_shift = []
    for row in lifted:
        direction = row[-1] - row[0]
        normal = np.array([-direction[1], direction[0]]) / np.linalg.norm(direction)
        assert abs(float((vp - row[0]) @ normal)) < 2.0, "a lifted straight row still runs to the vanishing point"
        near = row[len(row) // 4]  # a point of the near half, where the lift shows most
        crossings = np.concatenate([polyline_x_at_y(r, np.array([near[1]]))[0] for r in sample.rows])
        bottom_shift.append(float(np.nanmin(np.abs(crossings - near[0]))))
    assert max(bottom_shift) > 1.0, "the outer rows' visible lines lie beside their planting lines"
