"""Background pre-labeling: one worker thread that runs the store's queued jobs in batches.

A job's state lives in the database, not in this thread: a batch's rows and the job's cursor are
committed together (`Store.apply_prelabels`), so after a crash or restart `start()` picks up every
queued or running job and continues after the last image it finished, writing no image twice.
While one batch is written (a second thread), the next is predicted, so the job runs at the
predictor's batch speed. Cancellation is seen between batches (a cancelled job has no next images).
"""

from __future__ import annotations

import itertools
import logging
import math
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


def vertices_along(polyline: np.ndarray | list[list[float]], count: int = EDIT_VERTICES) -> list[list[float]]:
    """`count` points evenly spaced by arc length along a polyline (both ends included), rounded to 0.01 px.

    Plain Python, not numpy: a row's polyline has ~25 points, where numpy's per-call cost made this
    ~50 µs a row, most of what writing a pre-label batch cost; this takes ~10 µs.
    """
    points = polyline.tolist() if isinstance(polyline, np.ndarray) else polyline
    if len(points) <= count:
        return [[round(x, 2), round(y, 2)] for x, y in points]
    arc = [0.0]
    for (x0, y0), (x1, y1) in itertools.pairwise(points):
        arc.append(arc[-1] + math.hypot(x1 - x0, y1 - y0))
    vertices = []
    segment = 0  # points[segment] -> points[segment + 1] holds the target
    for k in range(count):
        target = arc[-1] * k / (count - 1)
        while segment < len(points) - 2 and arc[segment + 1] < target:
            segment += 1
        span = arc[segment + 1] - arc[segment]
        t = (target - arc[segment]) / span if span > 0 else 0.0
        (x0, y0), (x1, y1) = points[segment], points[segment + 1]
        vertices.append([round(x0 + t * (x1 - x0), 2), round(y0 + t * (y1 - y0), 2)])
    return vertices


def model_row(u: list[float], v: list[float], score: float, polyline) -> Row:
    """One predicted row as a stored row: source model, the model's own curve, a few vertices to edit.

    Built without validation (`model_construct`): every value is the model's own float, and
    validating ~10 rows an image was a fifth of a pre-label batch's write time.
    """
    return Row.model_construct(id=uuid.uuid4().hex[:12], label="row", points=vertices_along(polyline), u=list(u),
                               v=list(v), source=RowSource.model, score=round(float(score), 4))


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
