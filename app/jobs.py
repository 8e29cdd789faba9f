"""Background pre-labeling: one worker thread that runs the store's queued jobs in batches.

A job's state lives in the database, not in this thread: a batch's rows and the job's cursor are
committed together (`Store.apply_prelabels`), so after a crash or restart `start()` picks up every
queued or running job and continues after the last image it finished, writing no image twice.
The model never waits for this thread: while it predicts one batch, the next is gathered (its images
chosen, its files read and decoded) and queued behind it, and the batch before is written by a second thread.
Without that queueing the model would idle between batches, and a job would fall well behind the bare
predictor's batch rate (bench/server.py compares the two).
Cancellation is seen between batches: a cancelled job has no next images, and the batch already
queued is predicted but not written (`Store.apply_prelabels` writes nothing for an inactive job).

A job stores every row the model scores at least MIN_THRESHOLD, with its score, as the editor's own
pre-labels are: the job's threshold is the project's display threshold (`Store.create_job`), so the
editor's slider hides and shows a job's pre-labels exactly as it does the ones it predicts itself.

Several server processes may share one database: a job is run by the process that holds its lease
(annotations.leases). The worker claims the oldest active job nobody else holds, renews the lease from
a second thread while it runs, and stops a job whose lease another process took over (its writes are
fenced by the lease in the store as well). A process that dies leaves its job to whichever process
claims it after the lease expires, which goes on after the committed cursor.

Nothing a job does can end the thread: a job that raises ends as failed with the reason, a job whose
project was deleted under it (the job went with it) is treated as cancelled, and anything else that
escapes is caught by a supervisor that logs it and starts the loop again, so later jobs still run.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import queue
import threading
import uuid
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from annotations.leases import DEFAULT_LEASE_SECONDS, process_name
from annotations.schemas import MIN_THRESHOLD, Image, Job, JobStatus, PredictResponse, Row, RowSource
from annotations.store import NotFound, Store
from rowdetr.inference import ImageDecodeError, ModelImage, Prediction

from .model_service import ModelService

if TYPE_CHECKING:
    from rowdetr.predictors import RowPredictor

log = logging.getLogger("rowdetr.jobs")

EDIT_VERTICES = 8  # vertices a pre-labelled row gets: few enough to drag, enough to follow a curve
VANISHED = "pre-label job %d was deleted with its project: treated as cancelled"
RESTART_PAUSE_S = 1.0  # after a crash the worker waits this long, so that a failing database is not hammered


def _round_cents(x: float) -> float:
    """x to 0.01 px as the editor rounds (`Math.round(x * 100) / 100`: the product, then halves up).

    Python's `round(x, 2)` rounds the exact binary value half to even, so 0.125 or 1.115 would land 0.01 px
    away from the editor's vertices for the same polyline; this repeats the editor's operations instead.
    """
    scaled = x * 100
    whole = math.floor(scaled)
    return (whole + (scaled - whole >= 0.5)) / 100


def vertices_along(polyline: np.ndarray | list[list[float]], count: int = EDIT_VERTICES) -> list[list[float]]:
    """`count` points evenly spaced by arc length along a polyline (both ends included), rounded to 0.01 px.

    The browser's `verticesAlong` (static/js/geometry.js) makes the same vertices bit for bit from a
    prediction, so both do the same float operations in the same order; tests/test_js_fit.py holds them
    together. Plain Python, not numpy: a row's polyline has too few points for numpy's per-call
    cost to pay off, and this runs for every row a pre-label batch writes.
    """
    points = polyline.tolist() if isinstance(polyline, np.ndarray) else polyline
    if len(points) <= count:
        return [[_round_cents(x), _round_cents(y)] for x, y in points]
    arc = [0.0]
    for (x0, y0), (x1, y1) in itertools.pairwise(points):
        dx, dy = x1 - x0, y1 - y0
        arc.append(arc[-1] + math.sqrt(dx * dx + dy * dy))  # not math.hypot: its last bit can differ
    vertices = []
    segment = 0  # points[segment] -> points[segment + 1] holds the target
    for k in range(count):
        target = arc[-1] * k / (count - 1)
        while segment < len(points) - 2 and arc[segment + 1] < target:
            segment += 1
        span = arc[segment + 1] - arc[segment]
        # Clamped: arc[-1] * k / (count - 1) can land an ulp past the end for the last vertex.
        t = min(max((target - arc[segment]) / span, 0.0), 1.0) if span > 0 else 0.0
        (x0, y0), (x1, y1) = points[segment], points[segment + 1]
        vertices.append([_round_cents(x0 + t * (x1 - x0)), _round_cents(y0 + t * (y1 - y0))])
    return vertices


def model_row(u: list[float], v: list[float], score: float, polyline) -> Row:
    """One predicted row as a stored row: source model, the model's own curve, a few vertices to edit.

    Built without validation (`model_construct`): every value is the model's own float, and
    validating every row of every image again would be a large part of a pre-label batch's write.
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


@dataclass
class Batch:
    """A batch of a job's images as the model needs it: what the cache already answers, the others decoded.

    Decoded here, on the job's thread, at the model's input size: the model's thread only runs the model.
    """

    images: list[Image]
    cached: dict[int, PredictResponse]
    # image id -> model input (or the file's bytes, for a backend that decodes them itself), in the batch's order
    decoded: dict[int, ModelImage | bytes] = field(default_factory=dict)
    unreadable: dict[int, OSError | ImageDecodeError] = field(default_factory=dict)  # image id -> why it is unreadable


class PrelabelRunner:
    def __init__(self, store: Store, model: ModelService, batch_size: int = 8,
                 lease_seconds: float = DEFAULT_LEASE_SECONDS, owner: str | None = None):
        self.store = store
        self.model = model
        self.batch_size = batch_size
        self.leases = store.job_leases(owner or process_name(), lease_seconds)
        # Another process's expired lease is looked for this often; a job queued here wakes the worker at once.
        self.poll_seconds = lease_seconds / 4
        self._wake: queue.Queue[None] = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._supervise, name="prelabel", daemon=True)
        self._renewer = threading.Thread(target=self._keep_lease, name="prelabel-lease", daemon=True)
        self._held: int | None = None  # the job this process runs now
        self._lost = threading.Event()  # ... whose lease another process has taken over
        self._given_up: set[int] = set()  # jobs that crashed the worker loop: not claimed again by this process
        self.restarts = 0  # how often the supervisor had to start the worker loop again

    @property
    def owner(self) -> str:
        return self.leases.owner

    def start(self) -> None:
        """Start the worker, which claims every job left active by an earlier run (resume) and every new one."""
        self._thread.start()
        self._renewer.start()

    def submit(self, job: Job) -> None:
        self._wake.put(None)

    def stop(self, timeout: float = 30.0) -> None:
        """Finish the image in hand and stop; an unfinished job stays active, its lease given back."""
        self._stop.set()
        self._wake.put(None)
        for thread in (self._thread, self._renewer):
            if thread.is_alive():
                thread.join(timeout)

    def _keep_lease(self) -> None:
        """Renew the lease of the job in hand three times per lease; note when another process has it."""
        while not self._stop.wait(self.leases.seconds / 3):
            held = self._held
            try:
                if held is not None and not self.leases.renew(held) and held == self._held:
                    log.warning("pre-label job %d is no longer this process's (cancelled, or its lease taken over): "
                                "stopping it", held)
                    self._lost.set()
            except Exception:  # the database is away: the next renewal tries again, before the lease ends
                log.exception("renewing the lease of pre-label job %s failed", held)

    def _supervise(self) -> None:
        """The worker thread: the job loop, started again after anything it did not handle itself.

        `_attempt` ends a job that fails; what escapes it is a fault of the runner or the store (say, a
        record it cannot read even to mark failed), and must cost that one job, not every later one.
        """
        while True:
            try:
                self._work()
                return
            except Exception:
                self.restarts += 1
                if self._held is not None:
                    self._given_up.add(self._held)
                    self._held = None
                log.exception("the pre-label worker crashed; restarting it (restart %d)", self.restarts)
                if self._stop.wait(RESTART_PAUSE_S):
                    return

    def _work(self) -> None:
        while not self._stop.is_set():
            claim = self.leases.claim(exclude=self._given_up)
            if claim is None:
                with contextlib.suppress(queue.Empty):
                    self._wake.get(timeout=self.poll_seconds)
                continue
            if claim.previous_owner not in (None, self.owner):
                log.info("taking over pre-label job %d from %s (its lease expired)", claim.job_id, claim.previous_owner)
            self._lost.clear()
            self._held = claim.job_id
            self._attempt(claim.job_id)
            if self._stop.is_set() and not self._lost.is_set():
                self.leases.release(claim.job_id)
            self._held = None

    def _halted(self) -> bool:
        """The job in hand must stop: the server is stopping, or another process took the job's lease."""
        return self._stop.is_set() or self._lost.is_set()

    def _attempt(self, job_id: int) -> None:
        """Run one job; one that raises ends as failed with the reason, one that vanished as cancelled."""
        try:
            self._run(job_id)
        except Exception as error:  # a job must never take the worker down with it
            if self._vanished(job_id):
                return
            log.exception("pre-label job %d failed", job_id)
            try:
                self.store.set_job_status(job_id, JobStatus.failed, message=f"{type(error).__name__}: {error}",
                                          lease_owner=self.owner)
            except NotFound:  # deleted between the two calls
                log.warning(VANISHED, job_id)

    def _vanished(self, job_id: int) -> bool:
        """Whether the job is gone, which only deleting its project does: it is then as good as cancelled."""
        try:
            self.store.get_job(job_id)
        except NotFound:
            log.warning(VANISHED, job_id)
            return True
        return False

    def _run(self, job_id: int) -> None:
        job = self.store.get_job(job_id)
        if not job.status.active:
            return
        self.store.set_job_status(job_id, JobStatus.running, lease_owner=self.owner)
        # The model the job was queued with (its project's active one then), loaded on the model's thread.
        version = job.model_version or self.model.model_version
        predictor = self.model.predictor_for(version)
        threshold = MIN_THRESHOLD  # every candidate; the job's own threshold is what the editor shows first
        writing: Future | None = None
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="prelabel-write") as writer:
            try:
                batch = self._gather(job_id, None, version, predictor)
                forward = self._forward(batch, threshold, version)
                while not self._halted():
                    if batch is None:  # also once the job is cancelled: then "done" below leaves it cancelled
                        if writing is not None:
                            writing.result()
                        self.store.set_job_status(job_id, JobStatus.done, lease_owner=self.owner)
                        return
                    # The next batch is gathered and queued for the model while it predicts this one, so
                    # it never waits for this thread (or the writer) between batches.
                    upcoming = self._gather(job_id, batch.images[-1].id, version, predictor)
                    upcoming_forward = self._forward(upcoming, threshold, version)
                    predictions = self._predictions(batch, forward, threshold, version)
                    if writing is not None:
                        writing.result()  # batches commit in order: the cursor only moves forward
                    writing = writer.submit(self._write, job, batch.images, predictions)
                    batch, forward = upcoming, upcoming_forward
            finally:
                if writing is not None:
                    writing.result()

    def _write(self, job: Job, batch: list, predictions: list[PredictResponse | Prediction | Exception]) -> None:
        """Commit one batch: consecutive good images together, each failed image on its own."""
        model_version = job.model_version or self.model.model_version
        written: list[tuple[int, list[Row]]] = []  # ascending ids
        for image, prediction in zip(batch, predictions, strict=True):
            if isinstance(prediction, Exception):
                if written:
                    self.store.apply_prelabels(job.id, written, model_version, lease_owner=self.owner)
                written = []
                self.store.fail_prelabel(job.id, image.id, str(prediction), lease_owner=self.owner)
            else:
                written.append((image.id, model_rows(prediction, MIN_THRESHOLD)))
        if written:
            self.store.apply_prelabels(job.id, written, model_version, lease_owner=self.owner)

    def _gather(self, job_id: int, after: int | None, version: str | None = None,
                predictor: RowPredictor | None = None) -> Batch | None:
        """The job's next batch, ready for `predictor` (the server's own model's by default); None when no
        image is left (or the job was cancelled)."""
        images = self.store.prelabel_candidates(job_id, self.batch_size, after=after)
        if not images:
            return None
        version, predictor = version or self.model.model_version, predictor or self.model.predictor
        batch = Batch(images, cached=self.store.get_predictions([image.id for image in images], version))
        missing = [image.id for image in images if image.id not in batch.cached]
        files = self.store.image_files(missing) if missing else {}
        for image_id in missing:
            try:
                batch.decoded[image_id] = self._model_input(predictor, files[image_id])
            except (OSError, ImageDecodeError) as error:
                batch.unreadable[image_id] = error
        return batch

    def _model_input(self, predictor: RowPredictor, path: Path) -> ModelImage | bytes:
        """An image as `_predict` takes it: decoded here at the model's input size, off the model's thread."""
        return predictor.prepare(path)

    def _predict(self, inputs: list[ModelImage | bytes], threshold: float, batch_size: int, version: str
                 ) -> Future[list[Prediction]]:
        """The model's pass, queued on the model's thread. Another backend (app.ray_prelabel) replaces this
        and `_model_input`; the store's writes and the cursor stay the same."""
        return self.model.predict_raw(inputs, threshold, batch_size, version)

    def _forward(self, batch: Batch | None, threshold: float, version: str) -> Future[list[Prediction]] | None:
        """The model's pass over the batch's uncached images, queued on the model's thread; None if there are none."""
        if batch is None or not batch.decoded:
            return None
        return self._predict(list(batch.decoded.values()), threshold, self.batch_size, version)

    def _predictions(self, batch: Batch, forward: Future[list[Prediction]] | None, threshold: float, version: str
                     ) -> list[PredictResponse | Prediction | Exception]:
        """A batch's predictions in order: cached, the forward pass's, or the error of an image that broke.

        Fresh predictions stay the predictor's own objects, made at MIN_THRESHOLD, and are not
        cached: the job stores its rows as annotations, which is what the editor opens, and skipping
        the conversion and the cache write keeps the job at the predictor's speed.
        """
        fresh: dict[int, Prediction | Exception] = dict(batch.unreadable)
        try:
            if forward is not None:
                fresh.update(zip(batch.decoded, forward.result(), strict=True))
        except Exception:
            for image_id, data in batch.decoded.items():  # find the image that broke the batch
                try:
                    fresh[image_id] = self._predict([data], threshold, 1, version).result()[0]
                except Exception as error:
                    fresh[image_id] = error
        return [batch.cached.get(image.id) or fresh[image.id] for image in batch.images]
