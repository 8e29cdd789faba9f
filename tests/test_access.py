"""Attacks on a real `rowdetr serve` (127.0.0.1): bodies before credentials, sessions, revocation, CSRF,
login guessing, weak secrets, security headers, hosts, and projects a user is not a member of.

Each test plays what an attacker or a careless client does and checks what a user would notice: the
answer, and that nothing was stored.
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest
from browser import launch_chromium, logged_in_page
from live_server import LiveServer, run_cli
from samples import synthetic_png
from users import new_user

from app.config import Settings

ROWS = [{"points": [[100.0, 380.0], [120.0, 200.0], [140.0, 10.0]]}]


def rss_mb(pid: int) -> float:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(status.split("VmRSS:")[1].split()[0]) / 1024


def project_with_image(admin: httpx.Client, name: str) -> tuple[int, int]:
    pid = admin.post("/api/projects", json={"name": f"{name}-{time.monotonic_ns()}"}).json()["id"]
    uploaded = admin.post(f"/api/projects/{pid}/images", files=[("files", ("a.png", synthetic_png(7), "image/png"))])
    assert uploaded.status_code == 201, uploaded.text
    return pid, uploaded.json()[0]["id"]


@pytest.fixture(scope="module")
def field(admin):
    """A project with one image: (project id, image id)."""
    return project_with_image(admin, "access")


def send_until_answered(port: int, head: str, body_bytes: int, chunked: bool = False) -> tuple[bytes, int]:
    """Send a request head, then stream up to `body_bytes` of body until the server answers (or 5 s pass).

    Returns the answer and how many body bytes had been sent when it came.
    """
    connection = socket.create_connection(("127.0.0.1", port))
    connection.sendall(head.encode())
    connection.setblocking(False)
    piece = (b"10000\r\n" + b"x" * 0x10000 + b"\r\n") if chunked else b"x" * 0x10000
    pending, sent, answer, started = b"", 0, b"", time.perf_counter()

    def complete() -> bool:
        return b"\r\n\r\n" in answer and answer.rstrip().endswith((b"}", b"."))

    try:
        while time.perf_counter() - started < 5 and sent < body_bytes and not complete():
            pending = pending or piece
            try:
                written = connection.send(pending)
                pending, sent = pending[written:], sent + written
            except BlockingIOError:
                time.sleep(0.001)
            except (BrokenPipeError, ConnectionResetError):
                break
            with contextlib.suppress(BlockingIOError):
                answer += connection.recv(65536)
        connection.setblocking(True)
        connection.settimeout(5)
        while not complete():
            more = connection.recv(65536)
            if not more:
                break
            answer += more
    except (ConnectionResetError, TimeoutError):
        pass
    finally:
        connection.close()
    return answer, sent


def http_head(method: str, path: str, port: int, content_type: str, length: int | None, token: str | None = None
              ) -> str:
    lines = [f"{method} {path} HTTP/1.1", f"Host: 127.0.0.1:{port}", f"Content-Type: {content_type}"]
    lines.append(f"Content-Length: {length}" if length is not None else "Transfer-Encoding: chunked")
    if token:
        lines.append(f"Authorization: Bearer {token}")
    return "\r\n".join(lines) + "\r\n\r\n"


# ------------------------------------------------------------------------------------------------
# 1. Limits before work


@pytest.mark.parametrize(("method", "path", "content_type", "size"), [
    ("POST", "/api/projects/1/images", "multipart/form-data; boundary=xyz", 1_500_000_000),
    ("PUT", "/api/images/1/annotation", "application/json", 100_000_000),
    ("POST", "/api/projects/1/import", "multipart/form-data; boundary=xyz", None),  # chunked: no length at all
])
def test_an_anonymous_body_is_refused_before_it_is_read(server, method, path, content_type, size):
    before = rss_mb(server.pid)
    head = http_head(method, path, server.port, content_type, size)
    answer, sent = send_until_answered(server.port, head, size or 500_000_000, chunked=size is None)
    assert answer.startswith(b"HTTP/1.1 401"), answer[:200]
    assert b"authentication required" in answer
    assert sent < 64 * 2**20, sent  # answered while nearly all of the body was still unsent
    assert rss_mb(server.pid) - before < 20


def test_bodies_over_a_routes_limit_get_413_naming_it_and_store_nothing(server, admin, field):
    _, iid = field
    version = admin.get(f"/api/images/{iid}/annotation").json()["version"]
    declared = http_head("PUT", f"/api/images/{iid}/annotation", server.port, "application/json", 9 * 2**20,
                         server.admin_token)
    answer, sent = send_until_answered(server.port, declared, 9 * 2**20)
    assert answer.startswith(b"HTTP/1.1 413") and b"an annotation may be at most 8 MB" in answer, answer[:300]
    streamed = http_head("PUT", f"/api/images/{iid}/annotation", server.port, "application/json", None,
                         server.admin_token)
    answer, _ = send_until_answered(server.port, streamed, 9 * 2**20, chunked=True)
    assert answer.startswith(b"HTTP/1.1 413") and b"8 MB" in answer, answer[:300]
    fit = {"points": [[1.0, 1.0]] * 30_000, "width": 640, "height": 384}  # ~300 kB
    refused = admin.post("/api/fit", json=fit)
    assert refused.status_code == 413 and "a fit may be at most 256 kB" in refused.json()["detail"]
    other = admin.post("/api/projects", json={"name": "x" * 100_000})
    assert other.status_code == 413 and "64 kB" in other.json()["detail"]
    assert admin.get(f"/api/images/{iid}/annotation").json()["version"] == version  # nothing stored
    assert admin.get("/api/health").status_code == 200  # the client's connection is still good


# ------------------------------------------------------------------------------------------------
# 5. Sessions and revocation


def browser_client(server: LiveServer) -> httpx.Client:
    """What a browser on the server's own page sends: its Origin, and the cookies it got."""
    return httpx.Client(base_url=server.url, headers={"origin": server.url}, timeout=60)


def test_the_login_cookie_is_a_session_that_logout_ends(server, admin):
    user = new_user(admin)
    with browser_client(server) as browser, browser_client(server) as thief:
        assert browser.post("/api/login", json={"token": user["token"]}).status_code == 200
        session = browser.cookies["rowdetr_session"]
        assert user["token"] not in session
        thief.cookies.set("rowdetr_session", session)  # a copied cookie works while the session lives
        assert thief.get("/api/me").json()["name"] == user["name"]
        assert browser.post("/api/logout").status_code == 204
        refused = thief.get("/api/me")
        assert refused.status_code == 401 and "session ended or expired" in refused.json()["detail"]


def test_sessions_end_when_idle_and_at_their_absolute_limit(tmp_path):
    # idle limit 2.16 s, absolute limit 4.32 s
    live = LiveServer(tmp_path / "data", "--session-idle-hours", "0.0006", "--session-max-days", "0.00005").start()
    try:
        with browser_client(live) as busy, browser_client(live) as idle:
            for client in (busy, idle):
                assert client.post("/api/login", json={"token": live.admin_token}).status_code == 200
            started = time.monotonic()
            while time.monotonic() - started < 3.0:  # busy keeps working past the idle limit
                assert busy.get("/api/me").status_code == 200
                time.sleep(0.3)
            assert idle.get("/api/me").status_code == 401  # idle for 3 s
            while time.monotonic() - started < 4.8:
                busy.get("/api/me")
                time.sleep(0.3)
            assert busy.get("/api/me").status_code == 401  # past the absolute limit, busy or not
    finally:
        live.stop()


def test_a_revoked_token_and_its_sessions_are_refused_at_once(server, admin):
    user = new_user(admin)
    with server.client(user["token"]) as pipeline, browser_client(server) as browser:
        assert browser.post("/api/login", json={"token": user["token"]}).status_code == 200
        assert pipeline.get("/api/me").status_code == 200 and browser.get("/api/me").status_code == 200
        revoked = admin.post(f"/api/users/{user['name']}/revoke")
        assert revoked.status_code == 200 and revoked.json()["token_revoked_at"]
        assert pipeline.get("/api/me").status_code == 401  # the very next request, no cache to wait out
        assert browser.get("/api/me").status_code == 401
        assert browser.post("/api/login", json={"token": user["token"]}).status_code == 401
        fresh = admin.post(f"/api/users/{user['name']}/token").json()["token"]
        with server.client(fresh) as renewed:
            assert renewed.get("/api/me").json()["name"] == user["name"]
        assert pipeline.get("/api/me").status_code == 401
        listed = {u["name"]: u for u in admin.get("/api/users").json()}
        assert listed[user["name"]]["token_revoked_at"] is None


def test_revoking_on_the_command_line_reaches_a_running_server_within_the_token_bound(tmp_path):
    live = LiveServer(tmp_path / "data").start()
    try:
        with live.client() as admin:
            user = new_user(admin, name="carla")
        with live.client(user["token"]) as carla:
            assert carla.get("/api/me").status_code == 200
            done = subprocess.run([sys.executable, "-m", "app.cli", "users", "revoke", "carla", "--data",
                                   str(live.data_dir)], capture_output=True, text=True, timeout=60)
            assert done.returncode == 0 and "revoked" in done.stdout, done.stderr
            time.sleep(Settings.token_cache_seconds)
            assert carla.get("/api/me").status_code == 401
        listing = subprocess.run([sys.executable, "-m", "app.cli", "users", "list", "--data", str(live.data_dir)],
                                 capture_output=True, text=True, timeout=60)
        assert re.search(r"carla\tlabeler\trevoked", listing.stdout), listing.stdout
    finally:
        live.stop()


def test_a_negative_token_bound_is_refused_before_the_server_makes_anything(tmp_path):
    done = run_cli("serve", "--data", str(tmp_path / "data"), "--token-cache-seconds", "-1", timeout=60)
    assert done.returncode != 0
    assert "--token-cache-seconds -1.0: must be at least 0" in done.stderr, done.stderr
    assert not (tmp_path / "data").exists()


def test_the_old_login_link_logs_nobody_in_and_the_log_never_shows_a_token(tmp_path):
    live = LiveServer(tmp_path / "data", "--log-level", "info").start()
    try:
        with httpx.Client(base_url=live.url) as browser:
            landing = browser.get(f"/login?token={live.admin_token}", follow_redirects=False)
            assert landing.status_code == 303 and landing.headers["location"] == f"/#token={live.admin_token}"
            assert "set-cookie" not in landing.headers and browser.get("/api/me").status_code == 401
        time.sleep(0.5)  # the access line is written after the answer
        assert "GET /login?token=***" in live.log()
        assert live.admin_token not in live.log()
    finally:
        live.stop()


def test_a_page_of_another_origin_cannot_log_the_browser_in(server):
    with httpx.Client(base_url=server.url, headers={"origin": "http://127.0.0.1:9"}) as victim:
        refused = victim.post("/api/login", json={"token": server.admin_token})
        assert refused.status_code == 403 and "origin" in refused.json()["detail"]
        assert "rowdetr_session" not in victim.cookies


# ------------------------------------------------------------------------------------------------
# 6. CSRF


def test_cookie_requests_from_another_origin_change_nothing(server, admin, field):
    pid, iid = field
    reviewer = new_user(admin, "reviewer", projects=[pid])
    foreign = {"origin": f"http://127.0.0.1:{server.port + 1}"}  # another port of the same host: same site
    before = admin.get(f"/api/projects/{pid}").json()["image_count"]
    with browser_client(server) as browser:
        assert browser.post("/api/login", json={"token": reviewer["token"]}).status_code == 200
        version = browser.get(f"/api/images/{iid}/annotation").json()["version"]
        attempts = [
            browser.post(f"/api/projects/{pid}/images", headers=foreign,
                         files=[("files", ("b.png", synthetic_png(99), "image/png"))]),
            browser.post(f"/api/projects/{pid}/prelabel", headers=foreign, json={}),
            browser.put(f"/api/images/{iid}/annotation", headers=foreign, json={"base_version": version, "rows": ROWS}),
            browser.put(f"/api/images/{iid}/annotation", headers={"origin": ""},
                        json={"base_version": version, "rows": ROWS}),
        ]
        assert [a.status_code for a in attempts] == [403] * 4, [a.text for a in attempts]
        assert admin.get(f"/api/projects/{pid}").json()["image_count"] == before
        assert admin.get(f"/api/projects/{pid}/jobs").json() == []
        assert admin.get(f"/api/images/{iid}/annotation").json()["version"] == version
        saved = browser.put(f"/api/images/{iid}/annotation", json={"base_version": version, "rows": ROWS})
        assert saved.status_code == 200, saved.text  # from the server's own origin it works
    with server.client(reviewer["token"]) as pipeline:  # a bearer client is not a browser: Origin is no matter
        pipeline.headers.update(foreign)
        assert pipeline.get(f"/api/images/{iid}/annotation").json()["version"] == version + 1


def project_state(admin: httpx.Client, pid: int, iid: int) -> tuple[int, int, int]:
    """What an attack would change: the project's images, its jobs, the image's annotation version."""
    return (admin.get(f"/api/projects/{pid}").json()["image_count"], len(admin.get(f"/api/projects/{pid}/jobs").json()),
            admin.get(f"/api/images/{iid}/annotation").json()["version"])


class _AttackerPage(BaseHTTPRequestHandler):
    """A page on another port that tries to upload, pre-label and save with the visitor's cookie.

    It sends only what a browser lets a page send anywhere without asking (no-cors: a form's multipart
    body, a bodiless POST); the PUT of a save needs a CORS preflight, which the server never grants.
    """

    target: dict[str, str] = {}
    png = b""

    def do_GET(self):  # noqa: N802 - the http.server interface
        script = f"""
        const target = {json.dumps(self.target)};
        const png = Uint8Array.from(atob({json.dumps(base64.b64encode(self.png).decode())}), (c) => c.charCodeAt(0));
        const form = new FormData();
        form.append('files', new Blob([png], {{type: 'image/png'}}), 'planted.png');
        Promise.allSettled([
          fetch(target.upload, {{method: 'POST', body: form, credentials: 'include', mode: 'no-cors'}}),
          fetch(target.prelabel, {{method: 'POST', credentials: 'include', mode: 'no-cors'}}),
          fetch(target.save, {{method: 'PUT', body: '{{}}', credentials: 'include'}}),
        ]).then(() => {{ document.title = 'done'; }});
        """
        body = f"<!doctype html><title>cats</title><script>{script}</script>".encode()
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


def test_a_page_on_another_port_cannot_use_a_logged_in_browser(server, admin, field):
    from playwright.sync_api import expect

    pid, iid = field
    before = project_state(admin, pid, iid)
    _AttackerPage.target = {"upload": f"{server.url}/api/projects/{pid}/images",
                            "prelabel": f"{server.url}/api/projects/{pid}/prelabel",
                            "save": f"{server.url}/api/images/{iid}/annotation"}
    _AttackerPage.png = synthetic_png(1234, (64, 48))
    attacker = ThreadingHTTPServer(("127.0.0.1", 0), _AttackerPage)
    threading.Thread(target=attacker.serve_forever, daemon=True).start()
    violations: list[str] = []
    try:
        with logged_in_page(server.url, server.admin_token) as page:
            page.on("console", lambda m: violations.append(m.text) if "Content Security Policy" in m.text else None)
            page.goto(server.url)  # the real UI, under its policy: no violation while it starts
            page.wait_for_selector(".header .user")
            page.goto(f"http://127.0.0.1:{attacker.server_port}/")
            expect(page).to_have_title("done", timeout=30_000)
    finally:
        attacker.shutdown()
    assert project_state(admin, pid, iid) == before
    assert violations == []


# ------------------------------------------------------------------------------------------------
# 10. Weak secrets, guessed logins


def test_failed_logins_are_limited_per_address(tmp_path):
    live = LiveServer(tmp_path / "data").start()
    try:
        with httpx.Client(base_url=live.url) as guesser:
            answers = [guesser.post("/api/login", json={"token": f"guess-{i}"}).status_code for i in range(10)]
            assert answers == [401] * 10
            blocked = guesser.post("/api/login", json={"token": live.admin_token})  # even the right one, now
            assert blocked.status_code == 429 and int(blocked.headers["retry-after"]) > 0
            assert "too many failed logins" in blocked.json()["detail"]
        with live.client() as pipeline:  # bearer clients are not logins
            assert pipeline.get("/api/me").status_code == 200
    finally:
        live.stop()


def test_a_short_admin_token_is_refused_at_start(tmp_path):
    env = dict(os.environ, ROWDETR_ADMIN_TOKEN="admin123")
    done = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--data", str(tmp_path / "data"), "--no-demo"],
                          capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 2 and "ROWDETR_ADMIN_TOKEN: 8 characters" in done.stderr, done.stderr
    assert "at least 16" in done.stderr and not (tmp_path / "data" / "rowdetr.db").exists()


# ------------------------------------------------------------------------------------------------
# 9. Headers and hosts


def test_pages_files_and_answers_carry_the_security_headers(server, field):
    _, iid = field
    with server.client() as client:
        page = client.get("/")
        assert "<script" in page.text and not re.search(r"<script(?![^>]*\bsrc=)[^>]*>", page.text)  # none inline
        for path in ("/", "/static/js/app.js", "/static/inspect.html", f"/api/images/{iid}/file", "/api/health",
                     "/api/nothing-here"):
            answer = client.get(path)
            policy = answer.headers.get("content-security-policy", "")
            assert answer.headers.get("x-content-type-options") == "nosniff", path
            assert "frame-ancestors 'none'" in policy and "script-src 'self';" in policy, (path, policy)
        docs = client.get("/docs")
        scripts = re.findall(r"<script>(.*?)</script>", docs.text, re.DOTALL)
        script_policy = docs.headers["content-security-policy"].split("script-src")[1].split(";")[0]
        assert scripts and "'unsafe-inline'" not in script_policy
        for script in scripts:  # Swagger UI's own inline start-up, allowed by its hash and nothing else
            digest = base64.b64encode(hashlib.sha256(script.encode()).digest()).decode()
            assert f"'sha256-{digest}'" in script_policy


def test_a_foreign_host_name_is_refused(server):
    answer = httpx.get(f"{server.url}/api/health", headers={"host": "rebound.example"})
    assert answer.status_code == 400 and "rebound.example" in answer.json()["detail"]


def test_a_remote_server_serves_only_its_names_and_its_api_description_after_login(tmp_path):
    refused = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--data", str(tmp_path / "x"),
                              "--allow-remote", "--no-demo"], capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "--allowed-host" in refused.stderr
    live = LiveServer(tmp_path / "data", "--allow-remote", "--allowed-host", "rows.example").start()
    try:
        named = {"host": f"rows.example:{live.port}"}
        assert httpx.get(f"{live.url}/api/health", headers=named).status_code == 200
        assert httpx.get(f"{live.url}/api/health", headers={"host": "other.example"}).status_code == 400
        for path in ("/docs", "/openapi.json"):
            assert httpx.get(f"{live.url}{path}", headers=named).status_code == 401, path
        with live.client() as admin:
            assert admin.get("/openapi.json", headers=named).status_code == 200
    finally:
        live.stop()


# ------------------------------------------------------------------------------------------------
# 8. Per-project access


def test_a_labeler_sees_and_edits_only_the_projects_they_belong_to(server, admin, field):
    pid, iid = field
    other_pid, other_iid = project_with_image(admin, "elsewhere")
    job = admin.post(f"/api/projects/{other_pid}/prelabel", json={})
    assert job.status_code == 202, job.text
    deadline = time.monotonic() + 120
    while (state := admin.get(f"/api/jobs/{job.json()['id']}").json())["status"] in ("queued", "running"):
        assert time.monotonic() < deadline, state
        time.sleep(0.1)
    labeler = new_user(admin, projects=[pid])
    with server.client(labeler["token"]) as client:
        assert [p["id"] for p in client.get("/api/projects").json()] == [pid]
        assert client.get(f"/api/images/{iid}/annotation").status_code == 200
        version = admin.get(f"/api/images/{other_iid}/annotation").json()["version"]
        denied = [client.get(f"/api/projects/{other_pid}"), client.get(f"/api/projects/{other_pid}/images"),
                  client.get(f"/api/projects/{other_pid}/next"), client.get(f"/api/images/{other_iid}"),
                  client.get(f"/api/images/{other_iid}/file"), client.get(f"/api/images/{other_iid}/annotation"),
                  client.post(f"/api/images/{other_iid}/predict", json={}),
                  client.put(f"/api/images/{other_iid}/annotation", json={"base_version": version, "rows": ROWS}),
                  client.get(f"/api/projects/{other_pid}/export"), client.get(f"/api/jobs/{job.json()['id']}"),
                  client.get(f"/api/images/{other_iid}/history")]
        assert [d.status_code for d in denied] == [403] * len(denied), [(d.url.path, d.text) for d in denied]
        assert "is not a member" in denied[0].json()["detail"]
        assert client.get("/api/projects/999999").status_code == 404  # a project that is not there is not there
        assert admin.get(f"/api/images/{other_iid}/annotation").json()["version"] == version
        # an admin gives them the project, as a labeler: they see it, but pre-labeling is a reviewer's
        added = admin.put(f"/api/projects/{other_pid}/members/{labeler['name']}", json={"role": "labeler"})
        assert added.status_code == 200 and added.json()["role"] == "labeler"
        assert client.get(f"/api/projects/{other_pid}").status_code == 200
        assert client.post(f"/api/projects/{other_pid}/prelabel", json={}).status_code == 403
        members = admin.get(f"/api/projects/{other_pid}/members").json()
        assert {"project_id": other_pid, "user": labeler["name"], "role": "labeler"} in members
        assert admin.delete(f"/api/projects/{other_pid}/members/{labeler['name']}").status_code == 204
        assert client.get(f"/api/projects/{other_pid}").status_code == 403  # from the next request on


def test_a_reviewer_creates_projects_for_themselves_and_reviews_only_where_they_are_reviewers(server, admin, field):
    pid, _ = field
    reviewer = new_user(admin, "reviewer")
    with server.client(reviewer["token"]) as client:
        assert client.get("/api/projects").json() == []
        own = client.post("/api/projects", json={"name": f"mine-{time.monotonic_ns()}"})
        assert own.status_code == 201
        assert [p["id"] for p in client.get("/api/projects").json()] == [own.json()["id"]]
        assert client.post(f"/api/projects/{own.json()['id']}/prelabel", json={}).status_code == 202
        assert client.post(f"/api/projects/{pid}/prelabel", json={}).status_code == 403
        assert client.put(f"/api/projects/{pid}/members/{reviewer['name']}", json={"role": "reviewer"}
                          ).status_code == 403  # membership is an admin's to give


def test_users_add_with_a_project_gives_a_new_or_existing_user_that_project(tmp_path):
    data = tmp_path / "data"
    live = LiveServer(data).start()
    try:
        with live.client() as admin:
            pid, iid = project_with_image(admin, "north")
            name = admin.get(f"/api/projects/{pid}").json()["name"]

        def users_add(*args: str) -> subprocess.CompletedProcess:
            return subprocess.run([sys.executable, "-m", "app.cli", "users", "add", *args, "--data", str(data)],
                                  capture_output=True, text=True, timeout=60)

        created = users_add("lena", "--role", "labeler")
        token = re.search(r"token: (\S+)", created.stdout).group(1)
        with live.client(token) as lena:
            assert lena.get(f"/api/images/{iid}").status_code == 403
            given = users_add("lena", "--role", "labeler", "--project", name)
            assert given.returncode == 0 and "token" not in given.stdout, given.stdout + given.stderr
            assert lena.get(f"/api/images/{iid}").status_code == 200
        unknown = users_add("lena", "--project", "south")
        assert unknown.returncode == 2 and "--project south: no such project" in unknown.stderr
    finally:
        live.stop()


def test_an_upgraded_database_keeps_every_user_in_the_projects_they_saw(tmp_path):
    from annotations.schemas import ProjectCreate, Role
    from annotations.store import Store

    url = f"sqlite:///{tmp_path / 'old.db'}"
    store = Store(url, tmp_path / "images")
    project = store.create_project(ProjectCreate(name="old field"))
    labeler = store.add_user("omar", Role.labeler).user
    store.close()
    import sqlalchemy as sa

    engine = sa.create_engine(url)
    with engine.begin() as connection:  # as a database from before project membership was
        connection.exec_driver_sql("DROP TABLE memberships")
    engine.dispose()
    store = Store(url, tmp_path / "images")
    try:
        assert store.project_role(labeler, project.id) == Role.labeler
        assert [p.id for p in store.list_projects(visible_to=labeler)] == [project.id]
        later = store.create_project(ProjectCreate(name="new field"))
        assert store.project_role(labeler, later.id) is None  # new projects are given out one by one
    finally:
        store.close()


def test_the_printed_login_link_offers_its_token_and_leaves_the_address_bar(server):
    from playwright.sync_api import expect, sync_playwright

    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        try:
            context = browser.new_context()
            page = context.new_page()
            page.goto(f"{server.url}/#token={server.admin_token}")
            expect(page.locator("input[name=token]")).to_have_value(server.admin_token)
            assert server.admin_token not in page.url  # nor in the history the back button walks
            assert not [c for c in context.cookies() if c["name"] == "rowdetr_session"]  # no login without a click
            page.click("button[type=submit]")
            expect(page.locator(".header .user")).to_contain_text("admin")
            assert [c["httpOnly"] for c in context.cookies() if c["name"] == "rowdetr_session"] == [True]
        finally:
            browser.close()


def test_the_role_in_the_project_decides_what_a_save_may_do(server, admin):
    pid, iid = project_with_image(admin, "roles")
    other_pid, other_iid = project_with_image(admin, "roles-other")
    lead = new_user(admin, "labeler", projects=[other_pid])  # a labeler by default, a reviewer of one project
    assert admin.put(f"/api/projects/{pid}/members/{lead['name']}", json={"role": "reviewer"}).status_code == 200
    with server.client(lead["token"]) as client:
        for image_id in (iid, other_iid):
            submitted = admin.put(f"/api/images/{image_id}/annotation", json={
                "base_version": admin.get(f"/api/images/{image_id}").json()["version"], "rows": ROWS,
                "status": "submitted"})
            assert submitted.status_code == 200, submitted.text
        verdict = {"rows": ROWS, "status": "reviewed", "comment": "fine"}
        reviewed = client.put(f"/api/images/{iid}/annotation",
                              json={**verdict, "base_version": admin.get(f"/api/images/{iid}").json()["version"]})
        assert reviewed.status_code == 200, reviewed.text
        refused = client.put(f"/api/images/{other_iid}/annotation", json={
            **verdict, "base_version": admin.get(f"/api/images/{other_iid}").json()["version"]})
        assert refused.status_code == 403 and f"labeler in project {other_pid}" in refused.json()["detail"]


def test_a_refused_token_is_answered_from_memory_and_a_good_one_is_read_again_after_its_bound(tmp_path):
    import sqlalchemy as sa

    from annotations.schemas import Role
    from annotations.store import Store
    from app.auth import Authenticator, Credential, CredentialKind

    bound = 0.3
    store = Store(f"sqlite:///{tmp_path / 'auth.db'}", tmp_path / "images")
    statements: list[str] = []
    sa.event.listen(store.engine, "before_cursor_execute", lambda *args: statements.append(args[2]))

    def reads() -> int:
        return sum("FROM users" in s for s in statements)

    try:
        auth = Authenticator(store, idle_seconds=3600, token_cache_seconds=bound)
        guess = Credential(CredentialKind.bearer, "not-a-token")
        assert [auth.user(guess) for _ in range(10)] == [None] * 10
        assert reads() == 1  # ten guesses, one read
        good = Credential(CredentialKind.bearer, store.add_user("rita", Role.labeler).token)
        statements.clear()
        assert [auth.user(good).name for _ in range(10)] == ["rita"] * 10
        assert reads() == 1  # ten requests, one read
        store.revoke_token("rita")  # as another server process or `rowdetr users revoke` does
        time.sleep(bound)
        assert auth.user(good) is None  # read again once the bound has passed

        other = Credential(CredentialKind.bearer, store.add_user("ria", Role.labeler).token)
        assert auth.user(other).name == "ria"
        store.revoke_token("ria")
        auth.forget_tokens()  # what a revocation through this process does
        assert auth.user(other) is None

        every_time = Authenticator(store, idle_seconds=3600, token_cache_seconds=0)  # --token-cache-seconds 0
        last = Credential(CredentialKind.bearer, store.add_user("rosa", Role.labeler).token)
        assert every_time.user(last).name == "rosa"
        store.revoke_token("rosa")
        assert every_time.user(last) is None
    finally:
        store.close()


@pytest.mark.parametrize("name", [".", ".."])
def test_a_user_name_of_dots_only_is_refused_by_name(server, admin, name):
    before = admin.get("/api/users").json()
    answer = admin.post("/api/users", json={"name": name, "role": "labeler"})
    assert answer.status_code == 422
    assert "name" in str(answer.json()["detail"]) and "dots only" in str(answer.json()["detail"])
    assert admin.get("/api/users").json() == before


def test_a_taken_user_or_project_name_is_a_409_naming_the_field(server, admin):
    taken = admin.post("/api/users", json={"name": f"taken{time.monotonic_ns()}"}).json()["user"]["name"]
    again = admin.post("/api/users", json={"name": taken})
    assert again.status_code == 409
    assert again.json()["detail"] == f"name: user {taken!r} already exists"
    project = admin.post("/api/projects", json={"name": f"taken{time.monotonic_ns()}"}).json()["name"]
    twice = admin.post("/api/projects", json={"name": project})
    assert twice.status_code == 409
    assert twice.json()["detail"] == f"name: project {project!r} already exists"
