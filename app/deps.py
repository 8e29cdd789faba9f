"""What routes get injected: the store, the model, the job runner, the user and their role in a project.

Requests are authenticated before FastAPI sees them (app/guard.py: a bearer token or the browser's
session cookie), and the user is left in the request's state. The checks that read the database (a
user's role in a project) are plain functions, which FastAPI runs in its thread pool, off the event
loop; the ones that only read memory are async. Roles are ordered: an admin may do what
a reviewer may, a reviewer what a labeler may. Outside any project a user acts with their own role;
inside one with their role as its member (admins everywhere as admins), so a labeler sees and edits
only the projects they belong to.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request, status

from annotations.schemas import Image, Job, Role, User
from annotations.store import Store

from .config import Settings
from .jobs import PrelabelRunner
from .model_service import ModelService


# The getters are async on purpose: FastAPI runs a plain `def` dependency in its thread pool, a hop
# that costs far more than the attribute read it would wrap.
async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_model(request: Request) -> ModelService:
    return request.app.state.model


async def get_runner(request: Request) -> PrelabelRunner:
    return request.app.state.runner


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def current_user(request: Request) -> User:
    """The request's user, found by the guard in front of the app; 401 where no guard found one."""
    user = getattr(request.state, "user", None)
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "authentication required: send 'Authorization: "
                            "Bearer <token>' or log in", headers={"WWW-Authenticate": "Bearer"})
    return user


def _check_rank(user: User, role: Role | None, needed: Role, where: str) -> Role:
    if role is None:
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"{where}: {user.name} is not a member of it "
                            f"(an admin adds members: rowdetr users add {user.name} --project ...)")
    if role.rank < needed.rank:
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"this needs the {needed.value} role; "
                            f"{user.name} is a {role.value}" + (f" in {where}" if where else ""))
    return role


def require(role: Role) -> Callable[[Request], Awaitable[User]]:
    """A dependency that lets through users whose own role is `role` or above, and answers 403 to the others."""

    async def check(request: Request) -> User:
        user = current_user(request)
        _check_rank(user, user.role, role, "")
        return user

    return check


@dataclass(frozen=True)
class ProjectAccess:
    """A user inside one project, with the role they have there."""

    user: User
    role: Role
    project_id: int


@dataclass(frozen=True)
class ImageAccess(ProjectAccess):
    image: Image


@dataclass(frozen=True)
class JobAccess(ProjectAccess):
    job: Job


def _access(request: Request, project_id: int, needed: Role) -> tuple[User, Role]:
    user = current_user(request)
    store: Store = request.app.state.store
    role = store.project_role(user, project_id)
    if role is None:
        store.get_project(project_id)  # NotFound for a project that is not there: not a membership matter
    return user, _check_rank(user, role, needed, f"project {project_id}")


def in_project(needed: Role) -> Callable[..., ProjectAccess]:
    """A dependency for /api/projects/{pid}/...: 404 for no such project, 403 for a non-member or a lower role."""

    def check(pid: Id, request: Request) -> ProjectAccess:
        return ProjectAccess(*_access(request, pid, needed), pid)

    return check


def on_image(needed: Role) -> Callable[..., ImageAccess]:
    """A dependency for /api/images/{iid}/...: the image (one read), and the user's role in its project."""

    def check(iid: Id, request: Request) -> ImageAccess:
        image = request.app.state.store.get_image(iid)
        return ImageAccess(*_access(request, image.project_id, needed), image.project_id, image)

    return check


def on_job(needed: Role) -> Callable[..., JobAccess]:
    """A dependency for /api/jobs/{jid}/...: the job, and the user's role in its project."""

    def check(jid: Id, request: Request) -> JobAccess:
        job = request.app.state.store.get_job(jid)
        return JobAccess(*_access(request, job.project_id, needed), job.project_id, job)

    return check


#: A database id in a path: a positive 64-bit integer (a larger one would overflow the database
#: driver and answer 500 instead of 422 or 404).
MAX_ID = 2**63 - 1
Id = Annotated[int, Path(ge=1, le=MAX_ID)]
Version = Annotated[int, Path(ge=1, le=MAX_ID)]

StoreDep = Annotated[Store, Depends(get_store)]
ModelDep = Annotated[ModelService, Depends(get_model)]
RunnerDep = Annotated[PrelabelRunner, Depends(get_runner)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
LabelerDep = Annotated[User, Depends(require(Role.labeler))]
ReviewerDep = Annotated[User, Depends(require(Role.reviewer))]
AdminDep = Annotated[User, Depends(require(Role.admin))]
# One instance each, so that a router's dependency and a route's own are solved once per request.
project_labeler, image_labeler = in_project(Role.labeler), on_image(Role.labeler)
ProjectLabeler = Annotated[ProjectAccess, Depends(project_labeler)]
ProjectReviewer = Annotated[ProjectAccess, Depends(in_project(Role.reviewer))]
ImageLabeler = Annotated[ImageAccess, Depends(image_labeler)]
JobLabeler = Annotated[JobAccess, Depends(on_job(Role.labeler))]
JobReviewer = Annotated[JobAccess, Depends(on_job(Role.reviewer))]
