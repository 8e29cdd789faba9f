"""The synthetic field generator: geometry of the ground truth, determinism, presets, files.

Geometry is checked against the camera model, not against pixels: the labels must be exact
projections of the planted rows, cut where the spec says, whatever the renderer draws.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from rowdetr.data.camera import PinholeCamera
from rowdetr.data.labels import read_labels
from rowdetr.data.synthetic import (
    PRESETS,
    generate,
    ground_truth_rows,
    sample_parameters,
    write_dataset,
)
from rowdetr.data.synthetic.canopy import row_coordinates
from rowdetr.data.synthetic.scene import RowField
from rowdetr.geometry import clip_polyline
from rowdetr.visualize import draw_rows

SIZE = (640, 384)
GEOMETRY_SEEDS = range(40)  # ground truth only: a few ms each


def _scenes(preset: str, seeds=GEOMETRY_SEEDS, size=SIZE):
    for seed in seeds:
        camera, scene, _, _ = sample_parameters(preset, seed, size)
        yield seed, camera, scene, ground_truth_rows(camera, scene)


def _line_fit(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total least squares line: (centroid, unit normal)."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre)
    return centre, vt[1]


def _x_at(row: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x of a row (y strictly decreasing along it) at image rows y."""
    return np.interp(y, row[::-1, 1], row[::-1, 0])


# --- the camera ---------------------------------------------------------------------------------


def test_camera_projects_the_optical_axis_to_the_principal_point_and_puts_the_horizon_where_pitch_says():
    cam = PinholeCamera(width=640, height=384, focal_px=400.0, height_m=1.0, pitch_deg=30.0)
    ahead = cam.center + 5.0 * cam.R[2]  # 5 m along the optical axis
    uv, depth = cam.project(ahead)
    assert np.allclose(uv, [cam.cx, cam.cy])
    assert depth == pytest.approx(5.0)
    # Level ground, no roll: the horizon is the image row f·tan(pitch) above the centre.
    horizon_y = cam.cy - 400.0 * math.tan(math.radians(30.0))
    assert cam.below_horizon_px(np.array([100.0, horizon_y])) == pytest.approx(0.0, abs=1e-9)
    assert cam.below_horizon_px(np.array([0.0, horizon_y + 10.0])) == pytest.approx(10.0)
    # The ground homography and its inverse agree with projecting 3-D points.
    pts = np.array([[0.3, 2.0, 0.0], [-1.0, 7.5, 0.0]])
    uv, _ = cam.project(pts)
    h = cam.ground_to_image @ np.array([[0.3, 2.0, 1.0], [-1.0, 7.5, 1.0]]).T
    assert np.allclose((h[:2] / h[2]).T, uv)
    back = cam.image_to_ground @ np.vstack([uv.T, np.ones(2)])
    assert np.allclose((back[:2] / back[2]).T, pts[:, :2])


# --- ground truth geometry ----------------------------------------------------------------------


def test_clipping_interpolates_the_border_crossings_and_keeps_the_longest_piece():
    # Enters through the bottom edge (y = 99) and leaves through the right edge (x = 199), then a
    # shorter piece re-enters through the right edge.
    line = np.array([[100.0, 120.0], [150.0, 60.0], [250.0, 40.0], [190.0, 30.0], [260.0, 20.0]])
    piece = clip_polyline(line, 200, 100)
    assert np.allclose(piece[0], [100.0 + 50.0 * 21.0 / 60.0, 99.0])
    assert np.allclose(piece[1], [150.0, 60.0])
    assert np.allclose(piece[-1], [199.0, 60.0 - 20.0 * 49.0 / 100.0])
    assert clip_polyline(line + 1000.0, 200, 100) is None


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_ground_truth_lies_in_the_image_ordered_from_the_camera(preset):
    width, height = SIZE
    counts = []
    for _, camera, scene, rows in _scenes(preset):
        counts.append(len(rows))
        for row in rows:
            assert row.dtype == np.float64
            assert row.ndim == 2
            assert row.shape[1] == 2
            assert len(row) >= 8
            assert np.isfinite(row).all()
            assert (row[:, 0] >= 0).all()
            assert (row[:, 0] <= width - 1).all()
            assert (row[:, 1] >= 0).all()
            assert (row[:, 1] <= height - 1).all()
            # λ = 0 is the camera end: y falls along the row, the first point is the lowest.
            assert (np.diff(row[:, 1]) < 0).all()
            assert row[:, 1].max() - row[:, 1].min() >= scene.min_row_extent_px
            # Below the horizon by the margin.
            assert camera.below_horizon_px(row).min() >= scene.horizon_margin_px - 1e-6
    assert min(counts) >= 2, counts
    assert np.mean(counts) >= 5, counts


@pytest.mark.parametrize("preset", ["curved", "mixed"])
def test_ground_truth_points_are_exact_projections_of_the_planted_rows(preset):
    """Back-project each label point to the ground, find the row point (t, d_k) it belongs to, project
    that exactly: the two must agree to a small fraction of a pixel (interpolated border crossings
    and resampling included)."""
    worst = 0.0
    for _, camera, scene, rows in _scenes(preset, range(15)):
        field = RowField(scene)
        for row in rows:
            h = camera.image_to_ground @ np.vstack([row.T, np.ones(len(row))])
            X, Y = h[0] / h[2], h[1] / h[2]
            d, t = row_coordinates(scene, X, Y)
            k = int(np.argmin(np.abs(field.offsets - np.median(d))))
            exact, _ = camera.project(field.points_3d(camera, t, field.offsets[[k]])[0])
            worst = max(worst, float(np.abs(exact - row).max()))
    assert worst < 0.1


def test_straight_rows_meet_at_the_vanishing_point():
    checked = 0
    for preset in ("easy", "mixed"):  # mixed also tilts the ground
        for seed in range(12):
            sample = generate(preset, seed, SIZE)
            if not sample.straight:
                assert sample.vanishing_point is None
                continue
            cam = sample.camera
            # Independently of the labels: where a point far along a row direction projects.
            far = np.array([0.0, 1e7, cam.ground_slope[1] * 1e7]) + np.array([cam.lateral_offset_m, 0.0, 0.0])
            expected, depth = cam.project(far)
            assert depth > 0
            assert np.allclose(sample.vanishing_point, expected, atol=1e-2)
            for row in sample.rows:
                centre, normal = _line_fit(row)
                assert np.abs((row - centre) @ normal).max() < 0.05  # straight in the image
                assert abs((expected - centre) @ normal) < 2.0  # and through the vanishing point
                checked += 1
    assert checked >= 40


def test_adjacent_rows_never_cross_and_stop_before_they_crowd():
    for preset in sorted(PRESETS):
        for _, _, scene, rows in _scenes(preset, range(25)):
            for left, right in zip(rows[:-1], rows[1:], strict=True):
                lo = max(left[:, 1].min(), right[:, 1].min())
                hi = min(left[:, 1].max(), right[:, 1].max())
                if hi > lo:
                    y = np.linspace(lo, hi, 50)
                    assert (_x_at(right, y) - _x_at(left, y) > 0).all()
                # Closest approach between the two polylines, point to point (an upper bound on the
                # true distance, so allow for the sampling).
                gap = np.linalg.norm(left[:, None, :] - right[None, :, :], axis=-1).min()
                assert gap >= 0.7 * scene.min_row_separation_px


# --- presets ------------------------------------------------------------------------------------


def _max_deviation_from_chord(row: np.ndarray) -> float:
    a, b = row[0], row[-1]
    n = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
    return float(np.abs((row - a) @ n).max())


def test_each_preset_makes_its_kind_of_field():
    for seed, _, scene, rows in _scenes("easy", range(20)):
        assert scene.straight, seed
        assert not scene.gaps, seed
        assert scene.weed_density_per_m2 == 0, seed
        assert scene.residue_density_per_m2 == 0, seed
        assert [i for i, r in enumerate(rows) if _max_deviation_from_chord(r) >= 0.05] == [], seed
    curved = 0
    for _, _, scene, rows in _scenes("curved", range(20)):
        assert scene.shape in ("arc", "sine")
        curved += max(_max_deviation_from_chord(r) for r in rows) > 3.0
    assert curved >= 16  # a few views are too short or steep for a curve to show
    for seed, _, scene, _ in _scenes("weedy", range(10)):
        assert scene.weed_density_per_m2 >= 3, seed
        assert scene.residue_density_per_m2 > 0, seed
        assert scene.gaps, seed
        assert scene.shadow_count >= 1, seed
    shapes = {scene.shape for _, _, scene, _ in _scenes("mixed", range(40))}
    assert shapes == {"straight", "arc", "sine"}


# --- images, determinism, files -----------------------------------------------------------------


def test_same_seed_same_sample_other_seed_other_sample():
    a, b, c = generate("mixed", 5), generate("mixed", 5), generate("mixed", 6)
    assert a.image.tobytes() == b.image.tobytes()
    assert len(a.rows) == len(b.rows)
    assert [i for i, (p, q) in enumerate(zip(a.rows, b.rows, strict=True)) if not np.array_equal(p, q)] == []
    assert a.image.tobytes() != c.image.tobytes()
    assert len(a.rows) != len(c.rows) or any(
        not np.array_equal(p, q) for p, q in zip(a.rows, c.rows, strict=True)
    )


@pytest.mark.parametrize("size", [(320, 192), (333, 211), (384, 640), (1280, 720)])
def test_any_image_size_works(size):
    sample = generate("mixed", 3, size)
    width, height = size
    assert sample.image.shape == (height, width, 3)
    assert sample.image.dtype == np.uint8
    assert sample.rows
    for row in sample.rows:
        assert (row >= 0).all()
        assert (row[:, 0] <= width - 1).all()
        assert (row[:, 1] <= height - 1).all()


def test_images_look_like_a_field_rather_than_noise():
    """Not a pixel test, a sanity one: plants are green and sit on the labelled rows."""
    sample = generate("easy", 2)
    img = sample.image.astype(np.float64)
    greenness = img[..., 1] - 0.5 * (img[..., 0] + img[..., 2])
    mask = np.zeros(img.shape[:2], np.uint8)
    for row in sample.rows:
        cv2.polylines(mask, [np.round(row).astype(np.int32)], False, 1, 5)
    on_rows, off_rows = greenness[mask > 0].mean(), greenness[mask == 0].mean()
    assert on_rows > off_rows + 10


def test_write_dataset_round_trips_through_the_label_reader(tmp_path):
    paths = write_dataset("curved", count=3, seed=100, size=(320, 192), out_dir=tmp_path, progress=False)
    assert [p.name for p in paths] == [f"curved_{i:06d}.jpg" for i in range(3)]
    for i, path in enumerate(paths):
        image = cv2.imread(str(path))
        assert image.shape == (192, 320, 3)
        labels = read_labels(tmp_path / "labels" / f"curved_{i:06d}.json")
        assert labels.img_id == f"curved_{i:06d}"
        assert (labels.width, labels.height) == (320, 192)
        expected = generate("curved", 100 + i, (320, 192)).rows
        assert len(labels.rows) == len(expected)
        for got, want in zip(labels.rows, expected, strict=True):
            assert np.allclose(got.points, want, atol=1e-3)


def test_draw_rows_marks_each_row_and_its_camera_end_on_a_copy():
    image = np.zeros((100, 120, 3), np.uint8)
    rows = [np.array([[10.0, 90.0], [30.0, 10.0]]), np.array([[100.0, 95.0], [80.0, 5.0]])]
    out = draw_rows(image, rows, color=(255, 0, 0), thickness=1)
    assert image.max() == 0
    assert out.shape == image.shape
    assert out[90, 10, 0] == 255  # the dot
    assert out[50, 20, 0] > 0  # the line
    assert out[95, 100, 0] == 255
    assert (out[..., 1:] == 0).all()
