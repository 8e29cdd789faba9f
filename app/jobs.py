"""Background pre-labeling: one worker thread that runs the store's queued jobs in batches.

A job's state lives in the database, not in this thread: each image's rows and the job's cursor are
committed together (`Store.apply_prelabel`), so after a crash or restart `resume()` picks up every
queued or running job and continues after the last image it finished, writing no image twice.
Cancellation is checked between batches and between images.
"""

from __future__ import annotations

import logging
import queue
import threading
import uuid

import numpy as np

from annotations.schemas import Job, JobStatus, PredictResponse, Row, RowSource
from annotations.store import Store

from .model_service import ModelService

log = logging.getLogger("rowdetr.jobs")

EDIT_VERTICES = 8  # vertices a pre-labelled row gets: few enough to drag, enough to follow a curve


def vertices_along(polyline: list[list[float]], count: int = EDIT_VERTICES) -> list[list[float]]:
    """`count` points evenly spaced by arc length along a polyline (both ends included)."""
    points = np.asarray(polyline, dtype=np.float64)
    if len(points) <= count:
        return points.round(2).tolist()
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    targets = np.linspace(0.0, arc[-1], count)
    xs = np.interp(targets, arc, points[:, 0])
    ys = np.interp(targets, arc, points[:, 1])
    return np.stack([xs, ys], axis=1).round(2).tolist()


def model_rows(prediction: PredictResponse, threshold: float) -> list[Row]:
    """A prediction's rows above `threshold` as stored rows (source model, the model's own curve)."""
    rows = []
    for predicted in prediction.rows:
        if predicted.score < threshold or len(predicted.polyline) < 2:
            continue
        rows.append(Row(id=uuid.uuid4().hex[:12], points=vertices_along(predicted.polyline), u=predicted.u,
                        v=predicted.v, source=RowSource.model, score=round(predicted.score, 4)))
    return rows


class PrelabelRunner:
    def __init__(self, store: Store, model: ModelService, batch_size: int = 8):
        self.store = store
        self.model = model
        self.batch_size = batch_size
        self._queue: queue.Queue[int] = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, name="prelabel", daemon=True)

    def start(self) -> None:
        """Start the worker and queue every job left active by an earlier run (resume)."""
        for job in self.store.active_jobs():
            log.info("resuming pre-label job %d at %d/%d", job.id, job.done, job.total)
            self._queue.put(job.id)
        self._thread.start()

    def submit(self, job: Job) -> None:
        self._queue.put(job.id)

    def stop(self, timeout: float = 30.0) -> None:
        """Finish the image in hand and stop; unfinished jobs stay active in the database."""
        self._stop.set()
        self._queue.put(-1)
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _work(self) -> None:
        while not self._stop.is_set():
            job_id = self._queue.get()
            if job_id < 0 or self._stop.is_set():
                return
            try:
                self._run(job_id)
            except Exception as error:  # a job must never take the worker down with it
                log.exception("pre-label job %d failed", job_id)
                self.store.set_job_status(job_id, JobStatus.failed, message=f"{type(error).__name__}: {error}")

    def _cancelled(self, job_id: int) -> bool:
        return self.store.get_job(job_id).status == JobStatus.cancelled

    def _run(self, job_id: int) -> None:
        job = self.store.get_job(job_id)
        if not job.status.active:
            return
        self.store.set_job_status(job_id, JobStatus.running)
        model_version = self.model.model_version
        while not self._stop.is_set():
            if self._cancelled(job_id):
                return
            batch = self.store.prelabel_candidates(job_id, self.batch_size)
            if not batch:
                self.store.set_job_status(job_id, JobStatus.done)
                return
            predictions = self._predict(batch)
            for image, prediction in zip(batch, predictions, strict=True):
                if self._stop.is_set() or self._cancelled(job_id):
                    return
                if isinstance(prediction, Exception):
                    self.store.fail_prelabel(job_id, image.id, str(prediction))
                    continue
                rows = model_rows(prediction, job.params.threshold)
                self.store.apply_prelabel(job_id, image.id, rows, model_version)

    def _predict(self, batch: list) -> list[PredictResponse | Exception]:
        """Predict a batch, answering from the cache where possible; a bad image fails alone."""
        results: list[PredictResponse | Exception | None] = []
        missing = []
        for image in batch:
            cached = self.store.get_prediction(image.id, self.model.model_version)
            results.append(cached)
            if cached is None:
                missing.append(len(results) - 1)
        if missing:
            paths = [self.store.image_file(batch[i].id) for i in missing]
            try:
                fresh: list = self.model.predict_files(paths, batch_size=self.batch_size)
            except Exception:
                fresh = []
                for path in paths:  # find the image that broke the batch
                    try:
                        fresh.append(self.model.predict_files([path], batch_size=1)[0])
                    except Exception as error:
                        fresh.append(error)
            for i, response in zip(missing, fresh, strict=True):
                results[i] = response
                if isinstance(response, PredictResponse):
                    self.store.put_prediction(batch[i].id, response)
        return results  # type: ignore[return-value]
