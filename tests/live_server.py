"""`rowdetr serve` in a child process on 127.0.0.1, for the end-to-end tests and the benchmarks.

Each `LiveServer` owns a data folder (SQLite + image files, or `--db`) and an admin token;
`client(token)` gives an httpx client with that bearer token. `kill()` is SIGKILL: what a crash or a
power cut does to the server.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

ADMIN_TOKEN = "local-admin-token-0123456789"  # only ever used on loopback
PORT_ATTEMPTS = 3
PORT_TAKEN = "address already in use"  # uvicorn's log line when it cannot bind


def _die_with_parent() -> None:
    """In the child: get SIGTERM when the parent dies, so a killed test run leaves no server behind."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the caller's stop() is the only clean-up


def run_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """`rowdetr ARGS...` (the server's command line) run to its end in the repository, its output captured."""
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parent.parent, timeout=timeout,
                          env=dict(os.environ, OMP_NUM_THREADS="2"))


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class LiveServer:
    def __init__(self, data_dir: Path, *extra_args: str, seed_demo: bool = False, threads: int | None = 1,
                 admin_token: str | None = ADMIN_TOKEN):
        self.data_dir = data_dir
        self.extra_args = list(extra_args) + ([] if seed_demo else ["--no-demo"])
        self.threads = threads
        self.admin_token = admin_token  # None: let the server generate one (printed in its log)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.process: subprocess.Popen | None = None
        self.log_path = data_dir.parent / f"{data_dir.name}-server.log"

    def start(self, timeout: float = 60.0) -> LiveServer:
        """Launch the server and wait until it answers. Tests run side by side, so another test's server can
        bind the port `free_port` gave this one first: then this one starts again on a new port."""
        deadline = time.monotonic() + timeout
        for _attempt in range(PORT_ATTEMPTS):
            self._launch()
            while time.monotonic() < deadline:
                if self.process.poll() is not None:
                    if PORT_TAKEN in self.log():
                        break
                    raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log()}")
                try:
                    # A 200 from another test's server on this port must not count: only this process's socket.
                    if httpx.get(f"{self.url}/api/health", timeout=1.0).status_code == 200 and self.listening():
                        return self
                except httpx.TransportError:
                    pass
                time.sleep(0.1)
            else:
                raise RuntimeError(f"server did not answer within {timeout} s:\n{self.log()}")
            self.port = free_port()
            self.url = f"http://127.0.0.1:{self.port}"
        raise RuntimeError(f"server found its port taken {PORT_ATTEMPTS} times:\n{self.log()}")

    def _launch(self) -> None:
        env = dict(os.environ)
        for name in ("ROWDETR_ADMIN_TOKEN", "OMP_NUM_THREADS"):
            env.pop(name, None)
        if self.admin_token:
            env["ROWDETR_ADMIN_TOKEN"] = self.admin_token
        # threads=None starts the server as a user would, without --threads: on its own default.
        threads = [] if self.threads is None else ["--threads", str(self.threads)]
        if self.threads is not None:
            env["OMP_NUM_THREADS"] = str(self.threads)
        command = [sys.executable, "-m", "app.cli", "serve", "--data", str(self.data_dir), "--port",
                   str(self.port), *threads, "--log-level", "warning", *self.extra_args]
        log = open(self.log_path, "ab")  # noqa: SIM115 - the server process owns it
        self.process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env,
                                        cwd=Path(__file__).resolve().parent.parent, preexec_fn=_die_with_parent)

    def listening(self) -> bool:
        """Whether this server's process holds the socket that listens on its port (Linux's /proc)."""
        inodes = set()
        for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and int(fields[1].rsplit(":", 1)[1], 16) == self.port:  # 0A: LISTEN
                inodes.add(f"socket:[{fields[9]}]")
        try:
            return any(os.readlink(fd) in inodes for fd in Path(f"/proc/{self.process.pid}/fd").iterdir())
        except OSError:  # the process is gone, or a descriptor closed while being read
            return False

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process else None

    def stop(self) -> None:
        if self.process and self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()

    def kill(self) -> None:
        if self.process and self.process.poll() is None:
            self.process.kill()
            self.process.wait()

    def client(self, token: str | None = ADMIN_TOKEN) -> httpx.Client:
        token = self.admin_token if token == ADMIN_TOKEN else token
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=60.0)
