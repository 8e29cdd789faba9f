"""A training snapshot as a folder `rowdetr train` reads: images/ (the stored files) and labels/ (reference JSON).

Each image is named by its id (`12.png`, `labels/12.json`), so names never clash and a run's split.json
names the very images of the store. The rows are those of the snapshot's annotation versions, written by
the reference exporter (annotations.formats), so the folder is the same whenever it is rebuilt.
"""

from __future__ import annotations

import io
import shutil
import zipfile
from pathlib import Path, PurePosixPath

from .formats import ImageAnnotation, export_annotations
from .registry import TrainingSnapshot
from .store import Store


def write_training_set(store: Store, snapshot: TrainingSnapshot, folder: Path) -> int:
    """Write the snapshot's images and labels under `folder` (replacing what is there); the image count."""
    if folder.exists():
        shutil.rmtree(folder)
    (folder / "images").mkdir(parents=True)
    (folder / "labels").mkdir()
    files = store.image_files([item.image_id for item in snapshot.images])
    annotations = []
    for item in snapshot.images:
        image = store.get_image(item.image_id)
        revision = store.get_revision(item.image_id, item.version)
        name = f"{item.image_id}{files[item.image_id].suffix}"
        shutil.copyfile(files[item.image_id], folder / "images" / name)
        annotations.append(ImageAnnotation(filename=name, width=image.width, height=image.height,
                                           rows=revision.rows, status=revision.status))
    archive, _, _ = export_annotations("rowdetr", annotations)
    with zipfile.ZipFile(io.BytesIO(archive)) as labels:
        for member in labels.namelist():
            (folder / "labels" / PurePosixPath(member).name).write_bytes(labels.read(member))
    return len(annotations)
