"""The server's model thread with the shipped demo model: answers first, caches when idle, loses nothing."""

from __future__ import annotations

import asyncio
import time

import pytest

from annotations.rows import make_rows
from annotations.schemas import ProjectCreate, RowInput, RowSource, Status
from annotations.store import NotFound, Store
from app import model_service
from app.model_service import ModelService
from app.routes import projects
from rowdetr.data.synthetic import generate
from rowdetr.inference import DEFAULT_THRESHOLD, encode_image
from rowdetr.weights import default_checkpoint


@pytest.fixture
def store(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'rowdetr.db'}", tmp_path / "images")
    yield store
    store.close()


def add_field_images(store: Store, name: str, count: int) -> list[int]:
    pid = store.create_project(ProjectCreate(name=name)).id
    return [store.add_image(pid, f"{i}.jpg", encode_image(generate("mixed", i, (320, 192)).image, ".jpg")).id
            for i in range(count)]


def test_new_predictions_are_answered_then_cached(store, monkeypatch):
    monkeypatch.setattr(model_service, "CACHE_IDLE_S", 3600.0)  # only a full batch or close() writes
    monkeypatch.setattr(model_service, "CACHE_BATCH", 3)
    ids = add_field_images(store, "field", 4)
    model = ModelService(default_checkpoint(), store, torch_threads=1)
    try:
        first = asyncio.run(model.predict_image(ids[0]))
        assert not first.cached
        assert first.rows
        again = asyncio.run(model.predict_image(ids[0]))  # pending: from memory, not a second forward pass
        assert again.cached
        assert again.rows == first.rows
        assert again.elapsed_ms == first.elapsed_ms
        assert store.get_prediction(ids[0], model.model_version) is None  # not written yet
        for iid in ids[1:3]:
            asyncio.run(model.predict_image(iid))
        model.run(lambda: None)  # the model thread has passed the third answer: the batch is written
        assert store.get_predictions(ids[:3], model.model_version).keys() == set(ids[:3])
        fourth = asyncio.run(model.predict_image(ids[3]))
    finally:
        model.close()
    stored = store.get_prediction(ids[3], model.model_version)  # close() writes what is pending
    assert stored.rows == fourth.rows
    assert stored.cached


def test_an_idle_model_writes_its_pending_predictions(store, monkeypatch):
    monkeypatch.setattr(model_service, "CACHE_IDLE_S", 0.01)
    iid = add_field_images(store, "field", 1)[0]
    model = ModelService(default_checkpoint(), store, torch_threads=1)
    try:
        answer = asyncio.run(model.predict_image(iid))
        deadline = time.monotonic() + 10.0
        while store.get_prediction(iid, model.model_version) is None:
            assert time.monotonic() < deadline, "the idle model never wrote its pending prediction"
            time.sleep(0.01)
        assert store.get_prediction(iid, model.model_version).rows == answer.rows
    finally:
        model.close()


def test_a_deleted_image_does_not_cost_the_others_their_cache(store, monkeypatch):
    monkeypatch.setattr(model_service, "CACHE_IDLE_S", 3600.0)
    kept = add_field_images(store, "keep", 1)[0]
    gone = add_field_images(store, "gone", 1)[0]
    model = ModelService(default_checkpoint(), store, torch_threads=1)
    try:
        asyncio.run(model.predict_image(kept))
        asyncio.run(model.predict_image(gone))
        store.delete_project(store.get_image(gone).project_id)
        with pytest.raises(NotFound):  # its pending answer is not served for an image that is gone
            asyncio.run(model.predict_image(gone))
    finally:
        model.close()
    assert store.get_prediction(kept, model.model_version) is not None
    with pytest.raises(NotFound):
        store.get_image(gone)


def test_a_persons_request_goes_before_a_jobs_queued_batches(store):
    """A labeler who opens an image during a pre-label job waits for the batch in progress, not the ones queued."""
    model = ModelService(default_checkpoint(), store, torch_threads=1)
    try:
        image = encode_image(generate("mixed", 3, (320, 192)).image, ".jpg")
        finished: list[str] = []
        busy = model.predict_raw([image] * 2, 0.5, 2)  # the batch in progress ...
        queued = [model.predict_raw([image] * 2, 0.5, 2) for _ in range(2)]  # ... and the job's next ones
        for name, future in zip(["job 2", "job 3"], queued, strict=True):
            future.add_done_callback(lambda _, name=name: finished.append(name))
        model.run(lambda: finished.append("person"))  # an interactive call, e.g. an inspection's forward pass
        assert finished[0] == "person", finished
        assert len(busy.result()) == 2
        for future in queued:
            future.result()
        assert finished == ["person", "job 2", "job 3"]
    finally:
        model.close()


def test_a_reviewers_changes_count_answers_the_model_has_not_cached_yet(store, monkeypatch):
    """GET /changes right after a labeler saved a pre-labeled image: its answer may still wait to be cached."""
    monkeypatch.setattr(model_service, "CACHE_IDLE_S", 3600.0)  # only close() writes
    pid = store.create_project(ProjectCreate(name="changes")).id
    iid = store.add_image(pid, "0.jpg", encode_image(generate("mixed", 0, (320, 192)).image, ".jpg")).id
    model = ModelService(default_checkpoint(), store, torch_threads=1)
    try:
        prediction = asyncio.run(model.predict_image(iid))
        assert store.get_prediction(iid, model.model_version) is None  # answered, not cached
        accepted = make_rows([RowInput(points=row.polyline[::4] + [row.polyline[-1]], score=row.score,
                                       source=RowSource.model)  # as the editor sends them back
                              for row in prediction.rows if row.score >= DEFAULT_THRESHOLD], 320, 192)
        assert accepted, "the demo model finds the rows of a mixed image"
        store.save_annotation(iid, 0, accepted, Status.submitted, "ana", seconds_spent=20.0)
        [changes] = projects.model_changes(pid, store, model, None)
    finally:
        model.close()
    assert changes.model_version == prediction.model_version, "the image counts as pre-labeled"
    assert (changes.images, changes.offered, changes.accepted, changes.added) == (1, len(accepted), len(accepted), 0)
