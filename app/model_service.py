"""The predictor as the server uses it: one model on one thread, predictions cached per model_version.

A project may predict with another registered model (annotations.registry): such a model is loaded on
the same thread the first time a project's predict or pre-label job needs it, and the few used last
stay loaded (MAX_LOADED_MODELS), so switching a project's model needs no restart.

Predictions are cached with every row scoring at least `MIN_THRESHOLD` (the lowest threshold the API
accepts), so any threshold a client asks for later is answered from the cache by filtering.

The model is loaded and run on one dedicated thread, for its whole life; a person's requests go
before a pre-label job's queued batches. That serializes forward passes (on a CPU two concurrent
passes are slower than two in a row), and it keeps torch to one OpenMP worker team: each further
thread that calls torch starts a team of its own while the first one's workers keep spinning, and
every pass then takes far longer than the bare predictor's.

torch's OpenMP workers keep libgomp's default spin count (GOMP_SPINCOUNT): between two operators of
a forward pass they spin for the next one instead of sleeping. With a lower count they fall asleep
between operators and every wake-up goes through the kernel, which makes an uncached predict, what a
person waits for, slower; it would only leave a pre-label job's writer a little more of a core.
Spinning ends with the pass, so an idle server spends next to nothing on it.

New predictions are cached by that thread too, when it has nothing else to do: written beside a
forward pass (in the web server's thread pool) a cache write takes the GIL and a core from torch,
and written right after each one it delays the next back-to-back predict. So writes
wait until the model has been idle for `CACHE_IDLE_S`, or until `CACHE_BATCH` (256) are pending, and go to
the database in one transaction. Until then the pending answers are served from memory.

bench/model_thread.py: with several clients predicting at once, the thread pool behind a lock is slower.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import queue
import threading
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from annotations.schemas import MIN_THRESHOLD, PredictedRow, PredictResponse
from annotations.store import Store
from rowdetr.inference import ModelImage, Prediction
from rowdetr.predictors import TORCH, load_predictor, runtime_of

if TYPE_CHECKING:
    from rowdetr.predictors import RowPredictor

T = TypeVar("T")

CACHE_IDLE_S = 0.05  # write pending predictions once the model has had nothing to do this long
CACHE_BATCH = 256  # ... or once this many are pending (each flush delays back-to-back predicts: few, large ones)
#: Registry models kept loaded besides the server's own: a project's model is loaded on its first predict, and
#: the least recently used one is dropped past this (a few projects switch models; each takes memory).
MAX_LOADED_MODELS = 3
log = logging.getLogger("rowdetr.model")


# Task priorities on the model's thread: what a person waits for goes before a pre-label job's next
# batch (a job queues one batch ahead, so a click would otherwise wait for two), then stopping.
INTERACTIVE, BACKGROUND, STOP = 0, 1, 2


@dataclass
class Task:
    """A call for the model's thread and the future its caller waits on."""

    fn: Callable[..., Any]
    args: tuple
    future: Future


def _to_response(prediction: Prediction) -> PredictResponse:
    """The predictor's rows as the API's answer, built unvalidated: every value is a float the model just
    made, and validating every point of every row again would add to each uncached predict."""
    rows = [PredictedRow.model_construct(u=row.coeffs[0].tolist(), v=row.coeffs[1].tolist(), score=float(row.score),
                                         polyline=np.round(row.polyline, 2).tolist(),
                                         evidence=None if row.evidence is None else round(float(row.evidence), 4))
            for row in prediction.rows]
    return PredictResponse.model_construct(model_version=prediction.model_version, rows=rows,
                                           elapsed_ms=round(prediction.elapsed_ms, 2), cached=False)


def above(response: PredictResponse, threshold: float) -> PredictResponse:
    """The same prediction with only the rows scoring at least `threshold`."""
    return response.model_copy(update={"rows": [r for r in response.rows if r.score >= threshold]})


class ModelService:
    def __init__(self, model: str | Path, store: Store, torch_threads: int | None = None, refine: bool = False,
                 field_prior: bool = False, runtime: str = TORCH, with_classical: bool = False):
        """`model`: a checkpoint path, or "classical" for the training-free detector (rowdetr.predictors);
        `refine`, `with_classical` and `field_prior`: the network's post-processes; `runtime`: torch or ONNX
        Runtime, which runs on the same thread count as torch."""
        self.store = store
        self._tasks: queue.PriorityQueue[tuple[int, int, Task | None]] = queue.PriorityQueue()
        self._order = itertools.count()  # first come, first served within a priority
        # (image id, model_version) -> new prediction not yet in the database
        self._pending: dict[tuple[int, str], PredictResponse] = {}
        self._loaded: OrderedDict[str, RowPredictor] = OrderedDict()  # registry models, least recently used first
        self._options = (refine, field_prior, runtime, with_classical)
        self._locate: Callable[[str], Path] | None = None  # model_version -> checkpoint (the registry)
        self._active: Callable[[int], str | None] = lambda project_id: None  # project -> its model_version
        self._thread = threading.Thread(target=self._serve, name="model", daemon=True)
        self._thread.start()
        self.predictor: RowPredictor
        self.torch_threads: int  # what the model's thread runs with, for /api/health
        self.predictor, self.torch_threads = self._submit(self._load, model, torch_threads,
                                                          *self._options).result()
        self.runtime = runtime_of(self.predictor)  # for /api/health

    @staticmethod
    def _load(model: str | Path, torch_threads: int | None, refine: bool, field_prior: bool, runtime: str,
              with_classical: bool) -> tuple[RowPredictor, int]:
        """The predictor and the thread count torch uses on this thread (torch's own default if None); ONNX
        Runtime gets the same count."""
        import torch

        if torch_threads:
            torch.set_num_threads(torch_threads)
        threads = torch.get_num_threads()
        return load_predictor(model, refine=refine, field_prior=field_prior, runtime=runtime, threads=threads,
                              with_classical=with_classical), threads

    @property
    def model_version(self) -> str:
        """What the server's own model's predictions are stored under (its version and post-processes)."""
        return self.predictor.model_version

    @property
    def network_version(self) -> str:
        """The server's own model as the registry knows it: the checkpoint's version."""
        return getattr(self.predictor, "network_version", self.predictor.model_version)

    def prediction_version(self, model_version: str) -> str:
        """A registry model's predictions are stored under its version marked with this server's
        post-processes (refinement, field prior), as the server's own are."""
        return model_version.removesuffix(self._postprocess) + self._postprocess

    @property
    def _postprocess(self) -> str:
        return self.predictor.model_version.removeprefix(self.network_version)

    def use_registry(self, locate: Callable[[str], Path], active: Callable[[int], str | None]) -> None:
        """Where registry models are found (`locate`) and which one a project uses (`active`, None: the
        server's own); read at every predict, so a project's new model takes effect at once."""
        self._locate, self._active = locate, active

    def version_for(self, project_id: int) -> str:
        """The registry model_version a project's predicts and pre-label jobs use now."""
        return self._active(project_id) or self.network_version

    def predictor_for(self, model_version: str | None) -> RowPredictor:
        """The predictor of a model version, loaded on the model's thread if it is not in memory."""
        return self._submit(self._predictor, model_version).result()

    def _predictor(self, model_version: str | None) -> RowPredictor:
        """On the model's thread: the server's own predictor, or a registry model's from the LRU (loaded if missing).
        `model_version`: the registry's, or its prediction_version."""
        if model_version is not None:
            model_version = model_version.removesuffix(self._postprocess) if self._postprocess else model_version
        if model_version is None or model_version == self.network_version:
            return self.predictor
        predictor = self._loaded.pop(model_version, None)
        if predictor is None:
            if self._locate is None:
                raise LookupError(f"model_version {model_version!r}: this server has no model registry")
            refine, field_prior, runtime, with_classical = self._options
            predictor = load_predictor(self._locate(model_version), refine=refine, field_prior=field_prior,
                                       runtime=runtime, threads=self.torch_threads, with_classical=with_classical)
            log.info("loaded model %s", predictor.model_version)
        self._loaded[model_version] = predictor
        while len(self._loaded) > MAX_LOADED_MODELS:
            self._loaded.popitem(last=False)
        return predictor

    def predict_raw(self, images: list[ModelImage | bytes], threshold: float, batch_size: int = 8,
                    model_version: str | None = None) -> Future[list[Prediction]]:
        """The predictor's own results (rows >= threshold), to be computed on the model's thread: the future is
        returned at once, so a caller can get its next inputs ready meanwhile (`predictor.prepare` decodes
        them off the model's thread; encoded images are decoded on it). `model_version`: a registry model's."""
        return self._submit(self._predict_batch, model_version, images, threshold, batch_size, priority=BACKGROUND)

    def _predict_batch(self, model_version: str | None, images: list[ModelImage | bytes], threshold: float,
                       batch_size: int) -> list[Prediction]:
        return self._predictor(model_version).predict_batch(images, threshold, False, batch_size)

    def predict_bytes(self, data: bytes, model_version: str | None = None) -> Future[PredictResponse]:
        """The prediction of an image this server does not store (a Label Studio task's), every row down to
        MIN_THRESHOLD, on the model's thread before any job's batch; nothing is cached, as it has no image id.
        `model_version`: a registry model's (None: the server's own)."""
        return self._submit(self._predict_bytes, model_version, data)

    def _predict_bytes(self, model_version: str | None, data: bytes) -> PredictResponse:
        return _to_response(self._predictor(model_version).predict(data, threshold=MIN_THRESHOLD))

    def run(self, fn: Callable[..., T], *args: Any) -> T:
        """Run `fn(*args)` on the model's thread (e.g. a predict with intermediates for inspection)."""
        return self._submit(fn, *args).result()

    def close(self) -> None:
        """Finish the queued work, write the pending predictions, stop the thread."""
        self._tasks.put((STOP, next(self._order), None))
        self._thread.join()

    async def predict_image(self, image_id: int, project_id: int | None = None) -> PredictResponse:
        """The prediction of a stored image by its project's active model: from the cache, else computed
        (and cached later). Without a project: by the server's own model.

        Awaited on the event loop: the lookups run in a worker thread and the forward pass on the
        model's thread, so the loop itself never waits for the database or torch.
        """
        def lookup() -> tuple[str, PredictResponse | None, Path]:
            version = (self.model_version if project_id is None
                       else self.prediction_version(self.version_for(project_id)))
            return version, *self.store.prediction_or_file(image_id, version)  # NotFound for a deleted image

        version, cached, path = await asyncio.to_thread(lookup)
        if cached is not None:
            return cached
        pending = self._pending.get((image_id, version))
        if pending is not None:
            return pending.model_copy(update={"cached": True})
        return await asyncio.wrap_future(self._submit(self._predict_file, image_id, path, version))

    def known_predictions(self, image_id: int) -> list[PredictResponse]:
        """Every prediction this server has made of an image, of any model version, computing nothing."""
        pending = [response for iid, response in self.pending_predictions() if iid == image_id]
        return [*pending, *self.store.all_predictions(image_id)]

    def pending_predictions(self) -> list[tuple[int, PredictResponse]]:
        """(image id, prediction) of every answer not yet in the store's cache. Read it before the store: a
        prediction leaves `_pending` only after it is written, so it is found in one or the other."""
        return [(iid, response) for (iid, _), response in list(self._pending.items())]

    def _submit(self, fn: Callable[..., T], *args: Any, priority: int = INTERACTIVE) -> Future[T]:
        future: Future[T] = Future()
        self._tasks.put((priority, next(self._order), Task(fn, args, future)))
        return future

    def _serve(self) -> None:
        """The model's thread: run tasks by priority, then in order; write pending predictions when idle or many."""
        while True:
            try:
                _, _, task = self._tasks.get(timeout=CACHE_IDLE_S if self._pending else None)
            except queue.Empty:
                self._write_pending()
                continue
            if task is None:
                self._write_pending()
                return
            if task.future.set_running_or_notify_cancel():
                try:
                    task.future.set_result(task.fn(*task.args))
                except BaseException as error:  # the caller gets it; the thread goes on
                    task.future.set_exception(error)
            if len(self._pending) >= CACHE_BATCH:
                self._write_pending()

    def _predict_file(self, image_id: int, path: Path, model_version: str) -> PredictResponse:
        predictor = self._predictor(model_version)
        response = _to_response(predictor.predict(path.read_bytes(), threshold=MIN_THRESHOLD))
        self._pending[(image_id, response.model_version)] = response
        return response

    def _write_pending(self) -> None:
        if not self._pending:
            return
        items = list(self._pending.items())
        try:
            # images deleted meanwhile are passed over
            self.store.put_predictions([(image_id, response) for (image_id, _), response in items])
        except Exception:  # the answers were given: only the cache misses them
            log.exception("could not cache %d predictions", len(items))
        for key, _ in items:
            self._pending.pop(key, None)
