"""The predictor as the server uses it: one model, one lock, predictions cached per model_version.

Predictions are cached with every row scoring at least `MIN_THRESHOLD` (the lowest threshold the API
accepts), so any threshold a client asks for later is answered from the cache by filtering.

The model is loaded and run on one dedicated thread, for its whole life. That serializes forward
passes (on a CPU two concurrent passes are slower than two in a row), and it keeps torch to one
OpenMP worker team: each further thread that calls torch starts a team of its own while the first
one's workers keep spinning, and every pass then took twice as long as the bare predictor's
(measured: 16 ms in the loading thread, 33 ms from a second thread).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from annotations.schemas import MIN_THRESHOLD, PredictedRow, PredictResponse
from annotations.store import Store
from rowdetr.inference import Prediction, Predictor

T = TypeVar("T")
log = logging.getLogger("rowdetr.model")


def _to_response(prediction: Prediction) -> PredictResponse:
    rows = []
    for row in prediction.rows:
        rows.append(PredictedRow(u=row.coeffs[0].tolist(), v=row.coeffs[1].tolist(), score=float(row.score),
                                 polyline=np.round(row.polyline, 2).tolist()))
    return PredictResponse(model_version=prediction.model_version, rows=rows,
                           elapsed_ms=round(prediction.elapsed_ms, 2))


def above(response: PredictResponse, threshold: float) -> PredictResponse:
    """The same prediction with only the rows scoring at least `threshold`."""
    return response.model_copy(update={"rows": [r for r in response.rows if r.score >= threshold]})


class ModelService:
    def __init__(self, checkpoint: Path, store: Store, torch_threads: int | None = None):
        self.store = store
        self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="model")
        self.predictor: Predictor = self._thread.submit(self._load, checkpoint, torch_threads).result()

    @staticmethod
    def _load(checkpoint: Path, torch_threads: int | None) -> Predictor:
        import torch

        if torch_threads:
            torch.set_num_threads(torch_threads)
        return Predictor.from_checkpoint(checkpoint)

    @property
    def model_version(self) -> str:
        return self.predictor.model_version

    def predict_raw(self, paths: list[Path], threshold: float, batch_size: int = 8) -> list[Prediction]:
        """The predictor's own results for files (rows >= threshold), computed on the model's thread."""
        images = [path.read_bytes() for path in paths]
        return self.run(self.predictor.predict_batch, images, threshold, False, batch_size)

    def run(self, fn: Callable[..., T], *args: Any) -> T:
        """Run `fn(*args)` on the model's thread (e.g. a predict with intermediates for inspection)."""
        return self._thread.submit(fn, *args).result()

    def close(self) -> None:
        self._thread.shutdown(wait=True)

    async def predict_image(self, image_id: int) -> PredictResponse:
        """The prediction of a stored image: from the cache, else computed and then cached.

        Awaited on the event loop, the forward pass on the model's thread: no hop through the web
        server's thread pool, which cost ~1 ms per hop on this machine. The cache write is queued on
        the model's thread behind the forward pass: the labeler does not wait for it, and it never
        runs beside the next forward pass. Run beside it (in the thread pool), the write's Python
        work took the GIL and a core from torch and slowed every back-to-back predict by ~7 ms.
        """
        cached, path = self.store.prediction_or_file(image_id, self.model_version)
        if cached is not None:
            return cached
        response = await asyncio.wrap_future(self._thread.submit(self._predict_file, path))
        self._thread.submit(self._cache, image_id, response)
        return response

    def _predict_file(self, path: Path) -> PredictResponse:
        return _to_response(self.predictor.predict(path.read_bytes(), threshold=MIN_THRESHOLD))

    def _cache(self, image_id: int, response: PredictResponse) -> None:
        try:
            self.store.put_prediction(image_id, response)
        except Exception:  # e.g. the image was deleted meanwhile: the answer was given, only the cache misses
            log.exception("could not cache the prediction of image %d", image_id)
