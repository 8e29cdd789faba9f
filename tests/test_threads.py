"""The model's torch threads: `rowdetr serve` without `--threads` runs the documented default (half the cores
it may use, at least one), `--threads N` sets it, and /api/health says which count is in use."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from live_server import LiveServer

from rowdetr.data.synthetic import generate
from rowdetr.inference import encode_image

ROOT = Path(__file__).resolve().parent.parent


def documented_default() -> int:
    """README, "Command line": half the cores, at least 1 (1 on this 2-core machine, where torch's own is 2)."""
    return max(1, len(os.sched_getaffinity(0)) // 2)


def health_threads(live: LiveServer) -> int:
    with live.client(token=None) as anonymous:
        return anonymous.get("/api/health").json()["torch_threads"]


def test_serve_without_threads_runs_the_documented_default(tmp_path):
    live = LiveServer(tmp_path / "data", threads=None).start()  # started as a user starts it
    try:
        assert health_threads(live) == documented_default()
        with live.client() as admin:  # and the model answers on it
            pid = admin.post("/api/projects", json={"name": "p"}).json()["id"]
            png = encode_image(generate("mixed", 3, (640, 384)).image)
            upload = admin.post(f"/api/projects/{pid}/images", files=[("files", ("a.png", png, "image/png"))])
            iid = upload.json()[0]["id"]
            assert admin.post(f"/api/images/{iid}/predict", json={}).json()["rows"]
    finally:
        live.stop()


def test_threads_flag_sets_the_count(tmp_path):
    # The flag alone (LiveServer's threads= would set OMP_NUM_THREADS too, which torch obeys by itself).
    live = LiveServer(tmp_path / "data", "--threads", "2", threads=None).start()
    try:
        assert health_threads(live) == 2
    finally:
        live.stop()


def test_threads_below_one_are_refused(tmp_path):
    done = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--data", str(tmp_path / "data"), "--threads",
                           "0"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode != 0
    assert "--threads 0: must be at least 1" in done.stderr
    assert not (tmp_path / "data").exists()  # refused before anything was made
