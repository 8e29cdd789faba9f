"""`rowdetr predict`: images (files or folders) in, reference-format JSON and overlays out."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from rowdetr.checkpoint import CheckpointError
from rowdetr.data.dataset import IMAGE_SUFFIXES
from rowdetr.data.labels import ImageLabels, LabelFileError, RowLabel, write_atomically, write_labels
from rowdetr.inference import ImageDecodeError, Prediction, decode_image
from rowdetr.predictors import TORCH, load_predictor, runtime_of
from rowdetr.visualize import draw_rows

LIST_SUFFIX = ".txt"  # an input file with this suffix lists image paths, one a line


def collect_images(inputs: list[str]) -> list[Path]:
    """Image files named directly, the images inside named folders (sorted), and those a `.txt` list names."""
    found: list[Path] = []
    for item in inputs:
        path = Path(item)
        if path.is_dir():
            found += sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        elif path.is_file() and path.suffix.lower() == LIST_SUFFIX:
            found += image_list(path)
        elif path.is_file():
            found.append(path)
        else:
            raise LabelFileError(path, "no such image file or folder")
    if not found:
        raise LabelFileError(Path(inputs[0]), "no images found")
    return found


def image_list(path: Path) -> list[Path]:
    """The images a text file names, one path a line (relative ones from the file's folder); blank lines skipped."""
    lines = (line.strip() for line in path.read_text(encoding="utf-8").splitlines())
    return [path.parent / line for line in lines if line]


def overlay_jpeg(image: np.ndarray, prediction: Prediction) -> bytes:
    """The overlay file's bytes: the rows and their scores drawn on the RGB image, as JPEG."""
    rows = prediction.rows
    drawn = draw_rows(image, [r.polyline for r in rows], scores=[r.score for r in rows])
    ok, encoded = cv2.imencode(".jpg", cv2.cvtColor(drawn, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError("OpenCV could not encode the overlay as JPEG")
    return encoded.tobytes()


def prediction_labels(img_id: str, prediction: Prediction) -> ImageLabels:
    rows = [RowLabel(points=r.polyline, score=r.score, coeffs=r.coeffs) for r in prediction.rows]
    return ImageLabels(img_id, prediction.width, prediction.height, rows)


def predict_files(
    inputs: list[str],
    out_dir: Path,
    checkpoint: str | Path | None = None,
    threshold: float = 0.5,
    batch_size: int = 8,
    overlays: bool = True,
    refine: bool = True,
    field_prior: bool = False,
    runtime: str = TORCH,
    threads: int | None = None,
    with_classical: bool = False,
) -> list[Path]:
    """Predict every image with `checkpoint` (None: the demo model; "classical": the training-free detector).

    `refine` moves the network's rows onto the plants of each photo; `with_classical` merges them with the
    classical detector's; `field_prior` then fills, extends and drops rows by their field's spacing law.
    `runtime` runs the network in torch or ONNX Runtime, on `threads` threads (None: the runtime's default).
    """
    paths = collect_images(inputs)
    if threads is not None and runtime == TORCH:
        import torch

        torch.set_num_threads(threads)
    try:
        predictor = load_predictor(checkpoint, refine=refine, field_prior=field_prior,  # both imply refine
                                   runtime=runtime, threads=threads, with_classical=with_classical)
    except CheckpointError as error:  # the command line names the file, like any other input it cannot read
        raise LabelFileError(error.path, str(error).removeprefix(f"{checkpoint}: ")) from error
    (out_dir / "labels").mkdir(parents=True, exist_ok=True)
    if overlays:
        (out_dir / "overlays").mkdir(parents=True, exist_ok=True)
    written = []
    for start in tqdm(range(0, len(paths), batch_size), desc="predict", unit="batch"):
        chunk = paths[start : start + batch_size]
        try:
            images = [decode_image(p) for p in chunk]
        except ImageDecodeError as error:
            raise LabelFileError(chunk[0], str(error)) from error
        for path, image, prediction in zip(chunk, images, predictor.predict_batch(images, threshold), strict=True):
            label_path = out_dir / "labels" / f"{path.stem}.json"
            write_labels(label_path, prediction_labels(path.stem, prediction))
            written.append(label_path)
            if overlays:
                write_atomically(out_dir / "overlays" / f"{path.stem}.jpg", overlay_jpeg(image, prediction))
    ran_on = "" if runtime_of(predictor) is None else f", {runtime_of(predictor)} runtime"
    print(f"{len(written)} predictions ({predictor.model_version}{ran_on}) in {out_dir}")
    return written
