"""`rowdetr serve --workers 2`: uvicorn's supervisor with two worker processes behind one port, over one
PostgreSQL database. The workers are found as the supervisor's spawned children in /proc; a worker is ready
once it logged uvicorn's "Application startup complete." (the server runs at --log-level info here)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import httpx
import pytest
from conftest import postgres_database
from live_server import LiveServer
from models import tiny_checkpoint
from test_server import wait_for_job
from test_server_processes import new_project, runner_pid, upload

READY = "Application startup complete."


def worker_pids(supervisor: int) -> set[int]:
    """The supervisor's worker processes: its children started by multiprocessing's spawn (not its
    resource tracker)."""
    found = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat, command = (entry / "stat").read_text(), (entry / "cmdline").read_bytes()
        except OSError:  # the process ended while we looked
            continue
        parent = int(stat.rsplit(")", 1)[1].split()[1])
        if parent == supervisor and b"spawn_main" in command:
            found.add(int(entry.name))
    return found


def running(pid: int) -> bool:
    """Whether the process exists and is not a zombie waiting to be reaped."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_for(condition, what: str, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while not (value := condition()):
        assert time.monotonic() < deadline, f"{what} within {timeout} s"
        time.sleep(0.1)
    return value


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("workers")
    tiny = tiny_checkpoint(folder, seed=2)
    with postgres_database() as url:
        live = LiveServer(folder / "data", "--db", url, "--model", str(tiny), "--workers", "2", "--job-lease", "2",
                          "--prelabel-batch", "1", "--log-level", "info")
        live.start(timeout=240)
        try:
            wait_for(lambda: live.log().count(READY) >= 2, "both workers ready", timeout=240)
            yield live
        finally:
            live.stop()


def test_two_projects_jobs_run_at_once_one_in_each_worker(server):
    workers = worker_pids(server.pid)
    assert len(workers) == 2, workers
    with server.client() as client:
        projects = [new_project(client, name) for name in ("north", "south")]
        for index, pid in enumerate(projects):
            upload(client, pid, 80, seed=500 + 100 * index)
        jobs = [client.post(f"/api/projects/{pid}/prelabel", json={}).json() for pid in projects]
        # Each process runs one job at a time, so while one worker is busy the other claims the second job.
        jobs = [wait_for_job(client, job["id"]) for job in jobs]
    for job in jobs:
        assert (job["status"], job["done"], job["errors"]) == ("done", 80, 0), job
    assert {runner_pid(job) for job in jobs} == workers, "each worker ran one of the two jobs"


def test_a_killed_worker_is_replaced_while_the_port_keeps_answering(server):
    workers = worker_pids(server.pid)
    victim = min(workers)
    ready_before = server.log().count(READY)
    os.kill(victim, signal.SIGKILL)
    answers = []

    def replaced() -> bool:
        with httpx.Client() as fresh:  # a new connection each time: any live worker may accept it
            answers.append(fresh.get(f"{server.url}/api/health", timeout=10).status_code)
        now = worker_pids(server.pid)
        return len(now) == 2 and victim not in now and server.log().count(READY) > ready_before

    wait_for(replaced, "a new worker in place of the killed one", timeout=180)
    assert set(answers) == {200}, answers
    assert len(worker_pids(server.pid) & workers) == 1, "the other worker kept running"


def test_interrupting_the_supervisor_stops_every_worker(server):
    workers = worker_pids(server.pid)
    assert len(workers) == 2
    server.stop()
    assert server.process.returncode is not None
    for pid in workers:
        wait_for(lambda pid=pid: not running(pid), f"worker {pid} ended", timeout=30)
