"""Background pre-labeling: one worker thread that runs the store's queued jobs in batches.

A job's state lives in the database, not in this thread: a batch's rows and the job's cursor are
committed together (`Store.apply_prelabels`), so after a crash or restart `start()` picks up every
queued or running job and continues after the last image it finished, writing no image twice.
While one batch is written (a second thread), the next is predicted, so the job runs at the
predictor's batch speed. Cancellation is seen between batches (a cancelled job has no next images).
"""

from __future__ import annotations

import logging
import queue
import threading
import uuid
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from annotations.schemas import Job, JobStatus, PredictResponse, Row, RowSource
from annotations.store import Store
from rowdetr.inference import Prediction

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


def model_row(u: list[float], v: list[float], score: float, polyline) -> Row:
    """One predicted row as a stored row: source model, the model's own curve, a few vertices to edit."""
    return Row(id=uuid.uuid4().hex[:12], points=vertices_along(polyline), u=list(u), v=list(v),
               source=RowSource.model, score=round(float(score), 4))


def model_rows(prediction: PredictResponse | Prediction, threshold: float) -> list[Row]:
    """A prediction's rows above `threshold` as stored rows: from the cache's response or the predictor's own."""
    if isinstance(prediction, PredictResponse):
        return [model_row(r.u, r.v, r.score, r.polyline) for r in prediction.rows
                if r.score >= threshold and len(r.polyline) >= 2]
    return [model_row(r.coeffs[0].tolist(), r.coeffs[1].tolist(), r.score, r.polyline) for r in prediction.rows
            if r.score >= threshold and len(r.polyline) >= 2]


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

    def _run(self, job_id: int) -> None:
        job = self.store.get_job(job_id)
        if not job.status.active:
            return
        self.store.set_job_status(job_id, JobStatus.running)
        writing: Future | None = None
        after: int | None = None  # the last image handed to the writer
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="prelabel-write") as writer:
            try:
                while not self._stop.is_set():
                    # No images once the job is cancelled, too: then "done" below leaves it cancelled.
                    batch = self.store.prelabel_candidates(job_id, self.batch_size, after=after)
                    if not batch:
                        if writing is not None:
                            writing.result()
                        self.store.set_job_status(job_id, JobStatus.done)
                        return
                    predictions = self._predict(batch, job.params.threshold)
                    if writing is not None:
                        writing.result()  # batches commit in order: the cursor only moves forward
                    writing = writer.submit(self._write, job, batch, predictions)
                    after = batch[-1].id
            finally:
                if writing is not None:
                    writing.result()

    def _write(self, job: Job, batch: list, predictions: list[PredictResponse | Prediction | Exception]) -> None:
        """Commit one batch: consecutive good images together, each failed image on its own."""
        model_version = self.model.model_version
        written: list[tuple[int, list[Row]]] = []  # ascending ids
        for image, prediction in zip(batch, predictions, strict=True):
            if isinstance(prediction, Exception):
                if written:
                    self.store.apply_prelabels(job.id, written, model_version)
                written = []
                self.store.fail_prelabel(job.id, image.id, str(prediction))
            else:
                written.append((image.id, model_rows(prediction, job.params.threshold)))
        if written:
            self.store.apply_prelabels(job.id, written, model_version)

    def _predict(self, batch: list, threshold: float) -> list[PredictResponse | Prediction | Exception]:
        """Predict a batch, answering from the cache where possible; a bad image fails alone.

        Fresh predictions stay the predictor's own objects, made at the job's threshold, and are not
        cached: the job stores its rows as annotations, which is what the editor opens, and skipping
        the conversion and the cache write keeps the job at the predictor's speed.
        """
        cached = self.store.get_predictions([image.id for image in batch], self.model.model_version)
        missing = [image for image in batch if image.id not in cached]
        fresh: dict[int, Prediction | Exception] = {}
        if missing:
            files = self.store.image_files([image.id for image in missing])
            paths = [files[image.id] for image in missing]
            try:
                answers = self.model.predict_raw(paths, threshold, batch_size=self.batch_size)
                fresh = dict(zip([image.id for image in missing], answers, strict=True))
            except Exception:
                for image, path in zip(missing, paths, strict=True):  # find the image that broke the batch
                    try:
                        fresh[image.id] = self.model.predict_raw([path], threshold, batch_size=1)[0]
                    except Exception as error:
                        fresh[image.id] = error
        return [cached.get(image.id) or fresh[image.id] for image in batch]
