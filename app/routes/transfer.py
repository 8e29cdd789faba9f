"""Export a project's annotations to a file, and import one back (rowdetr, LabelMe, CVAT, Label Studio).

Both routes are plain `def` on purpose: parsing, fitting and saving a big import (or building an export)
is long CPU work, and FastAPI runs plain routes in its thread pool, so the event loop keeps answering
other users meanwhile. Never make them `async def`.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Literal
from urllib.parse import quote

from fastapi import APIRouter, Depends, File, HTTPException, Query, UploadFile, status
from fastapi.responses import Response
from pydantic import BaseModel

from annotations.formats import ImageAnnotation, export_annotations, import_annotations
from annotations.schemas import SETTABLE_STATUSES, Image, Row, RowSource, Status
from annotations.store import Store

from ..deps import Id, ProjectReviewer, SettingsDep, StoreDep, project_labeler

router = APIRouter(prefix="/api/projects/{pid}", tags=["transfer"], dependencies=[Depends(project_labeler)])

FormatName = Literal["rowdetr", "labelme", "cvat", "label-studio"]
#: Images nobody has submitted: their untouched pre-labels are every candidate a job or the editor stored.
UNSUBMITTED = (Status.prelabeled, Status.in_progress)


class ImportResult(BaseModel):
    images: int  # images whose annotation got a new revision
    rows: int


def project_images(store: Store, pid: int) -> Iterator[Image]:
    offset = 0
    while True:
        page = store.list_images(pid, None, limit=1000, offset=offset)
        yield from page.items
        offset += len(page.items)
        if not page.items or offset >= page.total:
            return


def exported_rows(rows: list[Row], status: Status, threshold: float) -> list[Row]:
    """The rows an export holds: on an image nobody submitted, no untouched pre-label below `threshold`.

    A pre-label job stores every candidate down to MIN_THRESHOLD, which the editor hides below the
    project's threshold; exported, they would be rows nobody was ever shown. A submitted (or reviewed,
    or rejected) image holds what its labeler saw, whatever their threshold was, and is exported whole.
    """
    if status not in UNSUBMITTED:
        return rows
    return [row for row in rows
            if not (row.source == RowSource.model and row.score is not None and row.score < threshold)]


@router.get("/export")
def export(pid: Id, store: StoreDep, settings: SettingsDep, format: FormatName = "rowdetr") -> Response:
    project = store.get_project(pid)
    images = []
    for image in project_images(store, pid):
        annotation = store.get_annotation(image.id)
        rows = exported_rows(annotation.rows, annotation.status, project.threshold)
        images.append(ImageAnnotation(filename=image.filename, width=image.width, height=image.height,
                                      rows=rows, status=annotation.status, model_version=annotation.model_version,
                                      url=f"{settings.public_url}/api/images/{image.id}/file"))
    try:
        content, media_type, filename = export_annotations(format, images)
    except ValueError as error:  # text stored before such text was refused, which this format cannot hold
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, f"format: {error}") from error
    name = f"{project.name}-{filename}"
    ascii_name = "".join(c if c.isascii() and (c.isalnum() or c in "-_.") else "_" for c in name)
    # filename= for old clients (ASCII), filename*= (RFC 6266) keeps a project name like "Feld Süd"
    disposition = f"attachment; filename=\"{ascii_name}\"; filename*=UTF-8''{quote(name)}"
    return Response(content, media_type=media_type, headers={"Content-Disposition": disposition})


@router.post("/import", response_model=ImportResult)
def import_file(pid: Id, file: Annotated[UploadFile, File()], store: StoreDep, settings: SettingsDep,
                access: ProjectReviewer, format: Annotated[FormatName, Query()] = "rowdetr") -> ImportResult:
    """Replace the rows of the images named in the file (a new revision each; history keeps the old).

    The whole file is parsed and checked first: a bad file, or one naming an image the project does
    not have, changes nothing.
    """
    store.get_project(pid)
    data = file.file.read(settings.max_import_bytes + 1)
    if len(data) > settings.max_import_bytes:
        raise HTTPException(status.HTTP_413_REQUEST_ENTITY_TOO_LARGE,
                            f"file: larger than the import limit of {settings.max_import_bytes // 2**20} MB")
    parsed = import_annotations(format, data)
    by_name = {image.filename: image for image in project_images(store, pid)}
    unknown = [a.filename for a in parsed if a.filename not in by_name]
    if unknown:
        shown = ", ".join(unknown[:5]) + (f" and {len(unknown) - 5} more" if len(unknown) > 5 else "")
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY,
                            f"file: names images this project does not have: {shown}")
    for item in parsed:
        image = by_name[item.filename]
        if item.width and (item.width, item.height) != (image.width, image.height):  # 0: the file gives no size
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY,
                                f"file: {item.filename} is {item.width}x{item.height} in the file but "
                                f"{image.width}x{image.height} in the project")
    rows = 0
    for item in parsed:
        image = by_name[item.filename]
        new_status = item.status if item.status in SETTABLE_STATUSES else Status.in_progress
        current = store.get_annotation(image.id)
        store.save_annotation(image.id, current.version, item.rows, new_status, access.user.name,
                              comment=f"imported ({format})")
        rows += len(item.rows)
    return ImportResult(images=len(parsed), rows=rows)
