"""One image: its file, the model's prediction, its annotation and the annotation's history."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from fastapi.responses import FileResponse

from annotations.pins import make_pins
from annotations.provenance import check_provenance
from annotations.rows import make_rows
from annotations.schemas import (
    SETTABLE_STATUSES,
    Annotation,
    AnnotationUpdate,
    Image,
    Pin,
    PredictRequest,
    PredictResponse,
    RestoreRequest,
    Revision,
    Role,
    Row,
    RowAtRequest,
    RowAtResponse,
    RowSource,
    SnapRequest,
    SnapResponse,
    Status,
)
from annotations.store import NotFound, Store

from ..deps import Id, ImageAccess, ImageLabeler, LabelerDep, ModelDep, SettingsDep, StoreDep, Version, image_labeler
from ..model_service import above
from ..row_at import row_at
from ..snap import photo_evidence_of, snap_rows

# Every route here is about one image: only members of its project reach them (admins reach all).
router = APIRouter(prefix="/api/images", tags=["images"], dependencies=[Depends(image_labeler)])

REVIEW_STATUSES = (Status.reviewed, Status.rejected)
MEDIA_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".bmp": "image/bmp",
               ".tif": "image/tiff", ".tiff": "image/tiff", ".webp": "image/webp"}


def may_set(role: Role, new_status: Status) -> bool:
    """Reviewed and rejected are a reviewer's verdicts; every other settable status is anyone's."""
    return new_status not in REVIEW_STATUSES or role.rank >= Role.reviewer.rank


def check_may_set(access: ImageAccess, new_status: Status) -> None:
    if not may_set(access.role, new_status):
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"status: only reviewers may set {new_status.value}; "
                            f"{access.user.name} is a {access.role.value} in project {access.project_id}")


@router.get("/{iid}", response_model=Image)
def get_image(iid: Id, access: ImageLabeler) -> Image:
    return access.image


def file_response(store: Store, iid: int, headers: dict[str, str]) -> FileResponse:
    path = store.image_file(iid)
    return FileResponse(path, media_type=MEDIA_TYPES.get(path.suffix.lower(), "application/octet-stream"),
                        headers=headers)


@router.get("/{iid}/file/{sha256}")
def image_file_by_content(iid: Id, sha256: str, store: StoreDep, access: ImageLabeler) -> FileResponse:
    """The image's bytes at a URL named by their SHA-256, cached for good: other bytes are another URL,
    so a browser can never show one image's pixels for another's. 404 unless they are this image's."""
    if access.image.sha256 != sha256:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"sha256: image {iid} has no file {sha256[:64]!r}")
    return file_response(store, iid, {"Cache-Control": "private, max-age=31536000, immutable"})


@router.get("/{iid}/file")
def image_file(iid: Id, request: Request, store: StoreDep, access: ImageLabeler) -> Response:
    """The image's bytes at a URL named by its id: revalidated at every use (its ETag is the SHA-256), since
    what an id names is the server's to say; the UI uses the long-cached URL of `image_file_by_content`."""
    etag = f'"{access.image.sha256}"'
    headers = {"Cache-Control": "no-cache", "ETag": etag}
    seen = {tag.strip().removeprefix("W/") for tag in request.headers.get("if-none-match", "").split(",")}
    if etag in seen or "*" in seen:
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers=headers)
    return file_response(store, iid, headers)


@router.post("/{iid}/hold", response_model=Image)
def hold(iid: Id, store: StoreDep, settings: SettingsDep, user: LabelerDep) -> Image:
    """Hold an image opened in the editor, or renew the hold; 409 while another labeler holds it."""
    return store.hold_image(iid, user.name, hold_seconds=settings.hold_seconds)


@router.post("/{iid}/release", status_code=204)
def release(iid: Id, store: StoreDep, access: ImageLabeler) -> None:
    """Give back an image taken with "next" without submitting it."""
    store.release_hold(iid, access.user.name)


@router.post("/{iid}/predict", response_model=PredictResponse)
async def predict(iid: Id, model: ModelDep, access: ImageLabeler, body: PredictRequest | None = None
                  ) -> PredictResponse:
    """The project's active model's rows above `threshold`, cached per image and model_version (cached after
    answering)."""
    threshold = (body or PredictRequest()).threshold
    return above(await model.predict_image(iid, access.project_id), threshold)


@router.post("/{iid}/snap", response_model=SnapResponse)
def snap(iid: Id, body: SnapRequest, store: StoreDep, access: ImageLabeler) -> SnapResponse:
    """Move rows onto the plants of this photo (the editor's snap tool); nothing is stored."""
    image = access.image
    return snap_rows(body, store.image_file(iid), image.sha256, image.width, image.height)


@router.post("/{iid}/row_at", response_model=RowAtResponse)
async def row_at_click(iid: Id, body: RowAtRequest, model: ModelDep, store: StoreDep,
                       access: ImageLabeler) -> RowAtResponse:
    """The whole row through a click (the editor's click-to-row); nothing is stored."""
    image = access.image
    x, y = body.point
    if not (0 <= x <= image.width and 0 <= y <= image.height):
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY,
                            f"point: [{x:g}, {y:g}] lies outside the {image.width}x{image.height} image")
    prediction = await model.predict_image(iid, access.project_id)
    path = store.image_file(iid)

    def answer() -> RowAtResponse:
        return row_at(prediction, body.point, photo_evidence_of(path, image.sha256), image.width, image.height)

    return await asyncio.to_thread(answer)


@router.get("/{iid}/annotation", response_model=Annotation)
def get_annotation(iid: Id, store: StoreDep) -> Annotation:
    return store.get_annotation(iid)


def base_revision(store: Store, iid: int, version: int) -> Annotation | None:
    """The revision a save was made from (None for a version never saved: that save conflicts)."""
    if version == 0:
        return None
    try:
        return store.get_revision(iid, version)
    except NotFound:
        return None


def base_rows(store: Store, iid: int, version: int) -> list[Row]:
    base = base_revision(store, iid, version)
    return [] if base is None else base.rows


def base_pins(store: Store, iid: int, version: int) -> list[Pin]:
    base = base_revision(store, iid, version)
    return [] if base is None else base.pins


def check_may_pin(access: ImageAccess) -> None:
    """Pins are the reviewers' comments to the labeler: only reviewers set or remove them."""
    if access.role.rank < Role.reviewer.rank:
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"pins: only reviewers may pin comments; "
                            f"{access.user.name} is a {access.role.value} in project {access.project_id}")


@router.put("/{iid}/annotation", response_model=Annotation)
def save_annotation(iid: Id, body: AnnotationUpdate, store: StoreDep, model: ModelDep, settings: SettingsDep,
                    access: ImageLabeler) -> Annotation:
    """Fit every row and save a new revision; a stale base_version is a 409 and nothing is written.

    The workflow's rules hold here, not only in the editor: a rejection says what to fix, model rows are
    the model's, a reviewed image is a reviewer's to change (403) and another user's hold is a 409 unless
    the client takes the image over. The last two are decided inside the store's write transaction.
    """
    image, user = access.image, access.user
    new_status = body.status or Status.in_progress
    if new_status == Status.rejected and not (body.comment or "").strip():
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, "comment: a rejection needs a comment saying "
                            "what to fix")
    rows = make_rows(body.rows, image.width, image.height)
    check_may_set(access, new_status)
    pins = None  # kept as they are
    if body.pins is not None:
        check_may_pin(access)
        pins = make_pins(body.pins, base_pins(store, iid, body.base_version), user.name, image.width, image.height)
    if any(row.source != RowSource.human for row in rows):
        check_provenance(rows, model.known_predictions(iid), base_rows(store, iid, body.base_version))
    return store.save_annotation(iid, body.base_version, rows, new_status, user.name,
                                 comment=body.comment, seconds_spent=body.seconds_spent, role=access.role,
                                 respect_holds=True, take_over=body.take_over, hold_seconds=settings.hold_seconds,
                                 pins=pins)


@router.get("/{iid}/history", response_model=list[Revision])
def history(iid: Id, store: StoreDep) -> list[Revision]:
    return store.history(iid)


@router.get("/{iid}/history/{version}", response_model=Annotation)
def revision(iid: Id, version: Version, store: StoreDep) -> Annotation:
    return store.get_revision(iid, version)


@router.post("/{iid}/history/{version}/restore", response_model=Annotation)
def restore(iid: Id, version: Version, body: RestoreRequest, store: StoreDep, access: ImageLabeler) -> Annotation:
    """Save an old revision's rows as a new revision (history is never rewritten).

    Below reviewer, not over a reviewed image (403, decided in the write transaction). Holds do not stop
    a restore: its rows are the server's own, and the hold's owner sees a version conflict at their save.
    """
    old = store.get_revision(iid, version)
    keep = old.status in SETTABLE_STATUSES and may_set(access.role, old.status)
    new_status = old.status if keep else Status.in_progress
    return store.save_annotation(iid, body.base_version, old.rows, new_status, access.user.name,
                                 comment=f"restored version {version}", role=access.role)
