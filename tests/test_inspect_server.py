"""The Inspect views through a real server process: the .rrd route, the rerun viewer's files, the viser
launch, and the Inspect page in headless Chromium (WebGL renderer) showing the viewer's canvas.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from browser import logged_in_page
from live_server import ADMIN_TOKEN
from rerun.chunk import RrdReader
from users import new_user

from rowdetr.data.synthetic import generate
from rowdetr.inference import encode_image

SCREENSHOTS = os.environ.get("ROWDETR_SCREENSHOT_DIR")  # set to save the README picture
RRD_ROUTE = "/api/images/{iid}/inspect.rrd"

@pytest.fixture(scope="module")
def image(admin):
    """An uploaded synthetic image annotated with its true rows (the ground truth); (iid, rows)."""
    project = admin.post("/api/projects", json={"name": f"inspect{time.monotonic_ns()}"}).json()
    sample = generate("mixed", 21, (640, 384))
    created = admin.post(f"/api/projects/{project['id']}/images",
                         files=[("files", ("field.png", encode_image(sample.image), "image/png"))])
    assert created.status_code == 201, created.text
    iid = created.json()[0]["id"]
    rows = [np.round(row[:: max(1, len(row) // 8)], 1).tolist() for row in sample.rows]
    saved = admin.put(f"/api/images/{iid}/annotation",
                      json={"base_version": 0, "rows": [{"points": points} for points in rows]})
    assert saved.status_code == 200, saved.text
    return iid, rows


def entity_rows(data: bytes, tmp_path: Path) -> dict[str, dict[str, list]]:
    path = tmp_path / f"r{time.monotonic_ns()}.rrd"
    path.write_bytes(data)
    found: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        columns = found.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            columns.setdefault(name.split(":")[-1], []).extend(batch.column(name).to_pylist())
    return found


def test_inspect_rrd_is_a_recording_of_the_image(admin, image, tmp_path):
    iid = image[0]
    answer = admin.get(f"/api/images/{iid}/inspect.rrd", params={"threshold": 0.3})
    assert answer.status_code == 200, answer.text
    assert answer.headers["content-type"] == "application/octet-stream"
    entities = entity_rows(answer.content, tmp_path)
    assert len(entities["/encoder/proposals"]["strips"][0]) == 30  # the demo model's M
    iid, rows = image
    assert len(entities["/ground_truth"]["strips"][0]) == len(rows) >= 2
    np.testing.assert_allclose(np.array(entities["/ground_truth"]["strips"][0][0]), rows[0], atol=1e-3)
    predicted = admin.post(f"/api/images/{iid}/predict", json={"threshold": 0.3}).json()["rows"]
    assert len(entities["/decoder/final/rows"]["strips"][0]) == len(predicted)
    assert {f"/attention/level_{level}" for level in range(3)} <= set(entities)

    subset = admin.get(f"/api/images/{iid}/inspect.rrd", params={"queries": "4,1"})
    assert subset.status_code == 200
    assert entity_rows(subset.content, tmp_path)["/encoder/proposals"]["class_ids"][0] == [1, 4]


@pytest.mark.parametrize(("params", "field"), [({"threshold": 1.5}, "threshold"), ({"threshold": "x"}, "threshold"),
                                               ({"queries": "1,a"}, "queries"), ({"queries": "30"}, "queries")])
def test_bad_threshold_or_query_list_is_422(admin, image, params, field):
    answer = admin.get(f"/api/images/{image[0]}/inspect.rrd", params=params)
    assert answer.status_code == 422
    assert field in answer.json()["detail"]


def test_unknown_image_is_404_and_the_recording_needs_a_login(server, admin):
    assert admin.get("/api/images/999999/inspect.rrd").status_code == 404
    assert admin.post("/api/images/999999/viser").status_code == 404
    with server.client(token=None) as anonymous:
        assert anonymous.get("/api/images/1/inspect.rrd").status_code == 401
        assert anonymous.post("/api/images/1/viser").status_code == 401


def test_viewer_files_come_from_the_installed_rerun_package(server):
    with server.client(token=None) as anonymous:  # public, like /static
        index = anonymous.get("/inspect/viewer/index.html")
        assert index.status_code == 200 and "re_viewer.js" in index.text
        assert '<meta name="rerun-analytics" content="off"' in index.text and "fonts.googleapis" not in index.text
        wasm = anonymous.get("/inspect/viewer/re_viewer_bg.wasm", headers={"Accept-Encoding": "gzip"})
        assert wasm.status_code == 200 and wasm.headers["content-encoding"] == "gzip"
        assert wasm.content[:4] == b"\0asm"  # httpx decoded it
        assert int(wasm.headers["rerun-final-length"]) == len(wasm.content)
        assert anonymous.get("/inspect/viewer/secret.txt").status_code == 404


def test_the_viser_view_is_each_users_own_and_needs_their_login(server, admin, image):
    iid = image[0]
    launched = admin.post(f"/api/images/{iid}/viser")
    assert launched.status_code == 200, launched.text
    url = launched.json()["url"]
    assert url == f"{server.url}/inspect/viser/" and launched.json()["image"].startswith(f"{iid} ")
    assert admin.get(url).status_code == 200 and "<html" in admin.get(url).text
    assert httpx.get(url, timeout=10).status_code == 401  # no login, no view
    assert admin.post(f"/api/images/{iid}/viser").json()["url"] == url  # one view per user
    project_id = admin.get(f"/api/images/{iid}").json()["project_id"]
    with server.client(new_user(admin)["token"]) as stranger:  # not a member of the image's project
        assert stranger.post(f"/api/images/{iid}/viser").status_code == 403
        assert stranger.get(url).status_code == 404  # they opened no view: they see none, not the admin's
    with server.client(new_user(admin, projects=[project_id])["token"]) as member:
        assert member.post(f"/api/images/{iid}/viser").status_code == 200


def test_the_viser_view_runs_through_the_server_in_headless_chromium(server, admin, image):
    url = admin.post(f"/api/images/{image[0]}/viser").json()["url"]
    with logged_in_page(server.url, ADMIN_TOKEN, {"width": 1280, "height": 720}) as page:
        console: list[str] = []
        page.on("console", lambda message: console.append(message.text))
        page.goto(url)
        page.get_by_text("RowDetr inspector").first.wait_for(timeout=45_000)  # viser's GUI, over its socket
        deadline = time.monotonic() + 20
        while not any(text.startswith("Connected!") for text in console) and time.monotonic() < deadline:
            page.wait_for_timeout(200)
        assert any(text.startswith("Connected!") for text in console), console


def test_the_viser_socket_needs_the_users_login_and_their_origin(server, admin, image):
    """Browsers open websockets to any site with its cookies: only the server's own pages may open this one."""
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    url = admin.post(f"/api/images/{image[0]}/viser").json()["url"]
    with httpx.Client(base_url=server.url, headers={"origin": server.url}) as browser:
        assert browser.post("/api/login", json={"token": ADMIN_TOKEN}).status_code == 200
        cookie = f"rowdetr_session={browser.cookies['rowdetr_session']}"
    socket_url = url.replace("http://", "ws://").rstrip("/")
    with connect(socket_url, subprotocols=["viser-v1.1.1"], additional_headers={
            "Cookie": cookie, "Origin": server.url}, open_timeout=20) as socket:
        assert socket.subprotocol == "viser-v1.1.1"
    for headers in ({"Cookie": cookie, "Origin": f"http://127.0.0.1:{server.port + 1}"}, {"Origin": server.url}):
        with pytest.raises(InvalidStatus) as refused:
            connect(socket_url, subprotocols=["viser-v1.1.1"], additional_headers=headers, open_timeout=20)
        assert refused.value.response.status_code == 403


def test_inspect_page_shows_the_rerun_viewer_in_headless_chromium(server, image):
    with logged_in_page(server.url, ADMIN_TOKEN, {"width": 1400, "height": 860}) as page:
        # The viewer is WebAssembly drawing through software GL: on this 2-core VM it can hold the
        # renderer so long that a plain protocol call (a bounding box) waited past the 30 s default.
        page.set_default_timeout(90_000)
        recordings, debug_lines = [], []
        page.on("console", lambda message: debug_lines.append(message.text) if message.type == "debug" else None)
        page.on("response", lambda r: recordings.append(r.status) if "/inspect.rrd" in r.url else None)
        page.goto(f"{server.url}/static/inspect.html?image={image[0]}&threshold=0.5")
        viewer = page.frame_locator("#viewer")
        viewer.locator("#the_canvas_id.visible").wait_for(timeout=45_000)
        src = page.locator("#viewer").get_attribute("src")
        assert "renderer=webgl" in src and "inspect.rrd" in src
        deadline = time.monotonic() + 20
        while not recordings and time.monotonic() < deadline:
            page.wait_for_timeout(200)
        assert recordings == [200]  # the viewer fetched the recording with the login cookie
        box = viewer.locator("#the_canvas_id").bounding_box()
        assert box is not None and box["width"] > 800 and box["height"] > 500
        assert page.locator("#message").text_content() == ""
        legend = page.locator("#legend li")
        assert legend.count() == 5  # curves, ground truth, sampler diamonds, offset arrows, attention discs
        assert "size ∝ attention weight" in legend.nth(4).text_content()
        icon = page.locator("link[rel=icon]").get_attribute("href")
        assert page.request.get(f"{server.url}{icon}").headers["content-type"].startswith("image/svg+xml")

        page.locator("#queries").fill("0,1")  # typing a filter redraws without pressing Show
        deadline = time.monotonic() + 20
        while "queries%3D0%252C1" not in (page.locator("#viewer").get_attribute("src") or "") \
                and time.monotonic() < deadline:
            page.wait_for_timeout(200)
        assert "queries%3D0%252C1" in page.locator("#viewer").get_attribute("src")
        assert not debug_lines, f"the viewer logs {len(debug_lines)} debug lines, first: {debug_lines[:3]}"
        if SCREENSHOTS:
            page.wait_for_timeout(4000)
            page.screenshot(path=str(Path(SCREENSHOTS) / "inspect_rerun.png"))
