"""Training from the store on a running server: a tiny model fine-tuned on a few submitted images through
the API, its model registered with parent, snapshot and metrics; one job per project, too few images,
cancel, bad values, and a job that survives a restart of the server."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from live_server import LiveServer
from models import tiny_checkpoint

from rowdetr.checkpoint import read_checkpoint
from rowdetr.data.synthetic import generate
from rowdetr.inference import encode_image

SIZE = (160, 96)  # the tiny model's input size


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("models"), seed=9)


@pytest.fixture(scope="module")
def live(tmp_path_factory, tiny):
    """A server whose own model is the tiny one: training starts from it by default."""
    server = LiveServer(tmp_path_factory.mktemp("train") / "data", "--model", str(tiny)).start()
    yield server
    server.stop()


@pytest.fixture(scope="module")
def admin(live):
    with live.client() as client:
        yield client


def add_images(admin, pid: int, count: int, seed: int) -> list[int]:
    files = [("files", (f"f{seed + i}.png", encode_image(generate("easy", seed + i, SIZE).image), "image/png"))
             for i in range(count)]
    response = admin.post(f"/api/projects/{pid}/images", files=files)
    assert response.status_code == 201, response.text
    return [image["id"] for image in response.json()]


def label(admin, iid: int, seed: int, status: str) -> int:
    """Save the synthetic truth (every third point of each row) with `status`; the new version."""
    rows = [{"points": row[::3].tolist()} for row in generate("easy", seed, SIZE).rows]
    response = admin.put(f"/api/images/{iid}/annotation", json={"base_version": 0, "rows": rows, "status": status})
    assert response.status_code == 200, response.text
    return response.json()["version"]


def project(admin, name: str, submitted: int, seed: int, others: tuple[str, ...] = ()) -> tuple[int, list[int]]:
    """A project with `submitted` submitted images (every other one reviewed), then one image per status
    in `others` ("unlabeled" for none); the ids of the submitted and reviewed ones."""
    pid = admin.post("/api/projects", json={"name": name}).json()["id"]
    ids = add_images(admin, pid, submitted + len(others), seed)
    for k, iid in enumerate(ids[:submitted]):
        label(admin, iid, seed + k, "reviewed" if k % 2 else "submitted")
    for k, (iid, status) in enumerate(zip(ids[submitted:], others, strict=True)):
        if status != "unlabeled":
            label(admin, iid, seed + submitted + k, status)
    return pid, ids[:submitted]


def wait_for(admin, jid: int, until, timeout: float = 90.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = admin.get(f"/api/train-jobs/{jid}").json()
        if until(job):
            return job
        time.sleep(0.2)
    raise AssertionError(f"training job {jid} did not get there in {timeout} s: {job}")


def finished(job: dict) -> bool:
    return job["status"] not in ("queued", "running")


def trainers(job_dir: Path) -> list[int]:
    """The pids of the processes training in `job_dir`."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"rowdetr.cli" in cmdline and str(job_dir).encode() in b" ".join(cmdline):
            pids.append(int(proc.name))
    return pids


def test_a_job_trains_on_the_submitted_images_and_registers_its_model_without_activating_it(live, admin, tiny):
    base = read_checkpoint(tiny)["model_version"]
    pid, labeled = project(admin, "trained", 5, 100, others=("in_progress", "unlabeled"))
    annotations = {iid: admin.get(f"/api/images/{iid}/annotation").json() for iid in labeled}
    response = admin.post(f"/api/projects/{pid}/train", json={"max_minutes": 2, "val_fraction": 0.2, "epochs": 3})
    assert response.status_code == 202, response.text
    job = response.json()
    assert job["params"]["base_model_version"] == base, "the project's active model by default"
    assert job["snapshot"] == {"project_id": pid, "images": [
        {"image_id": iid, "version": annotations[iid]["version"]} for iid in labeled]}, \
        "only the submitted and reviewed images, at their versions"

    done = wait_for(admin, job["id"], finished)
    assert done["status"] == "done", done
    assert [e["epoch"] for e in done["history"]] == [1, 2, 3] and done["epoch"] == 3
    validated = [e for e in done["history"] if e["val"] is not None]
    assert validated[0]["epoch"] == 1 and validated[-1]["epoch"] == 3, "validated first, at most every 15 s, and last"
    assert all(set(e["val"]) >= {"tusimple_f1", "crda", "lpd_fraction"} for e in validated)
    assert done["loss"] == done["history"][-1]["train_loss"]

    models = {m["model_version"]: m for m in admin.get("/api/models").json()}
    new = models[done["model_version"]]
    assert (new["source"], new["parent_version"], new["snapshot"]) == ("trained", base, job["snapshot"])
    assert new["model_version"] != base and new["model_version"].startswith(f"project{pid}-")
    held_out = new["metrics"]["held_out_images"]
    assert len(held_out) == 1 and held_out[0].split(".")[0] in {str(i) for i in labeled}
    assert set(new["metrics"]["before"]) == set(new["metrics"]["after"]) >= {"tusimple_f1", "crda"}
    assert admin.get(f"/api/projects/{pid}").json()["model_version"] == base, "registered, not activated"
    assert {iid: admin.get(f"/api/images/{iid}/annotation").json() for iid in labeled} == annotations, \
        "training changes no annotation"

    assert admin.put(f"/api/projects/{pid}/model", json={"model_version": new["model_version"]}).status_code == 200
    prediction = admin.post(f"/api/images/{labeled[0]}/predict", json={"threshold": 0.5}).json()
    assert prediction["model_version"].split("+")[0] == new["model_version"]


def test_a_second_job_is_refused_while_one_runs_and_cancel_ends_its_process(live, admin):
    pid, _ = project(admin, "busy", 4, 200)
    job = admin.post(f"/api/projects/{pid}/train", json={"epochs": 500, "max_minutes": 3}).json()
    second = admin.post(f"/api/projects/{pid}/train", json={"epochs": 2})
    assert second.status_code == 409
    assert f"already has training job {job['id']}" in second.json()["detail"]

    job_dir = live.data_dir / "training" / f"job-{job['id']}"
    wait_for(admin, job["id"], lambda j: j["epoch"] >= 1)
    assert trainers(job_dir), "it trains in a child process"
    cancelled = admin.post(f"/api/train-jobs/{job['id']}/cancel")
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    deadline = time.monotonic() + 10
    while trainers(job_dir) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert trainers(job_dir) == [], "its process ended"
    time.sleep(1.0)
    after = admin.get(f"/api/train-jobs/{job['id']}").json()
    assert (after["status"], after["model_version"]) == ("cancelled", None)
    assert admin.post(f"/api/projects/{pid}/train", json={"epochs": 1}).status_code == 202, "the next may start"


def test_too_few_labeled_images_are_refused_with_the_number_needed_and_bad_values_by_name(live, admin):
    pid, _ = project(admin, "small", 3, 300, others=("in_progress", "unlabeled"))
    few = admin.post(f"/api/projects/{pid}/train", json={})
    assert few.status_code == 422
    assert few.json()["detail"] == ("images: training needs at least 4 submitted or reviewed images; "
                                    "this project has 3 (label 1 more)")
    for body, field in (({"val_fraction": 1.5}, "val_fraction"), ({"mix": "meadow:8"}, "mix"),
                        ({"max_minutes": 0}, "max_minutes"), ({"base_model_version": "nope-1"}, "base_model_version")):
        refused = admin.post(f"/api/projects/{pid}/train", json=body)
        assert refused.status_code == 422 and refused.json()["detail"].startswith(field), (body, refused.text)
    offered = admin.get("/api/train-options").json()["mix_presets"]
    assert "field" in offered and "heldout" not in offered, offered  # the evaluation-only preset is not offered
    for preset in offered:  # every offered preset passes the mix check: only the image count is refused
        assert admin.post(f"/api/projects/{pid}/train", json={"mix": f"{preset}:8"}).json()["detail"].startswith(
            "images:"), preset
    assert admin.get(f"/api/projects/{pid}/train-jobs").json() == [], "no job was stored"


def test_a_running_job_resumes_from_its_last_checkpoint_after_a_restart(tmp_path, tiny):
    first = LiveServer(tmp_path / "data", "--model", str(tiny)).start()
    try:
        with first.client() as client:
            pid, _ = project(client, "restarted", 4, 400)
            job = client.post(f"/api/projects/{pid}/train", json={"epochs": 8, "max_minutes": 3}).json()
            wait_for(client, job["id"], lambda j: j["epoch"] >= 2)
    finally:
        first.stop()
    job_dir = tmp_path / "data" / "training" / f"job-{job['id']}"
    progress = json.loads((job_dir / "run" / "history.json").read_text())
    assert 2 <= len(progress) < 8, "stopped mid-run"
    assert trainers(job_dir) == [], "the server ended its training process as it stopped"

    again = LiveServer(tmp_path / "data", "--model", str(tiny)).start()
    try:
        with again.client() as client:
            done = wait_for(client, job["id"], finished)
    finally:
        again.stop()
    assert done["status"] == "done", done
    assert [e["epoch"] for e in done["history"]] == list(range(1, 9))
    assert "resumed from" in (job_dir / "train.log").read_text(), "it went on from last.pt"
