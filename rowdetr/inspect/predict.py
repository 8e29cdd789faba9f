"""`rowdetr predict --rerun FILE.rrd | --rerun-connect HOST:PORT`: images or video frames, one frame each.

Images (files or folders) and video files (every `every`-th frame, read with OpenCV) are predicted
in batches with intermediates and logged on the `frame` timeline in input order, so a drive through
a field can be scrubbed. With `out_dir`, the usual JSON (and overlays) are written too, one per frame.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from itertools import islice
from pathlib import Path

import cv2

from rowdetr.data.labels import LabelFileError, write_labels
from rowdetr.inference import ImageDecodeError, Predictor, decode_image
from rowdetr.predict_files import collect_images, prediction_labels
from rowdetr.visualize import draw_rows
from rowdetr.weights import default_checkpoint

from .frames import InspectFrame, SourceImage, is_video, video_frames


def iter_sources(inputs: list[str], every: int = 1) -> Iterator[SourceImage]:
    """Every input in order: an image file, a folder's images (sorted), or a video's every N-th frame."""
    for item in inputs:
        path = Path(item)
        if path.is_file() and is_video(path):
            try:
                yield from video_frames(path, every)
            except ValueError as error:
                raise LabelFileError(path, str(error)) from error
            continue
        for image_path in collect_images([item]):
            try:
                yield SourceImage(image_path.stem, decode_image(image_path))
            except ImageDecodeError as error:
                raise LabelFileError(image_path, str(error)) from error


def _batches(items: Iterable[SourceImage], size: int) -> Iterator[list[SourceImage]]:
    iterator = iter(items)
    while chunk := list(islice(iterator, size)):
        yield chunk


def predict_frames(
    inputs: list[str],
    rerun_path: Path | None = None,
    rerun_connect: str | None = None,
    out_dir: Path | None = None,
    checkpoint: str | Path | None = None,
    threshold: float = 0.5,
    batch_size: int = 8,
    every: int = 1,
    overlays: bool = True,
    refine: bool = False,
    field_prior: bool = False,
    with_classical: bool = False,
) -> int:
    """Predict every frame; log it to the recording (if any) and write its JSON (if out_dir). Returns frames.

    `refine`, `with_classical` and `field_prior` change the rows; the recorded intermediates are the network's own.
    """
    from .recording import RecordingWriter

    predictor = Predictor.from_checkpoint(checkpoint or default_checkpoint(), refine=refine, field_prior=field_prior,
                                          with_classical=with_classical)
    writer = RecordingWriter(rerun_path, rerun_connect) if (rerun_path or rerun_connect) else None
    if out_dir is not None:
        (out_dir / "labels").mkdir(parents=True, exist_ok=True)
        if overlays:
            (out_dir / "overlays").mkdir(parents=True, exist_ok=True)
    count = 0
    try:
        for chunk in _batches(iter_sources(inputs, every), batch_size):
            predictions = predictor.predict_batch([s.image for s in chunk], threshold, intermediates=writer is not None,
                                                  batch_size=batch_size)
            for source, prediction in zip(chunk, predictions, strict=True):
                if writer is not None:
                    writer.write(InspectFrame(source.name, source.image, prediction))
                if out_dir is not None:
                    write_labels(out_dir / "labels" / f"{source.name}.json", prediction_labels(source.name, prediction))
                    if overlays:
                        rows = prediction.rows
                        drawn = draw_rows(source.image, [r.polyline for r in rows], scores=[r.score for r in rows])
                        cv2.imwrite(str(out_dir / "overlays" / f"{source.name}.jpg"),
                                    cv2.cvtColor(drawn, cv2.COLOR_RGB2BGR))
                count += 1
    finally:
        if writer is not None:
            writer.close()
    if count == 0:
        raise LabelFileError(Path(inputs[0]), "no images or video frames found")
    target = rerun_path or rerun_connect
    print(f"{count} frames ({predictor.model_version})" + (f" -> {target}" if target else "")
          + (f"; labels in {out_dir}" if out_dir else ""))
    return count
