"""The model registry on a running server: the shipped model listed, checkpoints imported (and bad ones
refused), a project's active model switched and rolled back without a restart, pre-label jobs on it."""

from __future__ import annotations

import hashlib
import io
import time
from pathlib import Path

import pytest
import torch
from models import tiny_checkpoint
from users import user_token

from rowdetr.checkpoint import read_checkpoint
from rowdetr.data.synthetic import generate
from rowdetr.inference import encode_image
from rowdetr.model import build_model, tiny_config
from rowdetr.weights import DEMO_CHECKPOINT


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("models"), seed=5)


def import_model(admin, name: str, data: bytes):
    return admin.post("/api/models", files={"file": (name, data, "application/octet-stream")})


def versions(admin) -> list[str]:
    response = admin.get("/api/models")
    assert response.status_code == 200, response.text
    return [m["model_version"] for m in response.json()]


def base_version(prediction_version: str) -> str:
    """A prediction's model_version is the registry's, marked with the server's post-processes (+refine2)."""
    return prediction_version.split("+")[0]


def test_the_shipped_model_is_listed_and_a_checkpoint_imports_once(server, admin, tiny):
    models = admin.get("/api/models").json()
    assert [(m["source"], m["sha256"]) for m in models] == [("shipped", sha256(DEMO_CHECKPOINT.read_bytes()))]
    shipped = models[0]["model_version"]
    assert base_version(admin.get("/api/health").json()["model_version"]) == shipped

    response = import_model(admin, "tiny.pt", tiny.read_bytes())
    assert response.status_code == 201, response.text
    record = response.json()
    assert record["model_version"] == read_checkpoint(tiny)["model_version"]
    assert (record["source"], record["sha256"], record["parent_version"]) == ("imported", sha256(tiny.read_bytes()),
                                                                             None)
    assert import_model(admin, "again.pt", tiny.read_bytes()).json() == record, "the same model twice is one record"
    assert versions(admin) == [shipped, record["model_version"]]

    labeler = user_token(admin, "lab", "labeler")
    with server.client(labeler) as client:
        assert versions(client) == [shipped, record["model_version"]], "any logged-in user sees the registry"
        refused = import_model(client, "tiny.pt", tiny.read_bytes())
        assert refused.status_code == 403, "only an admin imports"


def corrupted(tiny: Path) -> bytes:
    """The checkpoint cut off halfway, as an interrupted copy leaves it."""
    data = tiny.read_bytes()
    return data[: len(data) // 2]


def foreign(tiny: Path) -> bytes:
    """A torch file of someone else's model: weights, but no RowDetr checkpoint around them."""
    buffer = io.BytesIO()
    torch.save({"state_dict": build_model(tiny_config()).state_dict(), "epoch": 3}, buffer)
    return buffer.getvalue()


def edited(tiny: Path) -> bytes:
    """A RowDetr checkpoint whose weights were changed after it was written."""
    payload = torch.load(tiny, weights_only=False)
    name = next(iter(payload["weights"]))
    payload["weights"][name] = payload["weights"][name] + 1
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return buffer.getvalue()


@pytest.mark.parametrize(("make", "reason"), [
    (corrupted, "not a readable checkpoint"),
    (foreign, "not a RowDetr checkpoint"),
    (edited, "weights do not match their recorded sha256"),
])
def test_a_bad_checkpoint_is_refused_naming_the_file_and_nothing_is_registered(server, admin, tiny, make, reason):
    before = versions(admin)
    response = import_model(admin, "field-model.pt", make(tiny))
    assert response.status_code == 422
    assert response.json()["detail"].startswith("file: field-model.pt: ")
    assert reason in response.json()["detail"]
    assert versions(admin) == before
    assert [p.name for p in (server.data_dir / "models").iterdir() if not p.name.endswith(".pt")] == [], \
        "no upload is left behind"


def test_a_projects_active_model_switches_its_predicts_without_a_restart_and_rolls_back(server, admin, tiny):
    tiny_version = import_model(admin, "tiny.pt", tiny.read_bytes()).json()["model_version"]
    shipped = versions(admin)[0]
    pid = admin.post("/api/projects", json={"name": "switching"}).json()["id"]
    other = admin.post("/api/projects", json={"name": "bystander"}).json()["id"]
    png = encode_image(generate("easy", 7, (320, 192)).image)
    iid = admin.post(f"/api/projects/{pid}/images", files=[("files", ("a.png", png, "image/png"))]).json()[0]["id"]
    other_iid = admin.post(f"/api/projects/{other}/images",
                           files=[("files", ("a.png", png, "image/png"))]).json()[0]["id"]

    def predict(image_id: int) -> dict:
        response = admin.post(f"/api/images/{image_id}/predict", json={"threshold": 0.05})
        assert response.status_code == 200, response.text
        return response.json()

    first = predict(iid)
    assert base_version(first["model_version"]) == shipped
    assert admin.get(f"/api/projects/{pid}").json()["model_version"] == shipped

    activated = admin.put(f"/api/projects/{pid}/model", json={"model_version": tiny_version})
    assert activated.status_code == 200, activated.text
    assert activated.json()["model_version"] == tiny_version
    assert admin.get(f"/api/projects/{pid}").json()["model_version"] == tiny_version
    switched = predict(iid)
    assert base_version(switched["model_version"]) == tiny_version
    assert switched["cached"] is False, "the new model predicts for itself: the cache is per model version"
    assert predict(iid)["cached"] is True
    assert base_version(predict(other_iid)["model_version"]) == shipped, "other projects keep their model"

    job = admin.post(f"/api/projects/{pid}/prelabel", json={"only_unlabeled": True}).json()
    assert base_version(job["model_version"]) == tiny_version, "pre-label jobs use the project's model"
    deadline = time.monotonic() + 60
    while admin.get(f"/api/jobs/{job['id']}").json()["status"] != "done" and time.monotonic() < deadline:
        time.sleep(0.1)
    assert base_version(admin.get(f"/api/images/{iid}/annotation").json()["model_version"]) == tiny_version

    rolled_back = admin.put(f"/api/projects/{pid}/model", json={"model_version": shipped})
    assert rolled_back.json()["model_version"] == shipped
    again = predict(iid)
    assert (again["model_version"], again["rows"], again["cached"]) == (first["model_version"], first["rows"], True)


def test_only_a_registered_model_can_be_activated_and_only_by_a_reviewer(server, admin, tiny):
    pid = admin.post("/api/projects", json={"name": "guarded"}).json()["id"]
    before = admin.get(f"/api/projects/{pid}").json()["model_version"]
    unknown = admin.put(f"/api/projects/{pid}/model", json={"model_version": "tiny-00000000"})
    assert unknown.status_code == 422
    assert unknown.json()["detail"].startswith("model_version: 'tiny-00000000' is not a registered model")
    labeler = user_token(admin, "lab", "labeler", (pid,))
    with server.client(labeler) as client:
        tiny_version = read_checkpoint(tiny)["model_version"]
        assert client.put(f"/api/projects/{pid}/model", json={"model_version": tiny_version}).status_code == 403
    assert admin.get(f"/api/projects/{pid}").json()["model_version"] == before
