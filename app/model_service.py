"""The predictor as the server uses it: one model, one lock, predictions cached per model_version.

Predictions are cached with every row scoring at least `CACHE_FLOOR`, so any threshold a client asks
for later is answered from the cache by filtering. The lock serializes forward passes: on a CPU two
concurrent passes are slower than two in a row, and the model is not re-entrant on every device.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from annotations.schemas import PredictedRow, PredictResponse
from annotations.store import Store
from rowdetr.inference import Prediction, Predictor

CACHE_FLOOR = 0.01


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
    def __init__(self, predictor: Predictor, store: Store):
        self.predictor = predictor
        self.store = store
        self._lock = threading.Lock()

    @property
    def model_version(self) -> str:
        return self.predictor.model_version

    def predict_files(self, paths: list[Path], batch_size: int = 8) -> list[PredictResponse]:
        """Uncached batch prediction (rows >= CACHE_FLOOR), one response per file, in order."""
        images = [path.read_bytes() for path in paths]
        with self._lock:
            predictions = self.predictor.predict_batch(images, threshold=CACHE_FLOOR, batch_size=batch_size)
        return [_to_response(p) for p in predictions]

    def predict_image(self, image_id: int) -> PredictResponse:
        """The cached prediction of a stored image, computed and cached on first use."""
        cached = self.store.get_prediction(image_id, self.model_version)
        if cached is not None:
            return cached
        response = self.predict_files([self.store.image_file(image_id)], batch_size=1)[0]
        self.store.put_prediction(image_id, response)
        return response
