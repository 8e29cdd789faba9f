"""`write_dataset`: many synthetic samples on disk, in the reference label format."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import cv2
from tqdm import tqdm

from rowdetr.data.labels import ImageLabels, rows_from_polylines, write_labels
from rowdetr.data.synthetic.generator import generate
from rowdetr.data.synthetic.presets import SynthPreset, get_preset


def image_seed(seed: int, index: int) -> int:
    """The seed of image `index` of a data set written with `seed`: seed + index.

    So `generate(preset, seed + i, size)` reproduces image i on its own. Data sets written with nearby
    seeds overlap (seed 0 and seed 1 share all but one image): give train and validation sets seed
    ranges that do not meet, e.g. 0 and 1_000_000.
    """
    return seed + index


def write_dataset(
    preset: str | SynthPreset,
    count: int,
    seed: int,
    size: tuple[int, int] = (640, 384),
    out_dir: Path | str = "data/synthetic",
    progress: bool = True,
    image_format: Literal["jpg", "png"] = "jpg",
) -> list[Path]:
    """Write `count` samples as out_dir/images/{id}.{jpg|png} and out_dir/labels/{id}.json, with
    id = "{preset}_{index:06d}"; returns the image paths in order.

    JPEG files are written at quality 95: the samples already carry their own (lower-quality) JPEG
    artefacts, and a second pass at 95 barely changes them. Use png to store the exact pixels.
    """
    spec = get_preset(preset)
    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if image_format == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    paths: list[Path] = []
    for index in tqdm(range(count), desc=f"synthetic {spec.name}", disable=not progress, unit="img"):
        sample = generate(spec, image_seed(seed, index), size)
        img_id = f"{spec.name}_{index:06d}"
        image_path = out / "images" / f"{img_id}.{image_format}"
        if not cv2.imwrite(str(image_path), cv2.cvtColor(sample.image, cv2.COLOR_RGB2BGR), params):
            raise OSError(f"cannot write {image_path}")
        labels = ImageLabels(
            img_id=img_id, width=size[0], height=size[1], rows=rows_from_polylines(sample.rows)
        )
        write_labels(out / "labels" / f"{img_id}.json", labels)
        paths.append(image_path)
    return paths
