"""Projects, their images (upload, listing) and the labeling queue."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, HTTPException, Query, UploadFile, status

from annotations.images import ImageInfo, ImageRejected, inspect_image
from annotations.schemas import (
    Image,
    ImagePage,
    Member,
    MemberUpdate,
    ModelChanges,
    Project,
    ProjectCreate,
    Role,
    Status,
    text_problem,
)

from ..deps import (
    MAX_ID,
    AdminDep,
    Id,
    LabelerDep,
    ModelDep,
    ProjectLabeler,
    ProjectReviewer,
    ReviewerDep,
    SettingsDep,
    StoreDep,
)
from ..uncertain_queue import QueueOrder, score_waiting_images

router = APIRouter(prefix="/api/projects", tags=["projects"])

#: What "next image" hands a labeler by default: everything not yet submitted.
LABELING_STATUSES = [Status.unlabeled, Status.prelabeled, Status.in_progress, Status.rejected]
MAX_FILES_PER_UPLOAD = 500


@router.post("", response_model=Project, status_code=201)
def create_project(body: ProjectCreate, store: StoreDep, user: ReviewerDep) -> Project:
    """A reviewer who creates a project becomes its reviewer; an admin sees every project anyway."""
    return store.create_project(body, creator=user)


@router.get("", response_model=list[Project])
def list_projects(store: StoreDep, user: LabelerDep) -> list[Project]:
    """The projects the user is a member of (every project, for an admin)."""
    return store.list_projects(visible_to=user)


@router.get("/{pid}", response_model=Project)
def get_project(pid: Id, store: StoreDep, model: ModelDep, _: ProjectLabeler) -> Project:
    """The project with its progress and the model_version its predicts use (the server's own unless set)."""
    project = store.get_project(pid)
    return project.model_copy(update={"model_version": project.model_version or model.network_version})


@router.delete("/{pid}", status_code=204)
def delete_project(pid: Id, store: StoreDep, _: AdminDep) -> None:
    store.get_project(pid)
    store.delete_project(pid)


@router.post("/{pid}/images", response_model=list[Image], status_code=201)
def upload_images(pid: Id, files: Annotated[list[UploadFile], File(description="one or many image files")],
                  store: StoreDep, settings: SettingsDep, _: ProjectReviewer) -> list[Image]:
    """Every file is checked before any is stored: one bad file rejects the upload and stores nothing."""
    store.get_project(pid)
    if len(files) > MAX_FILES_PER_UPLOAD:
        raise HTTPException(status.HTTP_413_REQUEST_ENTITY_TOO_LARGE,
                            f"files: {len(files)} files in one upload, the limit is {MAX_FILES_PER_UPLOAD}")
    checked: list[tuple[str, bytes, ImageInfo]] = []
    for index, upload in enumerate(files):
        name = upload.filename or f"image-{index}"
        if (problem := text_problem(name)) is not None:  # the name goes into every export
            raise ImageRejected(f"files[{index}]", f"file name {problem}")
        data = upload.file.read(settings.max_upload_bytes + 1)
        if len(data) > settings.max_upload_bytes:
            raise HTTPException(status.HTTP_413_REQUEST_ENTITY_TOO_LARGE,
                                f"files[{index}] ({name}): larger than the limit of "
                                f"{settings.max_upload_bytes / 2**20:g} MB per image")
        try:
            info = inspect_image(data, max_bytes=settings.max_upload_bytes, max_pixels=settings.max_pixels)
        except ImageRejected as error:
            raise ImageRejected(f"files[{index}] ({name})", error.reason) from error
        checked.append((name, data, info))
    return [store.add_image(pid, name, data, info) for name, data, info in checked]


@router.get("/{pid}/images", response_model=ImagePage)
def list_images(pid: Id, store: StoreDep, _: ProjectLabeler,
                status_: Annotated[Status | None, Query(alias="status")] = None,
                limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0) -> ImagePage:
    store.get_project(pid)
    return store.list_images(pid, status_, limit, offset)


@router.get("/{pid}/next", response_model=Image)
def next_image(pid: Id, store: StoreDep, settings: SettingsDep, model: ModelDep, access: ProjectLabeler,
               status_: Annotated[list[Status] | None, Query(alias="status")] = None,
               skip: Annotated[int | None, Query(ge=1, le=MAX_ID, description="give this image back and move past it")]
               = None,
               order: Annotated[QueueOrder, Query(description="upload: by upload; uncertain: the image the "
                                                              "project's model is least sure about first")]
               = QueueOrder.upload,
               ) -> Image:
    """The next image to work on, held for this user so no other labeler gets it meanwhile."""
    project = store.get_project(pid)
    statuses = status_ or LABELING_STATUSES
    rank_by = (score_waiting_images(store, model, pid, statuses, project.threshold)
               if order == QueueOrder.uncertain else None)
    image = store.next_image(pid, access.user.name, statuses, hold_seconds=settings.hold_seconds, skip=skip,
                             rank_by=rank_by)
    if image is None:
        wanted = ", ".join(s.value for s in statuses)
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"status: no image left with status {wanted} "
                            f"that another labeler does not hold")
    return image


@router.get("/{pid}/changes", response_model=list[ModelChanges])
def model_changes(pid: Id, store: StoreDep, model: ModelDep, _: ProjectReviewer) -> list[ModelChanges]:
    """Per model version, how much labelers changed its rows on the submitted and reviewed images (the model's
    answers not yet cached count too: an image predicted a moment ago is not an image without pre-labels)."""
    return store.model_changes(pid, unsaved_predictions=model.pending_predictions())


@router.get("/{pid}/members", response_model=list[Member])
def list_members(pid: Id, store: StoreDep, _: ProjectReviewer) -> list[Member]:
    """Who works in the project and as what (admins, who see every project, are not listed)."""
    return store.members(pid)


@router.put("/{pid}/members/{name}", response_model=Member)
def set_member(pid: Id, name: str, body: MemberUpdate, store: StoreDep, _: AdminDep) -> Member:
    """Add a user to the project, or change their role in it."""
    if body.role == Role.admin:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, "role: admins see every project; a member is "
                            "a labeler or a reviewer")
    return store.set_member(pid, name, body.role)


@router.delete("/{pid}/members/{name}", status_code=204)
def remove_member(pid: Id, name: str, store: StoreDep, _: AdminDep) -> None:
    """Take a user out of the project: from their next request on they cannot see it."""
    store.remove_member(pid, name)
