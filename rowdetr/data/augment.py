"""Training augmentations that move the labels with the image.

Each works on an RGB uint8 image (H, W, 3) and the rows as pixel polylines. Geometric ones
(horizontal flip, affine) transform the polylines with the same matrix and clip them to the
image, so a row pushed half out of view keeps its visible part; photometric ones (colour,
blur, noise, erasing) leave the rows alone: a row hidden behind a leaf or a shadow is still a
row, and the model must learn to see through it. Written with OpenCV and numpy (kornia would
pull its own torch requirements and runs these no faster on a CPU).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from rowdetr.geometry import clip_polyline


@dataclass(frozen=True)
class AugmentConfig:
    flip: float = 0.5
    affine: float = 0.6
    max_rotation_deg: float = 6.0
    scale_range: tuple[float, float] = (0.9, 1.15)
    max_translate: float = 0.06  # fraction of the image size
    color: float = 0.8
    blur: float = 0.25
    noise: float = 0.3
    erase: float = 0.3
    # a crop of the photo at its own resolution, before it is resized to the model's input: a narrower
    # lens (and a shifted principal point) than the generator's, without the blur of enlarging
    zoom: float = 0.0
    zoom_range: tuple[float, float] = (1.0, 1.0)
    min_row_points: int = 3

    def __post_init__(self) -> None:
        if not 0 <= self.zoom <= 1:
            raise ValueError(f"zoom = {self.zoom!r}: the share of images zoomed, from 0 to 1")
        low, high = self.zoom_range
        if not 1 <= low <= high:
            raise ValueError(f"zoom_range = {list(self.zoom_range)!r}: two factors, 1 <= first <= second "
                             "(a window of the photo 1/z of its size)")

    @classmethod
    def off(cls) -> AugmentConfig:
        return cls(flip=0, affine=0, color=0, blur=0, noise=0, erase=0)


Rows = list[np.ndarray]


def hflip(image: np.ndarray, rows: Rows) -> tuple[np.ndarray, Rows]:
    width = image.shape[1]
    flipped = [np.column_stack([width - 1 - r[:, 0], r[:, 1]]) for r in rows]
    return np.ascontiguousarray(image[:, ::-1]), flipped


def affine(image: np.ndarray, rows: Rows, matrix: np.ndarray) -> tuple[np.ndarray, Rows]:
    """Warp by a 2×3 matrix; rows are transformed and clipped to the image (lost rows dropped)."""
    height, width = image.shape[:2]
    fill = tuple(int(c) for c in image.reshape(-1, 3).mean(axis=0))
    warped = cv2.warpAffine(image, matrix, (width, height), flags=cv2.INTER_LINEAR, borderValue=fill)
    moved: Rows = []
    for row in rows:
        points = row @ matrix[:, :2].T + matrix[:, 2]
        clipped = clip_polyline(points, width, height)
        if clipped is not None:
            moved.append(clipped)
    return warped, moved


def zoom_crop(image: np.ndarray, rows: Rows, rng: np.random.Generator,
              config: AugmentConfig) -> tuple[np.ndarray, Rows]:
    """A window 1/z of the image's width and height at a random place, z drawn from `zoom_range`:
    what a lens z times narrower would see. Rows are shifted and clipped to the window."""
    height, width = image.shape[:2]
    factor = rng.uniform(*config.zoom_range)
    crop_w, crop_h = max(1, round(width / factor)), max(1, round(height / factor))
    left, top = int(rng.integers(0, width - crop_w + 1)), int(rng.integers(0, height - crop_h + 1))
    moved: Rows = []
    for row in rows:
        clipped = clip_polyline(row - [left, top], crop_w, crop_h)
        if clipped is not None:
            moved.append(clipped)
    return np.ascontiguousarray(image[top : top + crop_h, left : left + crop_w]), moved


def random_affine_matrix(rng: np.random.Generator, width: int, height: int, config: AugmentConfig) -> np.ndarray:
    angle = rng.uniform(-config.max_rotation_deg, config.max_rotation_deg)
    scale = rng.uniform(*config.scale_range)
    matrix = cv2.getRotationMatrix2D((width / 2, height / 2), angle, scale)
    matrix[:, 2] += rng.uniform(-config.max_translate, config.max_translate, 2) * [width, height]
    return matrix


def color_jitter(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Brightness, contrast, saturation and a small hue shift: lighting and camera differences."""
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-6, 6)) % 180
    hsv[..., 1] *= rng.uniform(0.7, 1.3)
    out = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
    out = (out - out.mean()) * rng.uniform(0.75, 1.3) + out.mean() * rng.uniform(0.75, 1.25)
    return np.clip(out, 0, 255).astype(np.uint8)


def blur(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Defocus or motion blur (a robot driving over a bump)."""
    if rng.random() < 0.5:
        return cv2.GaussianBlur(image, (0, 0), rng.uniform(0.6, 1.8))
    length = int(rng.integers(3, 9))
    kernel = np.zeros((length, length), np.float32)
    kernel[length // 2, :] = 1.0 / length
    rotation = cv2.getRotationMatrix2D((length / 2 - 0.5, length / 2 - 0.5), rng.uniform(0, 180), 1.0)
    kernel = cv2.warpAffine(kernel, rotation, (length, length))
    return cv2.filter2D(image, -1, kernel / max(kernel.sum(), 1e-6))


def noise(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    sigma = rng.uniform(2, 10)
    return np.clip(image + rng.normal(0, sigma, image.shape), 0, 255).astype(np.uint8)


def erase(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Fill a random rectangle (2–12 % of the image) with noise: occlusion by leaves or debris."""
    height, width = image.shape[:2]
    area = rng.uniform(0.02, 0.12) * width * height
    aspect = np.exp(rng.uniform(np.log(0.4), np.log(2.5)))
    h = int(min(height, np.sqrt(area / aspect)))
    w = int(min(width, np.sqrt(area * aspect)))
    y, x = int(rng.integers(0, height - h + 1)), int(rng.integers(0, width - w + 1))
    out = image.copy()
    out[y : y + h, x : x + w] = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return out


def augment(image: np.ndarray, rows: Rows, rng: np.random.Generator, config: AugmentConfig) -> tuple[np.ndarray, Rows]:
    """Apply each augmentation with its probability; returns the new image and rows."""
    height, width = image.shape[:2]
    if rng.random() < config.flip:
        image, rows = hflip(image, rows)
    if rng.random() < config.affine:
        image, rows = affine(image, rows, random_affine_matrix(rng, width, height, config))
    if rng.random() < config.color:
        image = color_jitter(image, rng)
    if rng.random() < config.blur:
        image = blur(image, rng)
    if rng.random() < config.noise:
        image = noise(image, rng)
    if rng.random() < config.erase:
        image = erase(image, rng)
    rows = [r for r in rows if len(r) >= config.min_row_points]
    return image, rows
