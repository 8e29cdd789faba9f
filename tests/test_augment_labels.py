"""Augmentations and the data set's resize move the labels with the pixels.

Rows are rendered as thin bright lines on a dark image, straight from their labels (pixel centres
at integer coordinates, as OpenCV and numpy index them). After a transform of image and labels
together, the transformed label must still run along the bright pixels: bright where it is
sampled, and, on each image row it crosses, at the centre of the bright line's cross-section.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from rowdetr.data.augment import AugmentConfig, affine, hflip, random_affine_matrix, zoom_crop
from rowdetr.data.dataset import RowDataset, scan_dataset
from rowdetr.data.labels import ImageLabels, rows_from_polylines, write_labels
from rowdetr.geometry import RowCurve, polyline_x_at_y

BACKGROUND, PEAK = 20.0, 250.0
LINE_SIGMA_PX = 1.5  # the rendered rows' Gaussian cross-section
BRIGHT = 0.5  # a label point must sit where the line is at least this bright (0 = background, 1 = peak)


def crop_rows(width: int, height: int) -> list[np.ndarray]:
    """Four straight rows converging towards the top, like crop rows under a pitched camera; each
    a polyline of six points from near the bottom edge to near the top edge."""
    bottom = np.array([0.18, 0.4, 0.62, 0.84]) * width
    top = 0.5 * width + (bottom - 0.5 * width) * 0.45
    t = np.linspace(0.0, 1.0, 6)[:, None]
    return [np.column_stack([b + (a - b) * t[:, 0], (height - 4) + (3 - (height - 4)) * t[:, 0]])
            for b, a in zip(bottom, top, strict=True)]


def render(rows: list[np.ndarray], width: int, height: int) -> np.ndarray:
    """RGB uint8 image: each row a bright line with a Gaussian profile around its polyline."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    pixels = np.stack([xs.ravel(), ys.ravel()], axis=1)  # (N, 2) pixel centres
    nearest = np.full(len(pixels), np.inf)
    for row in rows:
        for a, b in zip(row[:-1], row[1:], strict=True):
            t = np.clip((pixels - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
            nearest = np.minimum(nearest, np.linalg.norm(pixels - (a + t[:, None] * (b - a)), axis=1))
    gray = BACKGROUND + (PEAK - BACKGROUND) * np.exp(-0.5 * (nearest / LINE_SIGMA_PX) ** 2)
    return np.repeat(np.round(gray).reshape(height, width, 1), 3, axis=2).astype(np.uint8)


def brightness(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear gray level at sub-pixel points (n, 2), as 0 (background) .. 1 (peak)."""
    gray = image.astype(np.float64).mean(axis=2)
    map_x = points[:, 0].astype(np.float32).reshape(1, -1)
    map_y = points[:, 1].astype(np.float32).reshape(1, -1)
    sampled = cv2.remap(gray.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR)[0]
    return (sampled - BACKGROUND) / (PEAK - BACKGROUND)


def along(polyline: np.ndarray, step_px: float = 1.0, margin_px: float = 3.0) -> np.ndarray:
    """Points every `step_px` along a polyline, leaving out `margin_px` at each end."""
    lengths = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(lengths)])
    s = np.arange(margin_px, arc[-1] - margin_px, step_px)
    return np.column_stack([np.interp(s, arc, polyline[:, 0]), np.interp(s, arc, polyline[:, 1])])


def centre_offsets(image: np.ndarray, xs_at_y: list[tuple[int, float]], half_window: int = 5) -> np.ndarray:
    """For each (image row y, label x there): the bright line's centroid on row y minus the label's x."""
    gray = image.astype(np.float64).mean(axis=2)
    height, width = gray.shape
    offsets = []
    for y, x in xs_at_y:
        lo, hi = round(x) - half_window, round(x) + half_window + 1
        if lo < 0 or hi > width or not 3 <= y < height - 3:
            continue  # the cross-section is cut by the border
        weight = np.clip(gray[y, lo:hi] - BACKGROUND, 0.0, None)
        offsets.append(float(weight @ np.arange(lo, hi) / weight.sum()) - x)
    return np.array(offsets)


def label_crossings(polyline: np.ndarray, height: int) -> list[tuple[int, float]]:
    ys = np.arange(height)
    xs = polyline_x_at_y(polyline, ys)[:, 0]
    return [(int(y), float(x)) for y, x in zip(ys, xs, strict=True) if np.isfinite(x)]


def assert_labels_on_rows(image: np.ndarray, labels: list[np.ndarray], tolerance_px: float, expected_rows: int):
    assert len(labels) == expected_rows, f"{len(labels)} rows survived the transform, expected {expected_rows}"
    for index, label in enumerate(labels):
        dimmest = brightness(image, along(label)).min()
        assert dimmest > BRIGHT, f"row {index}: the label leaves the row's pixels (brightness {dimmest:.2f})"
        offsets = centre_offsets(image, label_crossings(label, image.shape[0]))
        assert len(offsets) > 10, f"row {index}: too few image rows to compare on"
        assert abs(offsets.mean()) < tolerance_px, (
            f"row {index}: the label is {offsets.mean():+.3f} px off the row's centre on average")
        assert np.abs(offsets).max() < 2 * tolerance_px, (
            f"row {index}: the label is up to {np.abs(offsets).max():.3f} px off the row's centre")


W, H = 160, 96
ROWS = crop_rows(W, H)
IMAGE = render(ROWS, W, H)


def test_the_rendering_itself_puts_labels_on_rows():
    assert_labels_on_rows(IMAGE, ROWS, tolerance_px=0.05, expected_rows=4)
    dark = brightness(IMAGE, along(ROWS[0]) + [8.0, 0.0])  # 8 px beside a row: background
    assert dark.max() < 0.05


def test_horizontal_flip_moves_the_labels_with_the_pixels():
    image, labels = hflip(IMAGE, ROWS)
    assert_labels_on_rows(image, labels, tolerance_px=0.05, expected_rows=4)


@pytest.mark.parametrize(
    ("angle_deg", "scale", "shift"),
    [(6.0, 1.0, (0.0, 0.0)), (-6.0, 0.9, (5.0, -3.0)), (4.0, 1.15, (-9.0, 6.0)), (0.0, 1.3, (45.0, 0.0))],
)
def test_affine_warp_moves_the_labels_with_the_pixels(angle_deg, scale, shift):
    matrix = cv2.getRotationMatrix2D((W / 2, H / 2), angle_deg, scale)
    matrix[:, 2] += shift
    image, labels = affine(IMAGE, ROWS, matrix)
    # The last case pushes the rightmost row out of view: it is dropped, the others are clipped.
    assert_labels_on_rows(image, labels, tolerance_px=0.1, expected_rows=3 if scale > 1.2 else 4)


def test_random_affine_matrices_keep_labels_on_rows():
    rng = np.random.default_rng(5)
    for _ in range(5):
        matrix = random_affine_matrix(rng, W, H, AugmentConfig())
        image, labels = affine(IMAGE, ROWS, matrix)
        clipped = [label for label in labels if len(label) >= 2]
        assert_labels_on_rows(image, clipped, tolerance_px=0.1, expected_rows=len(clipped))


@pytest.mark.parametrize("factor", [1.0, 1.4, 2.0])
def test_a_zoom_crop_moves_the_labels_with_the_pixels(factor):
    config = AugmentConfig(zoom=1.0, zoom_range=(factor, factor))
    rng = np.random.default_rng(3)
    for _ in range(4):
        image, labels = zoom_crop(IMAGE, ROWS, rng, config)
        assert image.shape == (round(H / factor), round(W / factor), 3)
        # rows the window cuts to a corner leave too few whole cross-sections to compare on
        clipped = [label for label in labels
                   if len(centre_offsets(image, label_crossings(label, image.shape[0]))) > 10]
        assert clipped, "every row left the window"
        assert_labels_on_rows(image, clipped, tolerance_px=0.05, expected_rows=len(clipped))


@pytest.fixture(scope="module", params=[(320, 192), (400, 216)], ids=["2x", "2.5x2.25"])
def rendered_set(request, tmp_path_factory) -> Path:
    """A data set of one PNG larger than the tiny model's input (160x96), and its labels."""
    width, height = request.param
    folder = tmp_path_factory.mktemp("rendered")
    (folder / "images").mkdir()
    (folder / "labels").mkdir()
    rows = crop_rows(width, height)
    cv2.imwrite(str(folder / "images" / "r.png"), cv2.cvtColor(render(rows, width, height), cv2.COLOR_RGB2BGR))
    write_labels(folder / "labels" / "r.json", ImageLabels("r", width, height, rows_from_polylines(rows)))
    return folder


def dataset_sample(folder: Path, augment: AugmentConfig | None, epoch: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """The data set's image (H, W, 3) uint8 and its targets as pixel polylines at the input size."""
    dataset = RowDataset(scan_dataset(folder).samples, (W, H), degree=2, augment_config=augment, seed=0)
    dataset.set_epoch(epoch)
    tensor, targets = dataset[0]
    image = np.round(tensor.permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    polylines = [RowCurve(coeffs=c.double().numpy(), width=W, height=H).sample_px(200) for c in targets]
    return image, polylines


def test_the_data_sets_resize_moves_the_labels_with_the_pixels(rendered_set):
    image, targets = dataset_sample(rendered_set, augment=None, epoch=0)
    assert image.shape == (H, W, 3)
    assert_labels_on_rows(image, targets, tolerance_px=0.1, expected_rows=4)


@pytest.mark.parametrize(("flip", "epoch"), [(1.0, 0), (1.0, 1), (0.0, 2)])
def test_the_data_sets_flip_and_affine_move_the_targets_with_the_pixels(rendered_set, flip, epoch):
    geometric_only = AugmentConfig(flip=flip, affine=1.0, color=0, blur=0, noise=0, erase=0)
    image, targets = dataset_sample(rendered_set, augment=geometric_only, epoch=epoch)
    assert_labels_on_rows(image, targets, tolerance_px=0.1, expected_rows=len(targets))
    assert len(targets) >= 3


def test_the_data_sets_zoom_crops_the_photo_at_its_own_resolution(rendered_set):
    """A zoom of source ÷ input is a window of the photo's own pixels, not an enlarged blur of them."""
    source = cv2.cvtColor(cv2.imread(str(rendered_set / "images" / "r.png")), cv2.COLOR_BGR2RGB)
    factor = source.shape[1] / W
    zoom_only = dataclasses.replace(AugmentConfig.off(), zoom=1.0, zoom_range=(factor, factor))
    image, targets = dataset_sample(rendered_set, augment=zoom_only, epoch=0)
    windows = cv2.matchTemplate(source, image, cv2.TM_SQDIFF)
    if source.shape[0] / H == factor:  # a window of whole pixels only where both sides shrink alike
        assert windows.min() < 1e-3, "the zoomed image is not a window of the photo's own pixels"
    assert_labels_on_rows(image, targets, tolerance_px=0.1, expected_rows=len(targets))
    assert len(targets) >= 2
