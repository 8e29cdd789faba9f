"""One image: its file, the model's prediction, its annotation and the annotation's history."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Response, status
from fastapi.responses import FileResponse

from annotations.rows import make_rows
from annotations.schemas import (
    SETTABLE_STATUSES,
    Annotation,
    AnnotationUpdate,
    Image,
    PredictRequest,
    PredictResponse,
    RestoreRequest,
    Revision,
    Role,
    Status,
    User,
)

from ..deps import Id, LabelerDep, ModelDep, SettingsDep, StoreDep, Version
from ..model_service import above
from ..responses import json_response

router = APIRouter(prefix="/api/images", tags=["images"])

REVIEW_STATUSES = (Status.reviewed, Status.rejected)
MEDIA_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".bmp": "image/bmp",
               ".tif": "image/tiff", ".tiff": "image/tiff", ".webp": "image/webp"}


def may_set(user: User, new_status: Status) -> bool:
    """Reviewed and rejected are a reviewer's verdicts; every other settable status is anyone's."""
    return new_status not in REVIEW_STATUSES or user.role.rank >= Role.reviewer.rank


def check_may_set(user: User, new_status: Status) -> None:
    if not may_set(user, new_status):
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"status: only reviewers may set {new_status.value}; "
                            f"{user.name} is a {user.role.value}")


@router.get("/{iid}", response_model=Image)
def get_image(iid: Id, store: StoreDep, _: LabelerDep) -> Image:
    return store.get_image(iid)


@router.get("/{iid}/file")
def image_file(iid: Id, store: StoreDep, _: LabelerDep) -> FileResponse:
    path = store.image_file(iid)
    return FileResponse(path, media_type=MEDIA_TYPES.get(path.suffix.lower(), "application/octet-stream"),
                        headers={"Cache-Control": "private, max-age=31536000, immutable"})


@router.post("/{iid}/hold", response_model=Image)
def hold(iid: Id, store: StoreDep, settings: SettingsDep, user: LabelerDep) -> Image:
    """Hold an image opened in the editor, or renew the hold; 409 while another labeler holds it."""
    return store.hold_image(iid, user.name, hold_seconds=settings.hold_seconds)


@router.post("/{iid}/release", status_code=204)
def release(iid: Id, store: StoreDep, user: LabelerDep) -> None:
    """Give back an image taken with "next" without submitting it."""
    store.get_image(iid)
    store.release_hold(iid, user.name)


@router.post("/{iid}/predict", response_model=PredictResponse)
async def predict(iid: Id, model: ModelDep, _: LabelerDep, body: PredictRequest | None = None) -> Response:
    """The model's rows above `threshold`, cached per image and model_version (cached after answering).

    The answer is a PredictResponse the server made itself, serialized as it is: FastAPI's check of the
    response model would validate every row's polyline again (~0.4 ms an image).
    """
    threshold = (body or PredictRequest()).threshold
    return json_response(above(await model.predict_image(iid), threshold))


# An image's annotation is read when a labeler opens the image and written at every save; the store
# builds it from validated rows, so it is sent as it is (FastAPI's second validation of the answer ran
# in another thread-pool hop).
@router.get("/{iid}/annotation", response_model=Annotation)
def get_annotation(iid: Id, store: StoreDep, _: LabelerDep) -> Response:
    return json_response(store.get_annotation(iid))


@router.put("/{iid}/annotation", response_model=Annotation)
def save_annotation(iid: Id, body: AnnotationUpdate, store: StoreDep, user: LabelerDep) -> Response:
    """Fit every row and save a new revision; a stale base_version is a 409 and nothing is written."""
    image = store.get_image(iid)
    rows = make_rows(body.rows, image.width, image.height)
    new_status = body.status or Status.in_progress
    check_may_set(user, new_status)
    return json_response(store.save_annotation(iid, body.base_version, rows, new_status, user.name,
                                               comment=body.comment, seconds_spent=body.seconds_spent))


@router.get("/{iid}/history", response_model=list[Revision])
def history(iid: Id, store: StoreDep, _: LabelerDep) -> list[Revision]:
    store.get_image(iid)
    return store.history(iid)


@router.get("/{iid}/history/{version}", response_model=Annotation)
def revision(iid: Id, version: Version, store: StoreDep, _: LabelerDep) -> Annotation:
    return store.get_revision(iid, version)


@router.post("/{iid}/history/{version}/restore", response_model=Annotation)
def restore(iid: Id, version: Version, body: RestoreRequest, store: StoreDep, user: LabelerDep) -> Annotation:
    """Save an old revision's rows as a new revision (history is never rewritten)."""
    old = store.get_revision(iid, version)
    keep = old.status in SETTABLE_STATUSES and may_set(user, old.status)
    new_status = old.status if keep else Status.in_progress
    return store.save_annotation(iid, body.base_version, old.rows, new_status, user.name,
                                 comment=f"restored version {version}")
