"""`rowdetr models list|import|export` run as a user runs them (`python -m app.cli`, tests/live_server.run_cli),
on a fresh data folder and on the data folder of a running server, which sees an import at once."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from live_server import run_cli
from models import tiny_checkpoint
from test_model_registry import corrupted, edited, foreign

from annotations.registry import ModelRegistry, ModelSource
from annotations.store import Store
from rowdetr.checkpoint import read_checkpoint


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def ok(*args: str) -> str:
    result = run_cli(*args)
    assert result.returncode == 0, result.stderr
    return result.stdout


def listed(data: Path) -> list[list[str]]:
    """The table `models list` prints, one list of cells per model (the header left out)."""
    lines = ok("models", "list", "--data", str(data)).splitlines()
    assert lines[0].split()[:5] == ["version", "parent", "created", "source", "sha256"]
    return [line.split() for line in lines[1:]]


@pytest.fixture()
def tiny(tmp_path) -> Path:
    return tiny_checkpoint(tmp_path, seed=21)


def test_import_registers_a_checkpoint_once_and_list_shows_it(tmp_path, tiny):
    data = tmp_path / "data"
    version = read_checkpoint(tiny)["model_version"]
    assert version in ok("models", "import", str(tiny), "--data", str(data))
    again = ok("models", "import", str(tiny), "--data", str(data))
    assert "already registered" in again
    [row] = listed(data)
    assert row[0] == version
    assert row[1] == "-", "an imported model that was not fine-tuned has no parent"
    assert row[4] == "imported"
    assert sha256(tiny).startswith(row[5])
    kept = data / "models" / f"{version}.pt"
    assert sha256(kept) == sha256(tiny), "the registry keeps its own copy of the file"


@pytest.mark.parametrize(("make", "reason"), [
    (corrupted, "not a readable checkpoint"),
    (foreign, "not a RowDetr checkpoint"),
    (edited, "weights do not match their recorded sha256"),
])
def test_a_bad_checkpoint_is_refused_naming_the_file_and_nothing_is_registered(tmp_path, tiny, make, reason):
    data = tmp_path / "data"
    bad = tmp_path / "field-model.pt"
    bad.write_bytes(make(tiny))
    result = run_cli("models", "import", str(bad), "--data", str(data))
    assert result.returncode == 2
    assert f"{bad}: " in result.stderr and reason in result.stderr, result.stderr
    assert ok("models", "list", "--data", str(data)).startswith("no models registered")
    assert list((data / "models").iterdir()) == [], "no upload is left behind"


def test_export_copies_the_registered_file_and_refuses_what_it_cannot_vouch_for(tmp_path, tiny):
    data = tmp_path / "data"
    ok("models", "import", str(tiny), "--data", str(data))
    version = read_checkpoint(tiny)["model_version"]
    out = tmp_path / "out.pt"
    ok("models", "export", version, str(out), "--data", str(data))
    assert out.read_bytes() == tiny.read_bytes()
    folder = tmp_path / "exports"
    folder.mkdir()
    ok("models", "export", version, str(folder), "--data", str(data))
    assert (folder / f"{version}.pt").read_bytes() == tiny.read_bytes(), "a folder gets VERSION.pt"

    again = run_cli("models", "export", version, str(out), "--data", str(data))
    assert again.returncode == 2 and "already exists" in again.stderr, again.stderr
    unknown = run_cli("models", "export", "nope-1234", str(tmp_path / "x.pt"), "--data", str(data))
    assert unknown.returncode == 2 and "'nope-1234' is not a registered model" in unknown.stderr, unknown.stderr
    assert not (tmp_path / "x.pt").exists()

    kept = data / "models" / f"{version}.pt"
    kept.write_bytes(edited(tiny))  # changed on disk after it was registered
    changed = run_cli("models", "export", version, str(tmp_path / "y.pt"), "--data", str(data))
    assert changed.returncode == 2 and "is not the file that was registered" in changed.stderr, changed.stderr
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("y.pt")) == [], "no partial copy is left"


def test_list_shows_a_trained_models_parent_and_its_metrics_before_and_after(tmp_path, tiny):
    data = tmp_path / "data"
    data.mkdir()
    store = Store(f"sqlite:///{(data / 'rowdetr.db').resolve()}", data / "images")
    try:
        registry = ModelRegistry(store.engine, data / "models")
        registry.register(tiny, "project1-0a1b2c3d", ModelSource.trained, parent_version="demo-99887766",
                          metrics={"before": {"crda": 0.47, "tusimple_f1": 0.612},
                                   "after": {"crda": 0.553, "tusimple_f1": 0.7}})
    finally:
        store.close()
    [row] = listed(data)
    assert row[:2] == ["project1-0a1b2c3d", "demo-99887766"]
    assert row[4] == "trained"
    assert row[-4:] == ["CRDA", "0.47->0.55", "F1", "0.61->0.70"]


def test_a_running_server_sees_a_model_imported_on_its_data_folder(server, admin, tiny):
    shipped = [m["model_version"] for m in admin.get("/api/models").json()]
    assert [row[0] for row in listed(server.data_dir)] == shipped, "the server's registry, shipped model included"
    ok("models", "import", str(tiny), "--data", str(server.data_dir))
    version = read_checkpoint(tiny)["model_version"]
    assert [m["model_version"] for m in admin.get("/api/models").json()] == [*shipped, version]
