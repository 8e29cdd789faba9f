"""Two real `rowdetr serve` processes over one PostgreSQL database (and --workers refused on SQLite).

The servers share a data folder (image files, models) and a database, as N processes behind one port
do. Jobs run under a 2-second lease here, so that the take-over after a SIGKILL fits the test's time.
The job test is last: it kills one of the two servers.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
from conftest import postgres_database
from live_server import LiveServer, run_cli
from models import tiny_checkpoint
from samples import synthetic_png

from app.config import Settings

LEASE_S = 2.0  # --job-lease of both servers; renewed every third of it
# The killed job's images: enough that A is still at work after 1.5 leases on a fast machine (200 were done
# in under 3 s), few enough that B finishes them in well under a minute on a slow one.
JOB_IMAGES = 500


@pytest.fixture(scope="module")
def postgres_url():
    with postgres_database() as url:
        yield url


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory.mktemp("tiny"), seed=1)


@pytest.fixture(scope="module")
def servers(tmp_path_factory, postgres_url, tiny):
    """Servers A and B: one data folder, one database. A starts first and makes the tables."""
    data = tmp_path_factory.mktemp("shared") / "data"
    started = []
    try:
        for name in ("a", "b"):
            server = LiveServer(data, "--db", postgres_url, "--model", str(tiny), "--job-lease", str(LEASE_S),
                                "--prelabel-batch", "1")
            server.log_path = data.parent / f"server-{name}.log"
            started.append(server.start())
        yield started
    finally:
        for server in started:
            server.stop()


def upload(client, pid: int, count: int, seed: int) -> list[dict]:
    files = [("files", (f"p{seed + i:04d}.png", synthetic_png(seed + i, (160, 96)), "image/png"))
             for i in range(count)]
    response = client.post(f"/api/projects/{pid}/images", files=files)
    assert response.status_code == 201, response.text
    return response.json()


def new_project(client, name: str) -> int:
    response = client.post("/api/projects", json={"name": name})
    assert response.status_code == 201, response.text
    return response.json()["id"]


def runner_pid(job: dict) -> int | None:
    """The process id in the job's lease owner (host:pid:tag)."""
    return int(job["runner"].split(":")[1]) if job["runner"] else None


def test_workers_above_one_on_sqlite_are_refused_before_anything_starts(tmp_path):
    refused = run_cli("serve", "--data", str(tmp_path / "data"), "--workers", "2", "--no-demo", timeout=60)
    assert refused.returncode == 2
    assert "--workers 2" in refused.stderr and "SQLite" in refused.stderr and "PostgreSQL" in refused.stderr
    assert not (tmp_path / "data").exists(), "nothing was started or created"


def test_twenty_clients_saving_through_both_processes_lose_no_update(servers):
    a, b = servers
    with a.client() as client:
        pid = new_project(client, "saves")
        [image] = upload(client, pid, 1, seed=100)
    clients = [(a if k % 2 else b).client() for k in range(20)]
    outcomes: list[tuple[int, int, int]] = []  # (client, status code, base version) of every PUT
    go = threading.Barrier(len(clients))

    def save_until_accepted(k: int) -> None:
        client = clients[k]
        go.wait()
        while True:
            base = client.get(f"/api/images/{image['id']}/annotation").json()["version"]
            rows = [{"points": [[10.0 + k, 90.0], [20.0 + k, 5.0]]}]
            response = client.put(f"/api/images/{image['id']}/annotation",
                                  json={"base_version": base, "rows": rows, "comment": f"client {k}"})
            outcomes.append((k, response.status_code, base))
            if response.status_code != 409:
                return

    try:
        with ThreadPoolExecutor(len(clients)) as pool:
            list(pool.map(save_until_accepted, range(len(clients))))
    finally:
        for client in clients:
            client.close()
    assert {code for _, code, _ in outcomes} <= {200, 409}, outcomes
    accepted = [(k, base) for k, code, base in outcomes if code == 200]
    assert sorted(k for k, _ in accepted) == list(range(20)), "every client saved exactly once"
    assert sorted(base for _, base in accepted) == list(range(20)), "no two saves were accepted on one version"
    with b.client() as client:
        history = client.get(f"/api/images/{image['id']}/history").json()
        final = client.get(f"/api/images/{image['id']}/annotation").json()
    assert sorted(h["version"] for h in history) == list(range(1, 21))
    assert final["version"] == 20
    last_client, _ = max(accepted, key=lambda item: item[1])
    assert final["comment"] == f"client {last_client}" and final["rows"][0]["points"][0][0] == 10.0 + last_client


def test_a_token_revoked_through_one_process_is_refused_by_it_at_once_and_by_the_other_within_the_bound(servers):
    a, b = servers
    with a.client() as admin:
        token = admin.post("/api/users", json={"name": "leaver", "role": "labeler"}).json()["token"]
        with a.client(token) as here, b.client(token) as there:
            assert here.get("/api/projects").status_code == 200
            assert there.get("/api/projects").status_code == 200
            assert admin.post("/api/users/leaver/revoke").status_code == 200
            assert here.get("/api/projects").status_code == 401, "the revoking process refuses the next request"
            time.sleep(Settings.token_cache_seconds)
            assert there.get("/api/projects").status_code == 401, "the other refuses it within the bound"


def test_a_model_activated_through_one_process_predicts_in_the_other(servers, tmp_path):
    a, b = servers
    with a.client() as admin, b.client() as other:
        pid = new_project(admin, "activation")
        [image] = upload(admin, pid, 1, seed=200)
        before = other.post(f"/api/images/{image['id']}/predict", json={}).json()["model_version"]
        imported = admin.post("/api/models", files={"file": ("tiny2.pt", tiny_checkpoint(tmp_path, 2).read_bytes(),
                                                             "application/octet-stream")})
        assert imported.status_code == 201, imported.text
        version = imported.json()["model_version"]
        assert admin.put(f"/api/projects/{pid}/model", json={"model_version": version}).status_code == 200
        after = other.post(f"/api/images/{image['id']}/predict", json={}).json()["model_version"]
    assert before != after and after.startswith(version), (before, after, version)


def test_a_killed_process_job_is_finished_by_the_other_after_its_lease_writing_each_image_once(servers):
    a, b = servers
    with a.client() as client:
        pid = new_project(client, "takeover")
        images = upload(client, pid, JOB_IMAGES, seed=300)
        job = client.post(f"/api/projects/{pid}/prelabel", json={}).json()
    with b.client() as watcher:
        # A holds the job while it lives: B, polling for free leases meanwhile, must not take it.
        started = time.monotonic()
        while True:
            progress = watcher.get(f"/api/jobs/{job['id']}").json()
            assert runner_pid(progress) in (None, a.pid), progress
            if progress["done"] >= 10 and time.monotonic() - started > 1.5 * LEASE_S:
                break
            assert progress["status"] in ("queued", "running") and time.monotonic() - started < 40, progress
            time.sleep(0.02)
        a.kill()
        killed_at = time.monotonic()
        assert progress["done"] < progress["total"] == JOB_IMAGES, "killed mid-job"
        taken_over_at = None
        while (progress := watcher.get(f"/api/jobs/{job['id']}").json())["status"] in ("queued", "running"):
            if taken_over_at is None and runner_pid(progress) == b.pid:
                taken_over_at = time.monotonic()
            assert time.monotonic() - killed_at < 90, progress
            time.sleep(0.02)
        assert progress["status"] == "done" and progress["done"] == JOB_IMAGES and progress["errors"] == 0, progress
        assert runner_pid(progress) == b.pid
        assert taken_over_at is not None and taken_over_at - killed_at >= LEASE_S / 2, "only after A's lease expired"
        for image in images:
            history = watcher.get(f"/api/images/{image['id']}/history").json()
            assert [h["version"] for h in history] == [1], (image["id"], history)
        statuses = {i["status"] for i in watcher.get(f"/api/projects/{pid}/images", params={"limit": 500})
                    .json()["items"]}
        assert statuses == {"prelabeled"}
