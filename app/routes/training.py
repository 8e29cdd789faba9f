"""Training jobs over HTTP: train a project's model on its labeled images, follow the run, cancel it."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request, status

from annotations.schemas import Role
from annotations.store import NotFound
from annotations.train_jobs import TooFewImages, TrainJob, TrainJobBusy, TrainJobStore, TrainOptions, TrainRequest

from ..deps import Id, LabelerDep, ModelDep, ProjectLabeler, ProjectReviewer, _access
from ..training import TrainRunner

router = APIRouter(tags=["training"])


async def get_train_jobs(request: Request) -> TrainJobStore:
    return request.app.state.train_jobs


async def get_trainer(request: Request) -> TrainRunner:
    return request.app.state.trainer


TrainJobsDep = Annotated[TrainJobStore, Depends(get_train_jobs)]
TrainerDep = Annotated[TrainRunner, Depends(get_trainer)]


@router.get("/api/train-options", response_model=TrainOptions)
def training_options(_: LabelerDep) -> TrainOptions:
    """The choices a training request takes from a list: the synthetic presets a run may mix in."""
    return TrainOptions.current()


@router.post("/api/projects/{pid}/train", response_model=TrainJob, status_code=202)
def start_training(pid: Id, trainer: TrainerDep, model: ModelDep, access: ProjectReviewer,
                   body: TrainRequest | None = None) -> TrainJob:
    """Queue a fine-tune of `base_model_version` (default: the project's active model) on the project's
    submitted and reviewed images. 409 while the project has an active training job; 422 with the number
    needed when it has too few labeled images. The model it makes is registered, not activated."""
    params = body or TrainRequest()
    base = params.base_model_version or model.version_for(pid)
    try:
        return trainer.start_job(pid, params.model_copy(update={"base_model_version": base}), access.user.name)
    except NotFound as error:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, f"base_model_version: {error}") from None
    except TrainJobBusy as busy:
        raise HTTPException(status.HTTP_409_CONFLICT, str(busy)) from None
    except TooFewImages as few:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, str(few)) from None


@router.get("/api/projects/{pid}/train-jobs", response_model=list[TrainJob])
def list_training(pid: Id, jobs: TrainJobsDep, _: ProjectLabeler) -> list[TrainJob]:
    return jobs.list(pid)


@router.get("/api/train-jobs/{jid}", response_model=TrainJob)
def get_training(jid: Id, jobs: TrainJobsDep, request: Request) -> TrainJob:
    """A job's status, epoch, loss and per-epoch validation metrics (any member of its project)."""
    job = jobs.get(jid)
    _access(request, job.project_id, Role.labeler)
    return job


@router.post("/api/train-jobs/{jid}/cancel", response_model=TrainJob)
def cancel_training(jid: Id, jobs: TrainJobsDep, trainer: TrainerDep, request: Request) -> TrainJob:
    """Stop a queued or running job (its child process ends at once); a finished one is returned as it is."""
    _access(request, jobs.get(jid).project_id, Role.reviewer)
    return trainer.cancel(jid)
