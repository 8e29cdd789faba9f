"""The model registry over HTTP: list the models, import a checkpoint, choose a project's active model."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, File, HTTPException, Request, UploadFile, status
from pydantic import BaseModel, ConfigDict, Field

from annotations.model_files import ModelFileRefused, import_checkpoint
from annotations.registry import ModelInfo, ModelRegistry, ModelSource
from annotations.schemas import Project
from annotations.store import NotFound

from ..deps import AdminDep, Id, LabelerDep, ModelDep, ProjectReviewer, StoreDep

router = APIRouter(tags=["models"])


async def get_registry(request: Request) -> ModelRegistry:
    return request.app.state.registry


RegistryDep = Annotated[ModelRegistry, Depends(get_registry)]


class ActiveModel(BaseModel):
    model_config = ConfigDict(extra="forbid", protected_namespaces=())

    model_version: str = Field(min_length=1, max_length=200, description="a registered model (GET /api/models)")


@router.get("/api/models", response_model=list[ModelInfo])
def list_models(registry: RegistryDep, _: LabelerDep) -> list[ModelInfo]:
    """Every registered model, oldest first: the shipped one, imported and trained ones."""
    return registry.list()


@router.post("/api/models", response_model=ModelInfo, status_code=201)
def import_model(file: Annotated[UploadFile, File()], registry: RegistryDep, user: AdminDep) -> ModelInfo:
    """Register an uploaded checkpoint (.pt): it is loaded first, and refused (422, naming the file and the
    reason) unless it is a whole RowDetr checkpoint whose weights fit its config. A model already
    registered is answered with its record."""
    try:
        return import_checkpoint(registry, file.file, file.filename or "upload", created_by=user.name)
    except ModelFileRefused as error:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, f"file: {error}") from None


@router.put("/api/projects/{pid}/model", response_model=Project)
def set_project_model(pid: Id, body: ActiveModel, registry: RegistryDep, store: StoreDep, model: ModelDep,
                      _: ProjectReviewer) -> Project:
    """Make a registered model the project's: its next predicts and pre-label jobs use it, no restart needed.
    Rolling back is setting an earlier one."""
    try:
        registry.get(body.model_version)
    except NotFound as error:  # a bad value in the body, not a missing resource of the path
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, str(error)) from None
    registry.set_active(pid, body.model_version)
    project = store.get_project(pid)
    return project.model_copy(update={"model_version": project.model_version or model.network_version})


def register_shipped(registry: ModelRegistry, checkpoint: Path | str, model_version: str) -> ModelInfo | None:
    """Register the model the server started with (None for one without a file, the classical detector)."""
    path = Path(checkpoint)
    if not path.is_file():
        return None
    return registry.register(path, model_version, ModelSource.shipped)

