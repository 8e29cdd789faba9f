"""What a reviewer is shown, as the server stores it: who submitted an image and the labelers' active time on
it, and the comments reviewers pin to points of the image. A real `rowdetr serve` process; the upgrade of a
database made before these columns existed runs on SQLite and PostgreSQL.
"""

from __future__ import annotations

import time

import pytest
import sqlalchemy as sa
from samples import synthetic_png
from users import new_user

from annotations.schemas import ProjectCreate
from annotations.store import Store

ROW = {"points": [[100.0, 190.0], [130.0, 100.0], [170.0, 5.0]]}
WIDTH, HEIGHT = 320, 192


@pytest.fixture()
def image(admin) -> dict:
    """An unlabeled WIDTH x HEIGHT image of a new project."""
    project = admin.post("/api/projects", json={"name": f"review{time.monotonic_ns()}"})
    assert project.status_code == 201, project.text
    files = [("files", ("field.png", synthetic_png(700, (WIDTH, HEIGHT)), "image/png"))]
    uploaded = admin.post(f"/api/projects/{project.json()['id']}/images", files=files)
    assert uploaded.status_code == 201, uploaded.text
    return uploaded.json()[0]


def member(server, admin, role: str, pid: int):
    user = new_user(admin, role, projects=(pid,))
    client = server.client(user["token"])
    client.name = user["name"]
    return client


@pytest.fixture()
def labeler(server, admin, image):
    with member(server, admin, "labeler", image["project_id"]) as client:
        yield client


@pytest.fixture()
def reviewer(server, admin, image):
    with member(server, admin, "reviewer", image["project_id"]) as client:
        yield client


def put(client, iid: int, base: int, **fields):
    return client.put(f"/api/images/{iid}/annotation", json={"base_version": base, "rows": [ROW], **fields})


def image_of(admin, iid: int) -> dict:
    response = admin.get(f"/api/images/{iid}")
    assert response.status_code == 200, response.text
    return response.json()


def annotation_of(admin, iid: int) -> dict:
    response = admin.get(f"/api/images/{iid}/annotation")
    assert response.status_code == 200, response.text
    return response.json()


def test_active_seconds_add_up_over_the_labelers_saves_and_the_submitter_is_named(admin, image, labeler, reviewer):
    iid = image["id"]
    assert (image_of(admin, iid)["active_seconds"], image_of(admin, iid)["submitted_by"]) == (0.0, None)
    assert put(labeler, iid, 0, seconds_spent=40.5).status_code == 200
    assert put(labeler, iid, 1, seconds_spent=20.0, status="submitted").status_code == 200
    assert (image_of(admin, iid)["active_seconds"], image_of(admin, iid)["submitted_by"]) == (60.5, labeler.name)
    # The reviewer's time on a submitted image is review, not labeling: it does not count.
    assert put(reviewer, iid, 2, seconds_spent=15.0, status="rejected", comment="left row short").status_code == 200
    assert image_of(admin, iid)["active_seconds"] == 60.5
    # The labeler fixes the rejected image: that time is labeling again.
    assert put(labeler, iid, 3, seconds_spent=9.5, status="submitted").status_code == 200
    assert image_of(admin, iid)["active_seconds"] == 70.0
    # The image list carries both too, so a review page can show them without another request.
    listed = admin.get(f"/api/projects/{image['project_id']}/images").json()["items"]
    assert [(i["id"], i["submitted_by"], i["active_seconds"]) for i in listed] == [(iid, labeler.name, 70.0)]


def test_a_stale_save_adds_no_seconds(admin, image, labeler):
    iid = image["id"]
    assert put(labeler, iid, 0, seconds_spent=30.0).status_code == 200
    assert put(labeler, iid, 0, seconds_spent=99.0).status_code == 409
    assert image_of(admin, iid)["active_seconds"] == 30.0


def test_reviewer_pins_are_stored_kept_over_the_labelers_saves_and_removable(admin, image, labeler, reviewer):
    iid = image["id"]
    assert put(labeler, iid, 0, status="submitted").status_code == 200
    pins = [{"x": 12.5, "y": 40.0, "text": "this row goes on to the edge"},
            {"x": float(WIDTH), "y": 0.0, "text": "missing row here", "author": "someone else"}]
    saved = put(reviewer, iid, 1, status="rejected", comment="see the pins", pins=pins)
    assert saved.status_code == 200, saved.text
    # the server names the author: a new pin is the saver's, whatever the client wrote
    expected = [{**pin, "author": reviewer.name} for pin in pins]
    assert saved.json()["pins"] == expected
    assert annotation_of(admin, iid)["pins"] == expected

    # The labeler's saves send no pins: they stay as the reviewer left them.
    assert put(labeler, iid, 2, status="submitted").status_code == 200
    assert annotation_of(admin, iid)["pins"] == expected
    refused = put(labeler, iid, 3, pins=[])
    assert refused.status_code == 403 and refused.json()["detail"].startswith("pins: only reviewers")
    assert annotation_of(admin, iid)["version"] == 3

    # The reviewer removes one; the other keeps its author.
    kept = put(reviewer, iid, 3, pins=[expected[1]])
    assert kept.status_code == 200, kept.text
    assert annotation_of(admin, iid)["pins"] == [expected[1]]
    # Every revision keeps the pins it had.
    assert admin.get(f"/api/images/{iid}/history/2").json()["pins"] == expected


@pytest.mark.parametrize(("pin", "field", "reason"), [
    ({"x": WIDTH + 0.5, "y": 10.0, "text": "off"}, "pins[0].x", f"lies outside the {WIDTH}x{HEIGHT} image"),
    ({"x": 10.0, "y": -1.0, "text": "off"}, "pins[0].y", f"lies outside the {WIDTH}x{HEIGHT} image"),
    ({"x": 10.0, "y": 10.0, "text": ""}, "pins[0].text", "at least 1 character"),
    ({"x": 10.0, "y": 10.0, "text": "   "}, "pins[0].text", "must not be blank"),
    ({"x": 10.0, "y": 10.0, "text": "x" * 501}, "pins[0].text", "at most 500 characters"),
    ({"x": 10.0, "y": 10.0, "text": "bell \x07"}, "pins[0].text", "control character U+0007"),
    ({"x": 10.0, "y": 10.0}, "pins[0].text", "Field required"),
    ({"x": 10.0, "y": 10.0, "text": "a", "colour": "red"}, "pins[0].colour", "unknown field"),
])
def test_a_bad_pin_is_a_422_naming_it_and_nothing_is_stored(admin, image, labeler, reviewer, pin, field, reason):
    iid = image["id"]
    assert put(labeler, iid, 0, status="submitted", seconds_spent=5.0).status_code == 200
    before = annotation_of(admin, iid), image_of(admin, iid)
    good = {"x": 1.0, "y": 1.0, "text": "fine"}
    refused = put(reviewer, iid, 1, status="rejected", comment="fix", pins=[pin, good])
    assert refused.status_code == 422, refused.text
    assert refused.json()["detail"].startswith(f"{field}: ") and reason in refused.json()["detail"]
    assert (annotation_of(admin, iid), image_of(admin, iid)) == before


def test_too_many_pins_are_refused(admin, image, labeler, reviewer):
    iid = image["id"]
    assert put(labeler, iid, 0, status="submitted").status_code == 200
    refused = put(reviewer, iid, 1, pins=[{"x": 1.0, "y": 1.0, "text": f"pin {i}"} for i in range(101)])
    assert refused.status_code == 422 and refused.json()["detail"].startswith("pins: ")
    assert annotation_of(admin, iid)["version"] == 1


def test_a_restore_keeps_the_current_pins(admin, image, labeler, reviewer):
    iid = image["id"]
    assert put(labeler, iid, 0).status_code == 200
    assert put(reviewer, iid, 1, pins=[{"x": 5.0, "y": 5.0, "text": "look here"}]).status_code == 200
    restored = labeler.post(f"/api/images/{iid}/history/1/restore", json={"base_version": 2})
    assert restored.status_code == 200, restored.text
    assert restored.json()["version"] == 3
    assert [p["text"] for p in annotation_of(admin, iid)["pins"]] == ["look here"]


def test_an_older_database_gets_the_new_columns_with_its_data_kept(db_url, tmp_path):
    """A data folder made before submitted_by, active_seconds and pins: opening it adds them."""
    store = Store(db_url, tmp_path / "images")
    iid = store.add_image(store.create_project(ProjectCreate(name="old")).id, "a.png",
                          synthetic_png(3, (WIDTH, HEIGHT))).id
    with store.engine.begin() as connection:
        for table, column in (("images", "submitted_by"), ("images", "active_seconds"), ("revisions", "pins")):
            connection.exec_driver_sql(f"ALTER TABLE {table} DROP COLUMN {column}")
    store.close()

    store = Store(db_url, tmp_path / "images")
    columns = {table: {c["name"] for c in sa.inspect(store.engine).get_columns(table)}
               for table in ("images", "revisions")}
    assert {"submitted_by", "active_seconds"} <= columns["images"] and "pins" in columns["revisions"]
    image = store.get_image(iid)
    assert (image.filename, image.submitted_by, image.active_seconds) == ("a.png", None, 0.0)
    store.close()
