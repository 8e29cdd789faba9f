"""Background pre-labeling cannot die: a job whose project goes, or one the worker cannot even read, costs
that job only; and a job that passed over images people saved meanwhile says how many."""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import pytest
from sqlalchemy import update

from annotations.db import JobRecord
from annotations.schemas import Job, JobStatus, PrelabelRequest, ProjectCreate, Row, Status
from annotations.store import NotFound, Store
from app.jobs import PrelabelRunner, model_row
from rowdetr.data.synthetic import generate
from rowdetr.inference import encode_image


@pytest.fixture
def store(db_url, tmp_path):
    store = Store(db_url, tmp_path / "images")
    yield store
    store.close()


def project_with_images(store: Store, name: str, count: int, seed: int) -> tuple[int, list[int]]:
    pid = store.create_project(ProjectCreate(name=name)).id
    ids = [store.add_image(pid, f"{i}.jpg", encode_image(generate("mixed", seed + i, (320, 192)).image, ".jpg")).id
           for i in range(count)]
    return pid, ids


def wait_until_finished(store: Store, job_id: int, timeout: float = 120.0) -> Job:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = store.get_job(job_id)
        if not job.status.active:
            return job
        time.sleep(0.02)
    raise AssertionError(f"job {job_id} never ended (is the worker thread dead?): {store.get_job(job_id)}")


def test_a_job_whose_project_is_deleted_under_it_ends_and_the_next_job_runs(store, model, monkeypatch, caplog):
    caplog.set_level(logging.INFO, logger="rowdetr.jobs")
    doomed, _ = project_with_images(store, "doomed", 6, seed=10)
    other, other_ids = project_with_images(store, "other", 2, seed=20)
    doomed_job = store.create_job(doomed, PrelabelRequest(), "admin", model.model_version)
    next_job = store.create_job(other, PrelabelRequest(), "admin", model.model_version)
    runner = PrelabelRunner(store, model, batch_size=2)
    write, deleted = runner._write, threading.Event()

    def write_then_delete(job, *args):  # an admin deletes the project as the job's first batch is committed
        write(job, *args)
        if job.id == doomed_job.id and not deleted.is_set():
            deleted.set()
            store.delete_project(doomed)

    monkeypatch.setattr(runner, "_write", write_then_delete)
    runner.start()  # resumes both queued jobs, oldest first
    try:
        finished = wait_until_finished(store, next_job.id)
        assert deleted.is_set()
        assert (finished.status, finished.done, finished.errors) == (JobStatus.done, 2, 0)
        assert [store.get_annotation(iid).status for iid in other_ids] == [Status.prelabeled] * 2
        with pytest.raises(NotFound):
            store.get_job(doomed_job.id)  # the job went with its project
        assert f"pre-label job {doomed_job.id} was deleted with its project: treated as cancelled" in caplog.text
        assert runner._thread.is_alive()
    finally:
        runner.stop()


def test_a_job_the_worker_cannot_read_does_not_stop_later_jobs(store, model, caplog):
    caplog.set_level(logging.INFO, logger="rowdetr.jobs")
    unreadable_project, _ = project_with_images(store, "odd", 1, seed=30)
    other, other_ids = project_with_images(store, "other", 2, seed=40)
    unreadable = store.create_job(unreadable_project, PrelabelRequest(), "admin", model.model_version)
    later = store.create_job(other, PrelabelRequest(), "admin", model.model_version)
    # A threshold this version refuses, as another version or a hand edit may have stored: reading the job
    # fails, and so does marking it failed (that reads it too), so the error escapes the job's own handler.
    with store.engine.begin() as connection:
        connection.execute(update(JobRecord).where(JobRecord.id == unreadable.id)
                           .values(params={"only_unlabeled": True, "overwrite_human": False, "threshold": 7.0}))
    runner = PrelabelRunner(store, model, batch_size=2)
    runner.start()  # the server still starts, and resumes both
    try:
        finished = wait_until_finished(store, later.id)
        assert (finished.status, finished.done) == (JobStatus.done, 2)
        assert [store.get_annotation(iid).status for iid in other_ids] == [Status.prelabeled] * 2
        assert "the pre-label worker crashed; restarting it (restart 1)" in caplog.text
        assert "threshold" in caplog.text  # the log says what broke
        assert runner._thread.is_alive()
    finally:
        runner.stop()


def rows_for(iid: int) -> list[Row]:
    polyline = np.stack([np.linspace(100 + iid, 140, 20), np.linspace(180, 5, 20)], axis=1)
    return [model_row([0.0, 0.1, 0.3], [0.0, -1.0, 1.0], 0.9, polyline)]


def test_a_job_counts_the_images_people_saved_meanwhile_as_skipped(store):
    pid = store.create_project(ProjectCreate(name="field")).id
    ids = [store.add_image(pid, f"{i}.png", encode_image(generate("mixed", 50 + i, (160, 96)).image)).id
           for i in range(4)]
    job = store.create_job(pid, PrelabelRequest(), "admin", "m1")
    picked = store.prelabel_candidates(job.id, 2)
    assert [i.id for i in picked] == ids[:2]
    mine = [Row(id="mine", points=[[10.0, 90.0], [20.0, 5.0]], u=[0.0, 10.0, 10.0], v=[0.0, -85.0, 90.0])]
    store.save_annotation(ids[0], 0, mine, Status.in_progress, "ana")  # saved after the job picked it
    assert store.apply_prelabels(job.id, [(iid, rows_for(iid)) for iid in ids[:2]], "m1") == [False, True]
    running = store.get_job(job.id)
    assert (running.done, running.skipped) == (2, 1)  # the progress bar says so while the job runs
    store.save_annotation(ids[3], 0, mine, Status.submitted, "bo")  # saved before the job got to it
    assert [i.id for i in store.prelabel_candidates(job.id, 2)] == [ids[2]]
    store.apply_prelabels(job.id, [(ids[2], rows_for(ids[2]))], "m1")
    assert store.prelabel_candidates(job.id, 2) == []
    finished = store.set_job_status(job.id, JobStatus.done)
    assert (finished.status, finished.done, finished.total, finished.skipped) == (JobStatus.done, 4, 4, 2)
    assert store.get_job(job.id).skipped == 2
    assert [store.get_annotation(iid).rows for iid in (ids[0], ids[3])] == [mine, mine]  # left alone
