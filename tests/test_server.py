"""End-to-end tests of the labeling server: a real `rowdetr serve` process on 127.0.0.1.

The model is the shipped demo checkpoint, the database SQLite in a temporary data folder.
"""

from __future__ import annotations

import io
import json
import math
import re
import subprocess
import sys
import threading
import time
import zipfile

import cv2
import httpx
import numpy as np
import pytest
from live_server import LiveServer
from samples import synthetic_png
from users import user_token

from annotations.schemas import MIN_THRESHOLD
from rowdetr.data.synthetic import generate
from rowdetr.inference import encode_image


def upload(client, pid: int, files: dict[str, bytes]):
    return client.post(f"/api/projects/{pid}/images",
                       files=[("files", (name, data, "image/png")) for name, data in files.items()])


@pytest.fixture()
def project(admin):
    name = f"p{time.monotonic_ns()}"
    response = admin.post("/api/projects", json={"name": name})
    assert response.status_code == 201, response.text
    return response.json()


@pytest.fixture()
def image(admin, project):
    response = upload(admin, project["id"], {"field.png": synthetic_png(11)})
    assert response.status_code == 201, response.text
    return response.json()[0]


# ------------------------------------------------------------------------------------------------
# The labeling round trip


def test_health_names_model_and_database(server):
    with server.client(token=None) as anonymous:
        health = anonymous.get("/api/health").json()
    assert health["status"] == "ok"
    assert health["model_version"].startswith("demo-")
    assert health["database"] == "sqlite"


def test_api_docs_work_offline(server):
    with server.client(token=None) as anonymous:
        page = anonymous.get("/docs").text
        scripts = re.findall(r'(?:src|href)="([^"]+\.(?:js|css))"', page)
        assert scripts
        assert [src for src in scripts if not src.startswith("/")] == []  # nothing from a CDN
        for src in scripts:
            assert anonymous.get(src).status_code == 200, src
        assert "/api/images/{iid}/annotation" in anonymous.get("/openapi.json").json()["paths"]


def test_upload_predict_edit_save_export_import(admin, project, server):
    pid = project["id"]
    files = {f"row_{i}.png": synthetic_png(100 + i) for i in range(3)}
    created = upload(admin, pid, files).json()
    assert [(c["filename"], c["width"], c["height"]) for c in created] == [(n, 640, 384) for n in files]
    assert admin.get(f"/api/projects/{pid}").json()["counts"]["unlabeled"] == 3
    iid = created[0]["id"]
    assert admin.get(f"/api/images/{iid}/file").content == files["row_0.png"]

    first = admin.post(f"/api/images/{iid}/predict", json={"threshold": 0.5}).json()
    assert first["model_version"] == admin.get("/api/health").json()["model_version"]
    assert 3 <= len(first["rows"]) <= 12
    assert not first["cached"]
    again = admin.post(f"/api/images/{iid}/predict", json={"threshold": 0.5}).json()
    assert again["cached"]
    assert again["rows"] == first["rows"]
    strict = admin.post(f"/api/images/{iid}/predict", json={"threshold": 0.99}).json()
    assert [r["score"] for r in strict["rows"] if not r["score"] >= 0.99] == []
    assert len(strict["rows"]) <= len(first["rows"])

    # accept the predictions, move one vertex of the first row, draw a new row
    rows = [{"points": r["polyline"][::4] + [r["polyline"][-1]], "source": "model", "score": r["score"]}
            for r in first["rows"]]
    rows[0]["points"][0] = [rows[0]["points"][0][0] + 5.0, rows[0]["points"][0][1]]
    rows[0]["source"] = "edited"
    rows.append({"points": [[10.0, 380.0], [30.0, 200.0], [60.0, 20.0]]})
    saved = admin.put(f"/api/images/{iid}/annotation", json={"base_version": 0, "rows": rows})
    assert saved.status_code == 200, saved.text
    annotation = admin.get(f"/api/images/{iid}/annotation").json()
    assert saved.json() == annotation  # the save answers with what is stored, to the microsecond
    assert annotation["version"] == 1
    assert annotation["status"] == "in_progress"
    assert annotation["updated_by"] == "admin"
    assert [r["source"] for r in annotation["rows"]][-2:] == ["model", "human"]
    assert annotation["rows"][0]["source"] == "edited"
    drawn = annotation["rows"][-1]
    fit = admin.post("/api/fit", json={"points": drawn["points"], "width": 640, "height": 384}).json()
    assert drawn["u"] == fit["u"]
    assert drawn["v"] == fit["v"]

    for fmt in ("rowdetr", "labelme", "cvat"):
        exported = admin.get(f"/api/projects/{pid}/export", params={"format": fmt})
        assert exported.status_code == 200, exported.text
        assert "attachment" in exported.headers["content-disposition"]
        assert project["name"] in exported.headers["content-disposition"]
        other = admin.post("/api/projects", json={"name": f"{project['name']}-{fmt}"}).json()
        upload(admin, other["id"], files)
        imported = admin.post(f"/api/projects/{other['id']}/import", params={"format": fmt},
                              files={"file": ("export", exported.content)})
        assert imported.status_code == 200, imported.text
        copies = admin.get(f"/api/projects/{other['id']}/images").json()["items"]
        copy = next(c for c in copies if c["filename"] == "row_0.png")
        back = admin.get(f"/api/images/{copy['id']}/annotation").json()
        keys = ("id", "label", "points", "u", "v", "source", "score")
        assert [{k: r[k] for k in keys} for r in back["rows"]] == [{k: r[k] for k in keys}
                                                                   for r in annotation["rows"]], fmt


def test_export_names_the_file_after_any_project_name(admin):
    project = admin.post("/api/projects", json={"name": f"Feld Süd {time.monotonic_ns()} ✓"}).json()
    exported = admin.get(f"/api/projects/{project['id']}/export", params={"format": "cvat"})
    assert exported.status_code == 200
    assert "filename*=UTF-8''Feld%20S%C3%BCd" in exported.headers["content-disposition"]


def test_huge_ids_are_not_found_or_refused_not_a_server_error(admin):
    huge = 2**70
    for path in (f"/api/images/{huge}", f"/api/projects/{huge}/images", f"/api/jobs/{huge}",
                 f"/api/images/1/history/{huge}"):
        assert admin.get(path).status_code == 422, path
    assert admin.get(f"/api/images/{2**63 - 1}").status_code == 404
    bad = admin.put("/api/images/1/annotation", json={"base_version": huge, "rows": []})
    assert bad.status_code == 422, bad.text
    assert "base_version" in bad.json()["detail"]


def test_history_keeps_every_revision_and_restores(admin, image):
    iid = image["id"]
    base = [{"points": [[100.0, 380.0], [110.0, 200.0], [120.0, 10.0]]}]
    v1 = admin.put(f"/api/images/{iid}/annotation", json={"base_version": 0, "rows": base}).json()
    moved = [{"points": [[300.0, 380.0], [310.0, 200.0], [320.0, 10.0]]}]
    admin.put(f"/api/images/{iid}/annotation", json={"base_version": 1, "rows": moved, "status": "submitted"})
    history = admin.get(f"/api/images/{iid}/history").json()
    assert [h["version"] for h in history] == [2, 1]
    assert history[0]["status"] == "submitted"
    old = admin.get(f"/api/images/{iid}/history/1").json()
    assert old["rows"] == v1["rows"]
    restored = admin.post(f"/api/images/{iid}/history/1/restore", json={"base_version": 2}).json()
    assert restored["version"] == 3
    assert restored["rows"] == v1["rows"]


def test_concurrent_saves_one_conflict_no_lost_row(server, image):
    iid = image["id"]
    answers = []
    barrier = threading.Barrier(2)

    def save(x: float) -> None:
        with server.client() as client:
            barrier.wait()
            rows = [{"points": [[x, 380.0], [x + 5, 190.0], [x + 10, 5.0]]}]
            answers.append((x, client.put(f"/api/images/{iid}/annotation",
                                          json={"base_version": 0, "rows": rows})))

    threads = [threading.Thread(target=save, args=(x,)) for x in (100.0, 400.0)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    codes = sorted(r.status_code for _, r in answers)
    assert codes == [200, 409]
    winner_x = next(x for x, r in answers if r.status_code == 200)
    loser = next(r for _, r in answers if r.status_code == 409).json()
    assert loser["current_version"] == 1
    assert "version conflict" in loser["detail"]
    assert loser["current"]["rows"][0]["points"][0][0] == winner_x
    with server.client() as client:
        current = client.get(f"/api/images/{iid}/annotation").json()
    assert current["version"] == 1
    assert current["rows"][0]["points"][0][0] == winner_x


def test_next_image_skips_what_another_labeler_holds(server, admin, project):
    pid = project["id"]
    upload(admin, pid, {f"q{i}.png": synthetic_png(200 + i, (320, 192)) for i in range(2)})
    tokens = [user_token(admin, name, "labeler", [pid]) for name in ("alice", "bob", "carol")]
    with server.client(tokens[0]) as alice, server.client(tokens[1]) as bob, server.client(tokens[2]) as carol:
        first = alice.get(f"/api/projects/{pid}/next").json()
        assert alice.get(f"/api/projects/{pid}/next").json()["id"] == first["id"]  # still alice's
        second = bob.get(f"/api/projects/{pid}/next").json()
        assert second["id"] != first["id"]
        assert second["held_by"].startswith("bob")
        nothing = carol.get(f"/api/projects/{pid}/next")
        assert nothing.status_code == 404, nothing.text
        assert "another labeler" in nothing.json()["detail"]
        assert alice.post(f"/api/images/{first['id']}/release").status_code == 204
        assert carol.get(f"/api/projects/{pid}/next").json()["id"] == first["id"]
        # an editor kept open renews its hold; someone else's hold is a 409 naming the holder
        assert carol.post(f"/api/images/{first['id']}/hold").json()["held_by"].startswith("carol")
        taken = alice.post(f"/api/images/{first['id']}/hold")
        assert taken.status_code == 409, taken.text
        assert "carol" in taken.json()["detail"]


def test_next_image_can_skip_to_the_following_one(server, admin, project):
    pid = project["id"]
    ids = [i["id"] for i in upload(admin, pid, {f"s{i}.png": synthetic_png(230 + i, (320, 192))
                                                for i in range(3)}).json()]
    with server.client(user_token(admin, "dana", "labeler", [pid])) as dana:
        assert dana.get(f"/api/projects/{pid}/next").json()["id"] == ids[0]
        assert dana.get(f"/api/projects/{pid}/next", params={"skip": ids[0]}).json()["id"] == ids[1]
        assert dana.get(f"/api/projects/{pid}/next", params={"skip": ids[1]}).json()["id"] == ids[2]
        assert dana.get(f"/api/projects/{pid}/next", params={"skip": ids[2]}).json()["id"] == ids[0]  # wraps


# ------------------------------------------------------------------------------------------------
# Roles


def test_without_a_token_only_health_answers(server, image):
    with server.client(token=None) as anonymous:
        assert anonymous.get("/api/health").status_code == 200
        for method, path in [("GET", "/api/projects"), ("GET", f"/api/images/{image['id']}"),
                             ("GET", f"/api/images/{image['id']}/file"),
                             ("GET", f"/api/images/{image['id']}/annotation"),
                             ("POST", "/api/fit"), ("GET", f"/api/projects/{image['project_id']}/export")]:
            response = anonymous.request(method, path)
            assert response.status_code == 401, (method, path)
    with server.client(token="not-a-token") as stranger:
        assert stranger.get("/api/projects").status_code == 401


def test_labeler_cannot_delete_projects_or_review(server, admin, project, image):
    token = user_token(admin, "labeler", "labeler", [project["id"]])
    with server.client(token) as labeler:
        assert labeler.get("/api/projects").status_code == 200
        denied = labeler.delete(f"/api/projects/{project['id']}")
        assert denied.status_code == 403, denied.text
        assert "admin" in denied.json()["detail"]
        rows = [{"points": [[100.0, 380.0], [120.0, 10.0]]}]
        review = labeler.put(f"/api/images/{image['id']}/annotation",
                             json={"base_version": 0, "rows": rows, "status": "reviewed"})
        assert review.status_code == 403
        assert labeler.get(f"/api/images/{image['id']}/annotation").json()["version"] == 0
        assert labeler.put(f"/api/images/{image['id']}/annotation",
                           json={"base_version": 0, "rows": rows, "status": "submitted"}).status_code == 200
        assert labeler.post("/api/users", json={"name": "x", "role": "admin"}).status_code == 403
    reviewer = user_token(admin, "reviewer", "reviewer", [project["id"]])
    with server.client(reviewer) as client:
        ok = client.put(f"/api/images/{image['id']}/annotation",
                        json={"base_version": 1, "rows": rows, "status": "reviewed", "comment": "fine"})
        assert ok.status_code == 200, ok.text
        assert ok.json()["comment"] == "fine"
    assert admin.delete(f"/api/projects/{project['id']}").status_code == 204
    assert admin.get(f"/api/projects/{project['id']}").status_code == 404


# ------------------------------------------------------------------------------------------------
# Bad input changes nothing


def _state(admin, pid: int, iid: int | None = None) -> tuple:
    project = admin.get(f"/api/projects/{pid}").json()
    annotation = admin.get(f"/api/images/{iid}/annotation").json() if iid else None
    return project["image_count"], project["counts"], annotation


def _png_header(width: int, height: int) -> bytes:
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk + struct.pack(">I", zlib.crc32(chunk))


BAD_UPLOADS = {
    "not an image": b"just some text, not pixels",
    "truncated png": synthetic_png(5, (320, 192))[:4000],
    "too many pixels": _png_header(20000, 20000) + b"\x00" * 100,
}


@pytest.mark.parametrize("case", sorted(BAD_UPLOADS))
def test_bad_uploads_are_refused_and_store_nothing(admin, image, case):
    pid = image["project_id"]
    before = _state(admin, pid)
    good = synthetic_png(6, (320, 192))
    response = upload(admin, pid, {"good.png": good, "bad.png": BAD_UPLOADS[case]})
    assert 400 <= response.status_code < 500
    assert "files[1] (bad.png)" in response.json()["detail"]
    assert _state(admin, pid) == before


def test_truncated_jpeg_and_oversized_upload_are_refused(admin, image):
    pid = image["project_id"]
    before = _state(admin, pid)
    jpeg = encode_image(generate("easy", 3, (320, 192)).image, ".jpg")
    truncated = upload(admin, pid, {"cut.jpg": jpeg[: len(jpeg) // 2]})
    assert truncated.status_code == 422, truncated.text
    assert "truncated" in truncated.json()["detail"].lower()
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 255, (4200, 4200, 3), dtype=np.uint8)  # ~53 MB as PNG: over the 50 MB limit
    ok, big = cv2.imencode(".png", noise, [cv2.IMWRITE_PNG_COMPRESSION, 0])
    oversized = upload(admin, pid, {"big.png": big.tobytes()})
    assert oversized.status_code == 413, oversized.text
    assert _state(admin, pid) == before


BAD_ROWS = {
    "one distinct point": ([[[10.0, 10.0], [10.0, 10.0]]], "rows[0]"),
    "NaN coordinate": ([[[10.0, 10.0], [math.nan, 20.0]]], "rows[0]"),
    "outside the image": ([[[10.0, 10.0], [900.0, 20.0]]], "rows[0]"),
    "a point with three numbers": ([[[10.0, 10.0, 1.0], [20.0, 20.0]]], "rows[0].points[0]"),
    "too many points": ([[[float(i % 600), float(i % 380)] for i in range(501)]], "rows[0].points"),
}


@pytest.mark.parametrize("case", sorted(BAD_ROWS))
def test_bad_rows_are_refused_and_store_nothing(admin, image, case):
    iid = image["id"]
    before = _state(admin, image["project_id"], iid)
    point_lists, field = BAD_ROWS[case]
    # a good first row and the bad one: the whole save is refused, the error names the second
    bad_points = json.dumps(point_lists[0])  # writes NaN literally, as a careless client might
    body = f'{{"base_version": 0, "rows": [{{"points": [[100.0, 380.0], [120.0, 10.0]]}}, {{"points": {bad_points}}}]}}'
    response = admin.put(f"/api/images/{iid}/annotation", content=body,
                         headers={"content-type": "application/json"})
    assert response.status_code == 422, response.text
    assert field.replace("rows[0]", "rows[1]") in response.json()["detail"], response.json()["detail"]
    assert _state(admin, image["project_id"], iid) == before


def test_wrong_types_unknown_fields_and_too_many_rows(admin, image):
    iid = image["id"]
    before = _state(admin, image["project_id"], iid)
    cases = [
        ({"base_version": "zero", "rows": []}, "base_version"),
        ({"base_version": 0, "rows": [], "colour": "red"}, "colour: unknown field"),
        ({"base_version": 0, "rows": [{"points": [[1, 1], [2, 2]], "point": 1}]}, "rows[0].point: unknown field"),
        ({"base_version": 0, "rows": [{"points": [[1, 1], [2, 2]]}] * 201}, "rows"),
        ({"base_version": 0, "rows": [], "status": "prelabeled"}, "status"),
        ({"base_version": 0, "rows": "none"}, "rows"),
    ]
    for body, expected in cases:
        response = admin.put(f"/api/images/{iid}/annotation", json=body)
        assert response.status_code == 422, (body, response.text)
        assert expected in response.json()["detail"], (expected, response.json()["detail"])
    fit = admin.post("/api/fit", json={"points": [[1, 1]], "width": 10, "height": 10})
    assert fit.status_code == 422, fit.text
    assert "distinct" in fit.json()["detail"]
    assert admin.post("/api/fit", json={"points": [[1, 1], [5, 5]], "width": -1, "height": 10}).status_code == 422
    assert admin.get("/api/images/999999").status_code == 404
    assert admin.post("/api/images/999999/predict", json={}).status_code == 404
    assert admin.post(f"/api/images/{iid}/predict", json={"threshold": 2}).status_code == 422
    assert admin.get(f"/api/projects/{image['project_id']}/export", params={"format": "coco"}).status_code == 422
    bad_zip = admin.post(f"/api/projects/{image['project_id']}/import", params={"format": "rowdetr"},
                         files={"file": ("x.zip", b"PK\x03\x04 broken")})
    assert bad_zip.status_code == 422
    unknown = io.BytesIO()
    with zipfile.ZipFile(unknown, "w") as archive:
        archive.writestr("nope.json", '{"img_id": "nope", "width": 640, "height": 384, "labels": []}')
    wrong = admin.post(f"/api/projects/{image['project_id']}/import", params={"format": "rowdetr"},
                       files={"file": ("x.zip", unknown.getvalue())})
    assert wrong.status_code == 422, wrong.text
    assert "does not have" in wrong.json()["detail"]
    assert _state(admin, image["project_id"], iid) == before


# ------------------------------------------------------------------------------------------------
# Pre-labeling jobs


def wait_for_job(client, jid: int, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{jid}").json()
        if job["status"] not in ("queued", "running"):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {jid} did not finish: {job}")


def test_prelabel_keeps_human_rows(admin, project):
    pid = project["id"]
    images = upload(admin, pid, {f"pl{i}.png": synthetic_png(300 + i, (320, 192)) for i in range(3)}).json()
    human = [{"points": [[5.0, 190.0], [6.0, 100.0], [7.0, 2.0]]}]
    admin.put(f"/api/images/{images[0]['id']}/annotation", json={"base_version": 0, "rows": human})
    job = admin.post(f"/api/projects/{pid}/prelabel", json={"threshold": 0.5}).json()
    assert job["total"] == 2  # only_unlabeled: the labeled image is not a candidate
    done = wait_for_job(admin, job["id"])
    assert done["status"] == "done", done
    assert done["done"] == 2
    assert done["errors"] == 0
    assert [j["id"] for j in admin.get(f"/api/projects/{pid}/jobs").json()] == [job["id"]]
    touched = admin.get(f"/api/images/{images[0]['id']}/annotation").json()
    assert touched["version"] == 1
    assert [r["source"] for r in touched["rows"]] == ["human"]
    for image in images[1:]:
        pre = admin.get(f"/api/images/{image['id']}/annotation").json()
        assert pre["status"] == "prelabeled"
        assert pre["rows"]
        # every candidate with its score: the job's threshold 0.5 is where the editor starts showing them
        assert [r for r in pre["rows"] if not (r["source"] == "model" and r["score"] >= MIN_THRESHOLD)] == []
    # overwrite_human: model rows are added, the person's row stays exactly as it was
    job = admin.post(f"/api/projects/{pid}/prelabel", json={"only_unlabeled": False, "overwrite_human": True}).json()
    wait_for_job(admin, job["id"])
    merged = admin.get(f"/api/images/{images[0]['id']}/annotation").json()
    assert touched["rows"][0] in merged["rows"]
    assert "model" in [r["source"] for r in merged["rows"]]


def test_prelabel_job_survives_a_crash(tmp_path):
    live = LiveServer(tmp_path / "data", "--prelabel-batch", "1").start()
    try:
        with live.client() as client:
            pid = client.post("/api/projects", json={"name": "crash"}).json()["id"]
            files = {f"c{i:03d}.png": synthetic_png(400 + i, (320, 192)) for i in range(60)}
            assert upload(client, pid, files).status_code == 201
            job = client.post(f"/api/projects/{pid}/prelabel", json={}).json()
            busy = client.post(f"/api/projects/{pid}/prelabel", json={})
            assert busy.status_code == 409, busy.text
            assert busy.json()["job"]["id"] == job["id"]
            deadline = time.monotonic() + 120
            while (progress := client.get(f"/api/jobs/{job['id']}").json())["done"] < 5:
                assert time.monotonic() < deadline, progress
                time.sleep(0.005)
        live.kill()
        assert 5 <= progress["done"] < progress["total"] == 60, progress
        live.start()
        with live.client() as client:
            finished = wait_for_job(client, job["id"])
            assert finished["status"] == "done", finished
            assert finished["done"] == 60
            items = client.get(f"/api/projects/{pid}/images", params={"limit": 100}).json()["items"]
            assert len(items) == 60
            assert [i for i in items if i["status"] != "prelabeled"] == []
            for item in items:
                assert [h["version"] for h in client.get(f"/api/images/{item['id']}/history").json()] == [1]
    finally:
        live.stop()


def test_server_on_either_database_via_db_url(tmp_path, db_url):
    live = LiveServer(tmp_path / "data", "--db", db_url).start()
    try:
        with live.client() as client:
            assert client.get("/api/health").json()["database"] == db_url.split(":")[0].split("+")[0]
            pid = client.post("/api/projects", json={"name": "db"}).json()["id"]
            images = upload(client, pid, {f"d{i}.png": synthetic_png(500 + i, (320, 192)) for i in range(2)}).json()
            rows = [{"points": [[100.0, 190.0], [110.0, 100.0], [120.0, 5.0]]}]
            saved = client.put(f"/api/images/{images[0]['id']}/annotation", json={"base_version": 0, "rows": rows})
            assert saved.status_code == 200
            stale = client.put(f"/api/images/{images[0]['id']}/annotation", json={"base_version": 0, "rows": []})
            assert stale.status_code == 409
            job = wait_for_job(client, client.post(f"/api/projects/{pid}/prelabel", json={}).json()["id"])
            assert job["status"] == "done", job
            assert job["done"] == 1
        live.stop()
        live.start()  # the data is in the database, not in the process
        with live.client() as client:
            counts = client.get(f"/api/projects/{pid}").json()["counts"]
            assert counts["in_progress"] == 1, counts
            assert counts["prelabeled"] == 1, counts
    finally:
        live.stop()


def test_first_start_prints_admin_login_and_seeds_demo(tmp_path):
    live = LiveServer(tmp_path / "data", seed_demo=True, admin_token=None).start()
    try:
        log = live.log()
        match = re.search(r"log in: (http://127\.0\.0\.1:\d+)/#token=(\S+)", log)  # the fragment stays in the browser
        assert match, log
        token = match.group(2)
        with httpx.Client(base_url=live.url, timeout=30, headers={"origin": live.url}) as browser:
            assert browser.get("/api/projects").status_code == 401
            assert browser.post("/api/login", json={"token": token}).status_code == 200
            assert "rowdetr_session" in browser.cookies
            assert token not in browser.cookies["rowdetr_session"]
            projects = browser.get("/api/projects").json()
            assert [(p["name"], p["image_count"]) for p in projects] == [("demo", 12)]
            assert browser.post("/api/logout").status_code == 204
            assert browser.get("/api/projects").status_code == 401
            assert browser.post("/api/login", json={"token": "wrong"}).status_code == 401
            assert browser.post("/api/login", json={"token": token}).json()["role"] == "admin"
            assert browser.get("/api/me").json()["name"] == "admin"
        live.stop()
        live.start()  # a second start neither prints a new token nor seeds again
        assert live.log().count("admin token (shown once)") == 1
        with live.client(token) as client:
            assert len(client.get("/api/projects").json()) == 1
    finally:
        live.stop()


def test_users_add_prints_a_working_token(tmp_path):
    data = tmp_path / "data"
    command = [sys.executable, "-m", "app.cli", "users", "add", "maria", "--role", "reviewer", "--data", str(data)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    token = re.search(r"token: (\S+)", done.stdout).group(1)
    assert f"log in: http://127.0.0.1:8000/#token={token}" in done.stdout  # the link the login form takes
    again = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2, again.stderr
    assert "already exists" in again.stderr
    bad = subprocess.run(command[:5] + ["bob", "--role", "boss", "--data", str(data)], capture_output=True, text=True)
    assert bad.returncode == 2, bad.stderr
    assert "--role boss" in bad.stderr
    live = LiveServer(data).start()
    try:
        with live.client(token) as maria:
            me = maria.get("/api/me").json()
            assert me["name"] == "maria"
            assert me["role"] == "reviewer"
            assert maria.post("/api/projects", json={"name": "maria's"}).status_code == 201
            assert maria.delete("/api/projects/1").status_code == 403
    finally:
        live.stop()
