"""The labeling workflow's rules, enforced by the server whatever the client: a real `rowdetr serve` process.

A rejection says what to fix; a reviewed image is a reviewer's to change; another user's hold stops a save
unless the client takes the image over; rows that claim to be the model's are rows the server predicted.
The store's part (decided inside its write transaction) also runs on SQLite and PostgreSQL directly.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time

import pytest
from samples import synthetic_png, zip_of
from users import new_user

from annotations.rows import make_rows
from annotations.schemas import ProjectCreate, Role, RowInput, RowSource, Status
from annotations.store import HeldByOther, ReviewLocked, Store, VersionConflict
from app import model_service
from app.jobs import vertices_along
from app.model_service import ModelService
from rowdetr.weights import default_checkpoint

HUMAN_ROW = {"points": [[100.0, 190.0], [130.0, 100.0], [170.0, 5.0]]}
NO_PREDICTION = "the server made no such prediction for this image; send source human"




@pytest.fixture()
def images(admin) -> list[dict]:
    """A new project's two unlabeled 320x192 images."""
    project = admin.post("/api/projects", json={"name": f"wf{time.monotonic_ns()}"})
    assert project.status_code == 201, project.text
    files = [("files", (f"field_{i}.png", synthetic_png(500 + i, (320, 192)), "image/png")) for i in range(2)]
    uploaded = admin.post(f"/api/projects/{project.json()['id']}/images", files=files)
    assert uploaded.status_code == 201, uploaded.text
    return uploaded.json()


@pytest.fixture()
def image(images) -> dict:
    return images[0]


def person(server, admin, role: str, pid: int):
    """A new member of project `pid` with `role` (POST /api/users) and their client, knowing name and token."""
    user = new_user(admin, role, projects=(pid,))
    with server.client(user["token"]) as client:
        client.name, client.token = user["name"], user["token"]
        yield client


@pytest.fixture()
def labeler(server, admin, image):
    yield from person(server, admin, "labeler", image["project_id"])


@pytest.fixture()
def other_labeler(server, admin, image):
    yield from person(server, admin, "labeler", image["project_id"])


@pytest.fixture()
def reviewer(server, admin, image):
    yield from person(server, admin, "reviewer", image["project_id"])


def put(client, iid: int, base: int, rows: list[dict], **fields):
    return client.put(f"/api/images/{iid}/annotation", json={"base_version": base, "rows": rows, **fields})


def stored(admin, iid: int) -> dict:
    response = admin.get(f"/api/images/{iid}/annotation")
    assert response.status_code == 200, response.text
    return response.json()


def revisions(admin, iid: int) -> int:
    return len(admin.get(f"/api/images/{iid}/history").json())


# ------------------------------------------------------------------------------------------------
# A rejection needs a comment


def test_a_rejection_needs_a_comment_and_nothing_is_stored_without_one(admin, image, labeler, reviewer):
    iid = image["id"]
    assert put(labeler, iid, 0, [HUMAN_ROW], status="submitted").status_code == 200
    for comment in ({}, {"comment": ""}, {"comment": "  \n\t "}):
        refused = put(reviewer, iid, 1, [HUMAN_ROW], status="rejected", **comment)
        assert refused.status_code == 422, (comment, refused.text)
        assert refused.json()["detail"] == "comment: a rejection needs a comment saying what to fix"
    assert (stored(admin, iid)["version"], stored(admin, iid)["status"]) == (1, "submitted")
    assert revisions(admin, iid) == 1
    rejected = put(reviewer, iid, 1, [HUMAN_ROW], status="rejected", comment="the left row stops short")
    assert rejected.status_code == 200, rejected.text
    assert (rejected.json()["status"], rejected.json()["comment"]) == ("rejected", "the left row stops short")


# ------------------------------------------------------------------------------------------------
# A reviewed image is a reviewer's to change


def test_a_labeler_cannot_save_or_restore_over_a_reviewed_image(admin, image, labeler, reviewer):
    iid = image["id"]
    assert put(labeler, iid, 0, [HUMAN_ROW], status="submitted").status_code == 200
    assert put(reviewer, iid, 1, [HUMAN_ROW], status="reviewed", comment="fine").status_code == 200
    moved = [{"points": [[300.0, 190.0], [310.0, 100.0], [320.0, 5.0]]}]
    for answer in (put(labeler, iid, 2, moved), put(labeler, iid, 2, moved, status="submitted"),
                   labeler.post(f"/api/images/{iid}/history/1/restore", json={"base_version": 2})):
        assert answer.status_code == 403, answer.text
        detail = answer.json()["detail"]
        assert detail.startswith("status: ") and "reviewed" in detail and labeler.name in detail, detail
    current = stored(admin, iid)
    assert (current["version"], current["status"], current["updated_by"]) == (2, "reviewed", reviewer.name)
    assert revisions(admin, iid) == 2
    # a reviewer (and so an admin) still may: reopen it, or restore the submitted version over it
    assert put(reviewer, iid, 2, moved).status_code == 200
    restored = admin.post(f"/api/images/{iid}/history/2/restore", json={"base_version": 3})
    assert restored.status_code == 200 and restored.json()["status"] == "reviewed"


def test_a_review_landing_during_a_labelers_saves_is_never_overtaken(server, admin, image, labeler, reviewer):
    """The labeler keeps sending the version the review is about to create; no save may land on top of it."""
    iid = image["id"]
    assert put(labeler, iid, 0, [HUMAN_ROW], status="submitted").status_code == 200
    answers: list[int] = []
    started = threading.Event()

    def hammer() -> None:
        with server.client(labeler.token) as client:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                answers.append(put(client, iid, 2, [HUMAN_ROW]).status_code)
                started.set()
                if answers[-1] != 409:  # 409 until the review is in (version 2 does not exist yet)
                    return

    thread = threading.Thread(target=hammer)
    thread.start()
    started.wait(30)
    review = put(reviewer, iid, 1, [HUMAN_ROW], status="reviewed", comment="fine")
    thread.join()
    assert review.status_code == 200, review.text
    assert set(answers) <= {403, 409} and answers[-1] == 403, answers
    current = stored(admin, iid)
    assert (current["version"], current["status"], current["updated_by"]) == (2, "reviewed", reviewer.name)


# ------------------------------------------------------------------------------------------------
# Holds


def test_another_users_hold_is_a_409_until_the_saver_takes_the_image_over(admin, image, labeler, other_labeler):
    iid = image["id"]
    taken = labeler.get(f"/api/projects/{image['project_id']}/next")
    assert taken.status_code == 200 and taken.json()["id"] == iid
    held = put(other_labeler, iid, 0, [HUMAN_ROW])
    assert held.status_code == 409, held.text
    detail = held.json()["detail"]
    assert detail.startswith("take_over: ") and labeler.name in detail and " until " in detail, detail
    assert "current" not in held.json()  # not a version conflict: nothing newer to look at
    assert stored(admin, iid)["version"] == 0 and revisions(admin, iid) == 0
    # the holder saves as always; someone else only by taking over, and the hold moves to them
    assert put(labeler, iid, 0, [HUMAN_ROW]).status_code == 200
    taken_over = put(other_labeler, iid, 1, [HUMAN_ROW], take_over=True)
    assert taken_over.status_code == 200, taken_over.text
    assert admin.get(f"/api/images/{iid}").json()["held_by"] == other_labeler.name
    back = put(labeler, iid, 2, [HUMAN_ROW])
    assert back.status_code == 409 and other_labeler.name in back.json()["detail"]
    assert stored(admin, iid)["version"] == 2 and stored(admin, iid)["updated_by"] == other_labeler.name
    # submitting hands the image back: then anyone may save without taking over
    assert put(other_labeler, iid, 2, [HUMAN_ROW], status="submitted").status_code == 200
    assert admin.get(f"/api/images/{iid}").json()["held_by"] is None
    assert put(labeler, iid, 3, [HUMAN_ROW]).status_code == 200


def test_prelabel_jobs_and_imports_are_not_stopped_by_holds(admin, images, labeler):
    pid = images[0]["project_id"]
    assert labeler.get(f"/api/projects/{pid}/next").json()["id"] == images[0]["id"]
    state = run_prelabel(admin, pid)
    assert state["status"] == "done" and state["errors"] == 0, state
    for image in images:
        assert stored(admin, image["id"])["status"] == "prelabeled"
    assert admin.get(f"/api/images/{images[0]['id']}").json()["held_by"] == labeler.name  # still theirs
    document = {"img_id": "field_0", "filename": "field_0.png", "width": 320, "height": 192, "status": "in_progress",
                "labels": [{"name": "row", "x": [20.0, 40.0], "y": [190.0, 5.0], "id": "imported"}]}
    imported = admin.post(f"/api/projects/{pid}/import", params={"format": "rowdetr"},
                          files={"file": ("labels.zip", zip_of({"labels/field_0.json": json.dumps(document)}))})
    assert imported.status_code == 200, imported.text
    assert [row["id"] for row in stored(admin, images[0]["id"])["rows"]] == ["imported"]


def run_prelabel(admin, pid: int) -> dict:
    """Pre-label a project at threshold 0.3 and wait for the job to end; the finished job."""
    job = admin.post(f"/api/projects/{pid}/prelabel", json={"threshold": 0.3})
    assert job.status_code == 202, job.text
    deadline = time.monotonic() + 120
    while (state := admin.get(f"/api/jobs/{job.json()['id']}").json())["status"] in ("queued", "running"):
        assert time.monotonic() < deadline, state
        time.sleep(0.1)
    return state




# ------------------------------------------------------------------------------------------------
# Model rows are the model's


def predicted(client, iid: int) -> list[dict]:
    response = client.post(f"/api/images/{iid}/predict", json={"threshold": 0.05})
    assert response.status_code == 200, response.text
    return response.json()["rows"]


def invented_score(known: list[float]) -> float:
    """A score no known row has (by far more than the server's tolerance)."""
    return next(s for s in (0.5 + k / 997 for k in range(400)) if all(abs(s - x) > 1e-3 for x in known))


def test_rows_claiming_the_model_must_be_what_the_server_predicted(admin, image, labeler):
    iid = image["id"]
    rows = predicted(labeler, iid)
    assert len(rows) >= 3
    best = max(rows, key=lambda r: r["score"])
    vertices = vertices_along(best["polyline"])  # what the editor makes of a pre-label
    made_up = invented_score([r["score"] for r in rows])
    shifted = [[min(x + 12.0, 319.0), y] for x, y in vertices]
    cases = [
        ([{"points": vertices, "source": "model", "score": made_up}], f"rows[0].source: {NO_PREDICTION}"),
        ([{"points": vertices, "source": "model"}], f"rows[0].source: {NO_PREDICTION}"),
        ([HUMAN_ROW, {"points": shifted, "source": "model", "score": best["score"]}],
         f"rows[1].source: {NO_PREDICTION}"),
        ([HUMAN_ROW, HUMAN_ROW, {"points": shifted, "source": "edited", "score": made_up}], "rows[2].score: "),
    ]
    for sent, detail in cases:
        refused = put(labeler, iid, 0, sent)
        assert refused.status_code == 422, (sent, refused.text)
        assert refused.json()["detail"].startswith(detail), refused.json()["detail"]
    assert stored(admin, iid)["version"] == 0 and revisions(admin, iid) == 0

    # The editor's own flow: every pre-label as predicted, one accepted and moved (edited), one drawn.
    editor_rows = [{"points": vertices_along(r["polyline"]), "source": "model", "score": r["score"]} for r in rows]
    editor_rows[0] = {**editor_rows[0], "source": "edited",
                      "points": [[x + 8.0 if i == 3 else x, y] for i, (x, y) in enumerate(editor_rows[0]["points"])]}
    saved = put(labeler, iid, 0, [*editor_rows, HUMAN_ROW])
    assert saved.status_code == 200, saved.text
    kept = saved.json()["rows"]
    assert [r["source"] for r in kept] == ["edited"] + ["model"] * (len(rows) - 1) + ["human"]
    assert [r["score"] for r in kept[:-1]] == [r["score"] for r in rows]
    # saved again unchanged, on top of that revision
    again = put(labeler, iid, 1, [{k: r[k] for k in ("id", "points", "source", "score")} for r in kept])
    assert again.status_code == 200, again.text


def test_prelabeled_and_imported_rows_save_again_but_cannot_be_altered_as_the_models(admin, image, labeler):
    iid, pid = image["id"], image["project_id"]
    assert run_prelabel(admin, pid)["status"] == "done"
    job_rows = stored(admin, iid)["rows"]
    assert len(job_rows) >= 2 and all(r["source"] == "model" for r in job_rows)
    sent = [{k: r[k] for k in ("id", "points", "source", "score")} for r in job_rows]
    assert put(labeler, iid, 1, sent).status_code == 200  # the job's rows as they are
    sent[0] = {**sent[0], "source": "edited", "points": [[x, max(y - 4.0, 0.0)] for x, y in sent[0]["points"][:-1]]}
    assert put(labeler, iid, 2, sent).status_code == 200  # accepted and edited: the job's score stays
    altered = [dict(r) for r in sent]
    altered[1]["points"] = [[x + 6.0, y] if i == 2 else [x, y] for i, (x, y) in enumerate(altered[1]["points"])]
    refused = put(labeler, iid, 3, altered)  # moved, yet still claiming to be the model's
    assert refused.status_code == 422 and refused.json()["detail"] == f"rows[1].source: {NO_PREDICTION}"
    assert stored(admin, iid)["version"] == 3

    # An import keeps the sources and scores of its file; a labeler may save those rows again, not change them.
    document = {"img_id": "field_0", "filename": "field_0.png", "width": 320, "height": 192,
                "labels": [{"name": "row", "x": [20.0, 30.0, 40.0], "y": [190.0, 100.0, 5.0], "score": 0.4242,
                            "source": "model", "id": "from-file"}]}
    imported = admin.post(f"/api/projects/{pid}/import", params={"format": "rowdetr"},
                          files={"file": ("labels.zip", zip_of({"labels/field_0.json": json.dumps(document)}))})
    assert imported.status_code == 200, imported.text
    row = stored(admin, iid)["rows"][0]
    assert (row["id"], row["source"], row["score"]) == ("from-file", "model", 0.4242)
    same = {k: row[k] for k in ("id", "points", "source", "score")}
    assert put(labeler, iid, 4, [same]).status_code == 200
    inflated = put(labeler, iid, 5, [{**same, "score": 0.9}])
    assert inflated.status_code == 422 and inflated.json()["detail"] == f"rows[0].source: {NO_PREDICTION}"


def test_known_predictions_include_those_not_yet_cached(tmp_path, monkeypatch):
    """A save right after a predict finds the model's answer before it reaches the database."""
    monkeypatch.setattr(model_service, "CACHE_IDLE_S", 3600.0)  # nothing is written until close()
    store = Store(f"sqlite:///{tmp_path / 'rowdetr.db'}", tmp_path / "images")
    pid = store.create_project(ProjectCreate(name="field")).id
    iid = store.add_image(pid, "a.png", synthetic_png(7, (320, 192))).id
    model = ModelService(default_checkpoint(), store, torch_threads=1)
    try:
        answer = asyncio.run(model.predict_image(iid))
        assert store.all_predictions(iid) == []
        assert [p.rows for p in model.known_predictions(iid)] == [answer.rows]
    finally:
        model.close()
    assert [p.rows for p in model.known_predictions(iid)] == [answer.rows]  # now from the cache
    store.close()


# ------------------------------------------------------------------------------------------------
# The store decides the review lock and holds inside its write transaction (SQLite and PostgreSQL)


def test_store_refuses_locked_and_held_images_inside_the_save(db_url, tmp_path):
    store = Store(db_url, tmp_path / "images")
    try:
        pid = store.create_project(ProjectCreate(name="field")).id
        iid = store.add_image(pid, "a.png", synthetic_png(3, (320, 192))).id
        rows = make_rows([RowInput(points=[[10.0, 180.0], [30.0, 5.0]], source=RowSource.human)], 320, 192)
        person = {"role": Role.labeler, "respect_holds": True}
        store.save_annotation(iid, 0, rows, Status.in_progress, "alice", **person)
        store.hold_image(iid, "bob", hold_seconds=600)
        with pytest.raises(HeldByOther, match="bob holds image"):
            store.save_annotation(iid, 1, rows, Status.in_progress, "alice", **person)
        with pytest.raises(VersionConflict):  # a stale version is still a conflict, whoever holds it
            store.save_annotation(iid, 0, rows, Status.in_progress, "alice", **person)
        assert store.get_annotation(iid).version == 1
        store.save_annotation(iid, 1, rows, Status.in_progress, "alice", take_over=True, hold_seconds=60, **person)
        assert store.get_image(iid).held_by == "alice"
        store.save_annotation(iid, 2, rows, Status.reviewed, "rita", role=Role.reviewer, respect_holds=True,
                              take_over=True)
        assert store.get_image(iid).held_by is None  # a verdict hands the image back
        for status in (Status.in_progress, Status.submitted):
            with pytest.raises(ReviewLocked, match="reviewed"):
                store.save_annotation(iid, 3, rows, status, "alice", **person)
        assert (store.get_annotation(iid).version, store.get_annotation(iid).status) == (3, Status.reviewed)
        # the server's own writes (an import) pass neither check
        store.hold_image(iid, "bob", hold_seconds=600)
        assert store.save_annotation(iid, 3, rows, Status.in_progress, "import").version == 4
    finally:
        store.close()
