"""A folder of labeled images as a training set: checked up front, so nothing fails mid-epoch.

Layout: `DIR/images/<stem>.{jpg,jpeg,png,bmp}` and `DIR/labels/<stem>.json` (reference format,
what `rowdetr synth` writes and the server exports). `scan_dataset` reads every label and
every image once before training starts: an unreadable image, a label file that does not
parse, an image whose size differs from its label, a row with too few points or with points
outside the image is an error naming the file, or, with `skip_bad`, a skipped sample that is
counted and listed. Training then only meets files already known to be good.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from rowdetr.data.augment import AugmentConfig, augment, zoom_crop
from rowdetr.data.labels import ImageLabels, LabelFileError, read_labels
from rowdetr.geometry import RowGeometryError, fit_row

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
# Label points may sit on the border (pixel centres run 0 .. W-1; editors allow W): one pixel of slack.
BORDER_TOLERANCE_PX = 1.0


class DatasetError(LabelFileError):
    """A training sample that cannot be used; names the file."""


@dataclass(frozen=True)
class SampleRecord:
    stem: str
    image_path: Path
    label_path: Path
    labels: ImageLabels


@dataclass
class DatasetScan:
    samples: list[SampleRecord] = field(default_factory=list)
    skipped: list[DatasetError] = field(default_factory=list)


def read_rgb(path: Path) -> np.ndarray:
    """An image file as RGB uint8 (H, W, 3); `DatasetError` when it cannot be decoded."""
    data = np.fromfile(str(path), dtype=np.uint8) if path.is_file() else None
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data is not None and data.size else None
    if image is None:
        raise DatasetError(path, "cannot read the image (missing, truncated or not an image)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def check_sample(image_path: Path, label_path: Path, degree: int) -> ImageLabels:
    labels = read_labels(label_path)
    image = read_rgb(image_path)
    height, width = image.shape[:2]
    if (labels.width, labels.height) != (width, height):
        raise DatasetError(
            label_path, f"says {labels.width}x{labels.height} but {image_path.name} is {width}x{height}"
        )
    for index, row in enumerate(labels.rows):
        outside = (
            (row.xs < -BORDER_TOLERANCE_PX)
            | (row.xs > width + BORDER_TOLERANCE_PX)
            | (row.ys < -BORDER_TOLERANCE_PX)
            | (row.ys > height + BORDER_TOLERANCE_PX)
        )
        if np.any(outside):
            i = int(np.argmax(outside))
            raise DatasetError(
                label_path,
                f"labels[{index}] point {i} ({row.xs[i]:g}, {row.ys[i]:g}) is outside the {width}x{height} image",
            )
        try:
            fit_row(row.points, width, height, degree)
        except RowGeometryError as error:
            raise DatasetError(label_path, f"labels[{index}]: {error}") from error
    return labels


def scan_dataset(folder: Path | str, degree: int = 2, skip_bad: bool = False) -> DatasetScan:
    folder = Path(folder)
    image_dir, label_dir = folder / "images", folder / "labels"
    if not image_dir.is_dir() or not label_dir.is_dir():
        raise DatasetError(folder, "a data set folder needs images/ and labels/ sub-folders")
    images = {p.stem: p for p in sorted(image_dir.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
    scan = DatasetScan()
    for label_path in sorted(label_dir.glob("*.json")):
        try:
            image_path = images.get(label_path.stem)
            if image_path is None:
                raise DatasetError(label_path, f"no image named {label_path.stem}.* in {image_dir}")
            labels = check_sample(image_path, label_path, degree)
            scan.samples.append(SampleRecord(label_path.stem, image_path, label_path, labels))
        except LabelFileError as error:
            if not skip_bad:
                raise
            scan.skipped.append(error if isinstance(error, DatasetError) else DatasetError(error.path, error.reason))
    if not scan.samples:
        raise DatasetError(folder, "no usable labeled images")
    return scan


def fit_targets(rows: list[np.ndarray], width: int, height: int, degree: int) -> torch.Tensor:
    """Normalized (n, 2, k+1) curves of the rows that can still be fitted after augmentation."""
    curves = []
    for row in rows:
        try:
            curves.append(fit_row(row, width, height, degree).coeffs)
        except RowGeometryError:
            continue  # an augmentation left too little of this row
    if not curves:
        return torch.zeros(0, 2, degree + 1)
    return torch.as_tensor(np.stack(curves), dtype=torch.float32)


class RowDataset(Dataset):
    """Samples as (image (3, H, W) float in [0, 1] at the model's input size, targets (n, 2, k+1))."""

    def __init__(
        self,
        samples: list[SampleRecord],
        input_size: tuple[int, int],
        degree: int = 2,
        augment_config: AugmentConfig | None = None,
        seed: int = 0,
    ):
        self.samples = samples
        self.input_size = input_size  # (W, H)
        self.degree = degree
        self.augment_config = augment_config
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.samples)

    def set_epoch(self, epoch: int) -> None:
        """Each epoch draws new augmentations, reproducibly (seed, epoch, index)."""
        self.epoch = epoch

    def load(self, index: int) -> tuple[np.ndarray, list[np.ndarray]]:
        """Sample `index` as an RGB image at its own size and its rows in pixels."""
        record = self.samples[index]
        return read_rgb(record.image_path), [r.points.copy() for r in record.labels.rows]

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        image, rows = self.load(index)
        rng = np.random.default_rng((self.seed, self.epoch, index))
        zoom = self.augment_config.zoom if self.augment_config is not None else 0.0
        if zoom > 0 and rng.random() < zoom:
            image, rows = zoom_crop(image, rows, rng, self.augment_config)
        # Resize first: augmenting at the model's (smaller) input size is several times cheaper.
        width, height = self.input_size
        source_h, source_w = image.shape[:2]
        if (source_w, source_h) != (width, height):
            image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
            # Pixel centres sit at integers (as in hflip and cv2.resize), so x maps to (x + ½)·s − ½.
            rows = [(r + 0.5) * [width / source_w, height / source_h] - 0.5 for r in rows]
        if self.augment_config is not None:
            image, rows = augment(image, rows, rng, self.augment_config)
        tensor = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float() / 255.0
        return tensor, fit_targets(rows, width, height, self.degree)


def collate(batch: list[tuple[torch.Tensor, torch.Tensor]]) -> tuple[torch.Tensor, list[torch.Tensor]]:
    images, targets = zip(*batch, strict=True)
    return torch.stack(images), list(targets)
