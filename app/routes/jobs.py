"""Pre-label jobs: start one per project, follow its progress, cancel it."""

from __future__ import annotations

from fastapi import APIRouter

from annotations.schemas import Job, PrelabelRequest

from ..deps import Id, JobLabeler, JobReviewer, ModelDep, ProjectLabeler, ProjectReviewer, RunnerDep, StoreDep

router = APIRouter(tags=["jobs"])


@router.post("/api/projects/{pid}/prelabel", response_model=Job, status_code=202)
def start_prelabel(pid: Id, store: StoreDep, model: ModelDep, runner: RunnerDep, access: ProjectReviewer,
                   body: PrelabelRequest | None = None) -> Job:
    """Queue a pre-label job; a project with a queued or running job answers 409 with that job."""
    store.get_project(pid)
    job = store.create_job(pid, body or PrelabelRequest(), created_by=access.user.name,
                           model_version=model.prediction_version(model.version_for(pid)))  # the project's model
    runner.submit(job)
    return job


@router.get("/api/projects/{pid}/jobs", response_model=list[Job])
def list_jobs(pid: Id, store: StoreDep, _: ProjectLabeler) -> list[Job]:
    """Every job of a project, newest first, so any page can show a running job's progress."""
    return store.list_jobs(pid)


@router.get("/api/jobs/{jid}", response_model=Job)
async def get_job(jid: Id, access: JobLabeler) -> Job:
    """A job's progress: what a progress bar polls, several times a second while a job runs.

    Its access dependency reads the job (one indexed read, in the thread pool); the route itself is
    async, so a poll adds no second thread-pool hop: CPU a poll spends is taken from the model's cores
    while it pre-labels.
    """
    return access.job


@router.post("/api/jobs/{jid}/cancel", response_model=Job)
def cancel_job(jid: Id, store: StoreDep, _: JobReviewer) -> Job:
    return store.cancel_job(jid)
