"""The uncertainty-first queue (`GET /api/projects/{pid}/next?order=uncertain`) on a running server.

A real `rowdetr serve` (the shipped demo model, SQLite) scores the images with real forward passes of
each image and its mirror. Which image must come first is known by construction: a field of noise
against clear synthetic fields, or images of identical pixels (so every forward pass gives the same
rows) whose stored model candidates differ only in how close their scores sit to the threshold.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest
import test_ui
from models import tiny_checkpoint
from playwright.sync_api import expect
from samples import synthetic_png
from users import new_user

from annotations.schemas import PredictedRow, PredictResponse, ProjectCreate, Status
from annotations.store import Store
from annotations.uncertainty import UncertaintyStore
from rowdetr.inference import decode_image

chromium, open_page = test_ui.chromium, test_ui.open_page  # fixtures

AMBIGUOUS = 0.02  # above the threshold by this: still a row the editor shows, but a coin toss


@pytest.fixture(scope="module")
def store(server):
    """The server's own database, opened beside it (SQLite in WAL mode takes a second connection)."""
    opened = Store(f"sqlite:///{server.data_dir / 'rowdetr.db'}", server.data_dir / "images")
    yield opened
    opened.close()


def new_project(admin, files: dict[str, bytes]) -> tuple[int, list[int]]:
    response = admin.post("/api/projects", json={"name": f"uncertain-{time.monotonic_ns()}"})
    assert response.status_code == 201, response.text
    pid = response.json()["id"]
    uploaded = admin.post(f"/api/projects/{pid}/images",
                          files=[("files", (name, data, "image/png")) for name, data in files.items()])
    assert uploaded.status_code == 201, uploaded.text
    return pid, [image["id"] for image in uploaded.json()]


def same_pixels(seed: int, count: int) -> dict[str, bytes]:
    """`count` PNG files of one synthetic field, each compressed differently: other bytes, the same pixels."""
    pixels = cv2.cvtColor(decode_image(synthetic_png(seed)), cv2.COLOR_RGB2BGR)
    files = {f"copy_{level}.png": cv2.imencode(".png", pixels, [cv2.IMWRITE_PNG_COMPRESSION, level])[1].tobytes()
             for level in range(1, count + 1)}
    assert len(set(files.values())) == count
    return files


def noise_png(seed: int) -> bytes:
    pixels = np.random.default_rng(seed).integers(0, 256, (384, 640, 3), dtype=np.uint8)
    return cv2.imencode(".png", pixels)[1].tobytes()


def next_uncertain(client, pid: int, **params) -> int:
    response = client.get(f"/api/projects/{pid}/next", params={"order": "uncertain", **params})
    assert response.status_code == 200, response.text
    return response.json()["id"]


def cached_prediction(admin, store: Store, iid: int) -> PredictResponse:
    """The server's prediction of an image, once it has written it to its cache."""
    response = admin.post(f"/api/images/{iid}/predict", json={"threshold": 0.05})
    assert response.status_code == 200, response.text
    version = response.json()["model_version"]
    deadline = time.monotonic() + 30
    while (cached := store.get_prediction(iid, version)) is None:
        assert time.monotonic() < deadline, "the server never cached its prediction"
        time.sleep(0.05)
    return cached


def with_scores(prediction: PredictResponse, threshold: float, ambiguous: int) -> PredictResponse:
    """The prediction with the first `ambiguous` of its shown rows just above the threshold, the other shown
    rows sure (0.99): the same rows are shown, only the model's certainty about them differs."""
    rows, made_ambiguous = [], 0
    for row in prediction.rows:
        if row.score >= threshold:
            score = threshold + AMBIGUOUS if made_ambiguous < ambiguous else 0.99
            made_ambiguous += score < 0.99
            row = PredictedRow.model_validate({**row.model_dump(), "score": score})
        rows.append(row)
    return prediction.model_copy(update={"rows": rows})


def shown_rows(prediction: PredictResponse, threshold: float) -> int:
    return sum(row.score >= threshold for row in prediction.rows)


def test_the_image_the_model_is_least_sure_of_comes_first_and_its_score_is_kept(server, admin, store):
    files = {"clear_a.png": synthetic_png(0), "noise.png": noise_png(1), "clear_b.png": synthetic_png(2)}
    pid, (clear_a, noise, clear_b) = new_project(admin, files)
    labeler = new_user(admin, projects=[pid])
    with server.client(labeler["token"]) as client:
        assert next_uncertain(client, pid) == noise, "noise is the model's least certain field"
    version = cached_prediction(admin, store, clear_a).model_version
    scores = UncertaintyStore(store).scores(pid, version)
    assert set(scores) == {clear_a, noise, clear_b}, "every waiting image is scored, once, for the active model"
    assert scores[noise] > max(scores[clear_a], scores[clear_b])

    in_order = new_user(admin, projects=[pid])
    with server.client(in_order["token"]) as client:
        response = client.get(f"/api/projects/{pid}/next")
        assert response.json()["id"] == clear_a, "the default order is unchanged: the first free upload"


def test_holds_keep_two_labelers_apart_and_skip_moves_down_the_ranking(server, admin, store):
    pid, (sure, half, unsure) = new_project(admin, same_pixels(3, 3))
    threshold = admin.get(f"/api/projects/{pid}").json()["threshold"]
    real = cached_prediction(admin, store, sure)
    shown = shown_rows(real, threshold)
    assert shown >= 2, "the field needs rows the model shows for their scores to differ"
    store.put_predictions([(sure, with_scores(real, threshold, 0)), (half, with_scores(real, threshold, shown // 2)),
                           (unsure, with_scores(real, threshold, shown))])

    first, second, third, fourth = (new_user(admin, projects=[pid]) for _ in range(4))
    with (server.client(first["token"]) as one, server.client(second["token"]) as two,
          server.client(third["token"]) as three, server.client(fourth["token"]) as four):
        assert next_uncertain(one, pid) == unsure
        assert next_uncertain(two, pid) == half, "the least certain image is held by the first labeler"
        assert next_uncertain(one, pid) == unsure, "a labeler's own hold comes first"
        assert next_uncertain(one, pid, skip=unsure) == sure, "skip passes the held one by, down the ranking"
        assert next_uncertain(three, pid) == unsure, "a skipped image is given back"
        response = four.get(f"/api/projects/{pid}/next", params={"order": "uncertain"})
        assert response.status_code == 404, "three images, three labelers: nothing is left"


def test_after_a_model_switch_the_new_model_ranks_the_queue(server, admin, store, tmp_path):
    pid, (first_sure, first_unsure) = new_project(admin, same_pixels(4, 2))
    threshold = admin.get(f"/api/projects/{pid}").json()["threshold"]
    real = cached_prediction(admin, store, first_sure)
    old_version = real.model_version
    shown = shown_rows(real, threshold)
    assert shown >= 1
    store.put_predictions([(first_sure, with_scores(real, threshold, 0)),
                           (first_unsure, with_scores(real, threshold, shown))])
    labeler = new_user(admin, projects=[pid])
    with server.client(labeler["token"]) as client:
        assert next_uncertain(client, pid) == first_unsure
        assert client.post(f"/api/images/{first_unsure}/release").status_code == 204

        tiny = tiny_checkpoint(tmp_path, seed=11)
        imported = admin.post("/api/models", files={"file": ("tiny.pt", tiny.read_bytes(), "application/octet-stream")})
        assert imported.status_code == 201, imported.text
        switched = admin.put(f"/api/projects/{pid}/model", json={"model_version": imported.json()["model_version"]})
        assert switched.status_code == 200, switched.text
        new_version = cached_prediction(admin, store, first_sure).model_version
        assert new_version != old_version
        # The new model is sure where the old one was not, and the other way round.
        store.put_predictions([
            (first_sure, with_scores(real, threshold, shown).model_copy(update={"model_version": new_version})),
            (first_unsure, with_scores(real, threshold, 0).model_copy(update={"model_version": new_version}))])
        assert next_uncertain(client, pid) == first_sure, "the queue is ranked by the project's new model"
    scores = UncertaintyStore(store)
    assert set(scores.scores(pid, new_version)) == {first_sure, first_unsure}, "rescored with the new model"
    old = scores.scores(pid, old_version)
    assert old[first_unsure] > old[first_sure], "the old model's scores are kept for a roll back"


def test_a_pre_label_jobs_rows_are_the_candidates_of_its_model(server, admin, store):
    pid, ids = new_project(admin, {"a.png": synthetic_png(8), "b.png": synthetic_png(9)})
    started = admin.post(f"/api/projects/{pid}/prelabel", json={})
    assert started.status_code == 202, started.text
    deadline = time.monotonic() + 120
    while (job := admin.get(f"/api/jobs/{started.json()['id']}").json())["status"] in ("queued", "running"):
        assert time.monotonic() < deadline, job
        time.sleep(0.1)
    assert job["status"] == "done", job
    threshold = admin.get(f"/api/projects/{pid}").json()["threshold"]
    waiting = UncertaintyStore(store).unscored(pid, [Status.prelabeled], job["model_version"], threshold, 10)
    assert [image.image_id for image in waiting] == ids
    for image in waiting:
        stored = admin.get(f"/api/images/{image.image_id}/annotation").json()["rows"]
        assert stored, "the job wrote the model's rows"
        assert image.candidates is not None, "no forward pass is needed for what the job stored"
        assert [row.score for row in image.candidates] == [row["score"] for row in stored]
    assert UncertaintyStore(store).unscored(pid, [Status.prelabeled], "another-model", threshold, 10)[0].candidates \
        is None, "another model's rows are not its candidates"


def test_an_unknown_order_is_refused_naming_the_field_and_holds_nothing(server, admin):
    pid, (iid,) = new_project(admin, {"field.png": synthetic_png(5)})
    labeler = new_user(admin, projects=[pid])
    with server.client(labeler["token"]) as client:
        response = client.get(f"/api/projects/{pid}/next", params={"order": "random"})
        assert response.status_code == 422
        assert response.json()["detail"].startswith("query.order: ")
        assert "uncertain" in response.json()["detail"]
    assert admin.get(f"/api/images/{iid}").json()["held_by"] is None


def test_the_queue_page_hands_out_the_least_certain_image_and_remembers_the_order(server, admin, open_page):
    files = {"clear.png": synthetic_png(6), "noise.png": noise_png(7)}
    pid, (clear, noise) = new_project(admin, files)
    labeler = new_user(admin, projects=[pid])
    page = open_page(labeler, f"#/p/{pid}")
    order = page.get_by_label("queue order")
    expect(order).to_have_value("upload")
    order.select_option(label="Least certain first")
    page.get_by_role("button", name="Next image").click()
    expect(page).to_have_url(f"{server.url}/#/i/{noise}")
    page.goto(f"{server.url}/#/p/{pid}")
    expect(page.get_by_label("queue order")).to_have_value("uncertain")
    assert clear < noise, "in upload order the clear field would have come first"


@pytest.fixture
def database_store(db_url, tmp_path):
    """A store of its own on SQLite and on PostgreSQL (conftest's db_url)."""
    opened = Store(db_url, tmp_path / "images")
    yield opened
    opened.close()


def test_the_ranked_claim_hands_each_image_to_one_labeler_on_both_databases(database_store):
    store = database_store
    pid = store.create_project(ProjectCreate(name="ranked")).id
    ids = [store.add_image(pid, f"{i}.png", noise_png(100 + i)).id for i in range(6)]
    version = "model-a"
    UncertaintyStore(store).put({iid: float(rank) for rank, iid in enumerate(ids[:5])}, version, 0.5)  # ids[5]: none
    todo = [Status.unlabeled]
    assert store.next_image(pid, "first", todo, rank_by=version).id == ids[4], "the highest score first"
    assert store.next_image(pid, "second", todo, rank_by="model-b").id == ids[0], \
        "another model's scores do not count: unscored images by id"
    barrier = threading.Barrier(6)

    def claim(i: int):
        barrier.wait()
        return store.next_image(pid, f"user{i}", todo, rank_by=version)

    with ThreadPoolExecutor(6) as pool:
        got = list(pool.map(claim, range(6)))
    handed = [image.id for image in got if image is not None]
    assert sorted(handed) == sorted(ids[1:4] + ids[5:]), "every free image once, none twice"
    assert got.count(None) == 2
