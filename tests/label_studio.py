"""A real Label Studio (the one scripts/setup.sh installs in .lsvenv) on 127.0.0.1, for the tests.

`LabelStudio(folder).start()` runs it (or `launch()`, other work, then `wait_ready()`) with a fresh data
folder, a preset user and a legacy API token, the flags a loopback ML backend needs, and strict prediction
validation (without it Label Studio stores any region it is sent). `client()` is an httpx client with the
token. `stop()` ends it.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import httpx
from live_server import _die_with_parent, free_port

ROOT = Path(__file__).resolve().parent.parent
LABEL_STUDIO = ROOT / ".lsvenv" / "bin" / "label-studio"
VERSION = "1.23.2"
USER, PASSWORD = "ci@example.com", "ci-pass-123"
TOKEN = "ci0123456789abcdef0123456789abcdef0123"  # only ever used on loopback
STARTED = re.compile(rb"Starting development server at http://127\.0\.0\.1:(\d+)/")


class LabelStudio:
    def __init__(self, folder: Path):
        self.folder = folder
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = folder / "label-studio.log"
        self.process: subprocess.Popen | None = None

    def environment(self) -> dict[str, str]:
        env = dict(os.environ)
        env.update({
            "LABEL_STUDIO_BASE_DATA_DIR": str(self.folder / "base"),  # else it writes into the home folder
            "LABEL_STUDIO_USERNAME": USER, "LABEL_STUDIO_PASSWORD": PASSWORD, "LABEL_STUDIO_USER_TOKEN": TOKEN,
            "LABEL_STUDIO_ENABLE_LEGACY_API_TOKEN": "true",  # read when the organisation is made, at first start
            "LABEL_STUDIO_HOST": self.url,  # what /setup tells the backend to fetch uploaded images from
            # A backend on 127.0.0.1 is refused twice otherwise (URL check, then the webhook's SSRF check);
            # acceptable only because this Label Studio listens on loopback alone.
            "ML_BLOCK_LOCAL_IP": "false", "SSRF_PROTECTION_ENABLED": "false",
            "fflag_feat_utc_210_prediction_validation_15082025": "true",  # strict prediction validation
            "SENTRY_DSN": "", "FRONTEND_SENTRY_DSN": "", "COLLECT_ANALYTICS": "false", "LATEST_VERSION_CHECK": "false",
        })
        return env

    def start(self) -> LabelStudio:
        self.launch()
        return self.wait_ready()

    def launch(self) -> None:
        """Start the process; from the main thread (the child is ended when the thread that started it ends)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        log = open(self.log_path, "ab")  # noqa: SIM115 - the process owns it
        self.process = subprocess.Popen(
            [str(LABEL_STUDIO), "start", "--internal-host", "127.0.0.1", "--port", str(self.port), "--no-browser",
             "--data-dir", str(self.folder / "data")],
            stdout=log, stderr=subprocess.STDOUT, env=self.environment(), cwd=self.folder,
            preexec_fn=_die_with_parent)

    def wait_ready(self, timeout: float = 150.0) -> LabelStudio:
        """Until /health answers: a fresh data folder costs it its database migrations first."""
        assert self.process is not None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"Label Studio exited with {self.process.returncode}:\n{self.log()[-3000:]}")
            moved = STARTED.search(self.log_path.read_bytes())
            if moved and int(moved.group(1)) != self.port:  # it takes the next free port without saying so
                self.port = int(moved.group(1))
                self.url = f"http://127.0.0.1:{self.port}"
            try:
                if httpx.get(f"{self.url}/health", timeout=1.0).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.5)
        self.stop()
        raise RuntimeError(f"Label Studio did not answer within {timeout} s:\n{self.log()[-3000:]}")

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers={"Authorization": f"Token {TOKEN}"}, timeout=60.0)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self) -> None:
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
