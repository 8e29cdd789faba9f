"""The uncertainty-first labeling queue: score the project's waiting images with its active model, once.

`GET /api/projects/{pid}/next?order=uncertain` hands out the image the project's active model is least
sure about (rowdetr.uncertainty says how that is measured), so each labeled image teaches a fine-tune
the most. A score is computed once per image and model version and stored (annotations.uncertainty):
a "next" only scores the images that have none yet for the active model, at most
`MAX_SCORED_PER_REQUEST` of them, so that no labeler waits for the model to go through a whole
project; a large project's ranking fills in over its first requests, and unscored images wait behind
scored ones meanwhile. An image with stored model rows (a cached prediction, a pre-label job's rows
with that model) needs one forward pass, of its mirror image; any other needs two.
"""

from __future__ import annotations

import logging
from enum import StrEnum

import numpy as np

from annotations.schemas import MIN_THRESHOLD, Status
from annotations.store import Store
from annotations.uncertainty import UncertaintyStore, Unscored
from rowdetr.inference import ImageDecodeError, ModelImage, Prediction, decode_image
from rowdetr.uncertainty import ScoredRow, uncertainty

from .model_service import ModelService

#: Images a single "next" scores at most: a few seconds of a CPU's model time.
MAX_SCORED_PER_REQUEST = 64
BATCH = 8  # images per forward pass while scoring
log = logging.getLogger("rowdetr.queue")


class QueueOrder(StrEnum):
    upload = "upload"  # by id: the order the images were uploaded in
    uncertain = "uncertain"  # the active model's least certain image first


def _scored_rows(prediction: Prediction) -> list[ScoredRow]:
    return [ScoredRow(float(row.score), np.asarray(row.polyline, dtype=float)) for row in prediction.rows]


def score_waiting_images(store: Store, model: ModelService, pid: int, statuses: list[Status], threshold: float,
                         limit: int = MAX_SCORED_PER_REQUEST) -> str:
    """Score up to `limit` of the project's images in `statuses` that its active model has not scored at
    `threshold`; the prediction version the scores are stored under (what `Store.next_image` ranks by)."""
    version = model.prediction_version(model.version_for(pid))
    scores = UncertaintyStore(store)
    waiting = scores.unscored(pid, statuses, version, threshold, limit)
    if not waiting:
        return version
    predictor = model.predictor_for(version)
    inputs: list[ModelImage] = []  # per image: its mirror, and the image itself where nothing is stored
    readable: list[Unscored] = []
    found: dict[int, float] = {}
    for image in waiting:
        try:
            pixels = decode_image(image.path)
        except (OSError, ImageDecodeError) as error:  # scored as certain: it cannot be labeled anyway
            log.warning("image %d cannot be scored: %s", image.image_id, error)
            found[image.image_id] = 0.0
            continue
        readable.append(image)
        inputs.append(predictor.prepare(np.ascontiguousarray(pixels[:, ::-1])))
        if image.candidates is None:
            inputs.append(predictor.prepare(pixels))
    # A batch at a time on the model's thread, so that other labelers' predicts get in between.
    predictions = iter([prediction for start in range(0, len(inputs), BATCH)
                        for prediction in model.run(predictor.predict_batch, inputs[start:start + BATCH],
                                                    MIN_THRESHOLD, False, BATCH)])
    for image in readable:
        flipped = _scored_rows(next(predictions))
        candidates = image.candidates if image.candidates is not None else _scored_rows(next(predictions))
        found[image.image_id] = uncertainty(candidates, flipped, threshold, image.width)
    scores.put(found, version, threshold)
    return version
