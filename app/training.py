"""Training jobs: `rowdetr train --init BASE` on a project's labeled images, in a child process at low priority.

Each job gets a folder under the server's data folder: data/ (the snapshot's images and reference
labels, annotations.training_set), train.toml (the settings), run/ (what `rowdetr train` writes) and
train.log. A thread per job starts the child, reads the run's history.json every POLL_S for epoch,
loss and validation metrics, and when the run ends has a second child (app.train_report) export the
best checkpoint and measure it and its base on the held-out images; the new model is then registered
(parent, snapshot, metrics) but not activated: a reviewer chooses to.

The children run under `nice` (NICE_INCREMENT), so a labeler's predicts on the model's thread win the
cores whenever both want them. A server that stops (or dies: the children get SIGTERM with it) leaves
its running jobs running in the database; the next start resumes each from its run's last.pt with
`--resume`, with the minutes its finished epochs used taken off its budget, or starts it again from the
base when no checkpoint was written yet. A job that cannot go on (its base model gone, a broken run)
fails with the reason.

Several server processes may share one database: each job is run by the process holding its lease
(annotations.leases). A claiming thread takes every active job nobody else holds and renews the leases
of the jobs it runs; a job whose lease another process took over has its child ended here. When a
process dies (its children with it), another claims the job once the lease has expired and resumes
it from last.pt, which lies in the shared data folder.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from annotations.leases import DEFAULT_LEASE_SECONDS, process_name
from annotations.registry import ModelRegistry, ModelSource
from annotations.schemas import JobStatus
from annotations.store import NotFound, Store
from annotations.train_jobs import TrainJob, TrainJobStore, TrainRequest
from annotations.training_set import write_training_set

log = logging.getLogger("rowdetr.training")

NICE_INCREMENT = 10  # how much lower than the server a training child runs
POLL_S = 0.5  # how often a job's thread reads the run's progress
LOG_TAIL_CHARS = 1500  # of a failed run's log, kept as its error
REPO_ROOT = Path(__file__).resolve().parent.parent
#: Settings of a fine-tune on a project's images that the request does not choose. A fine-tune runs a few
#: few thousand steps at most: the demo preset's 300 warm-up steps and slow EMA (0.999) would leave the
#: new weights next to the base's, so both are shortened; last.pt every minute keeps a restart's loss
#: small; epochs of tens of images take seconds, so they are validated every quarter of a minute. A new
#: field's soil, light and camera are what the backbone sees first, so it trains at the heads' rate.
FINE_TUNE_SETTINGS = {"preset": "demo", "batch_size": 4, "workers": 0, "warmup_steps": 20, "ema_decay": 0.99,
                      "ema_warmup_steps": 20, "checkpoint_minutes": 1.0, "val_limit": 100,
                      "val_every_minutes": 0.25, "backbone_lr_factor": 1.0}


def _child_setup() -> None:
    """In the child: a lower priority, and SIGTERM when the server dies (no training left orphaned)."""
    os.nice(NICE_INCREMENT)
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _toml(settings: dict[str, object]) -> str:
    lines = []
    for key, value in settings.items():
        if value is None:
            continue
        text = ("true" if value else "false") if isinstance(value, bool) else (
            f'"{value}"' if isinstance(value, str) else repr(value))
        lines.append(f"{key} = {text}")
    return "\n".join(lines) + "\n"


class TrainRunner:
    def __init__(self, jobs: TrainJobStore, registry: ModelRegistry, store: Store, work_dir: Path,
                 lease_seconds: float = DEFAULT_LEASE_SECONDS, owner: str | None = None):
        self.jobs, self.registry, self.store = jobs, registry, store
        self.work_dir = Path(work_dir)
        self.leases = jobs.leases(owner or process_name(), lease_seconds)
        self._stop = threading.Event()
        self._wake = threading.Event()  # a job was queued here: claim it now rather than at the next poll
        self._children: dict[int, subprocess.Popen] = {}  # job id -> its running child
        self._threads: dict[int, threading.Thread] = {}
        self._lost: set[int] = set()  # running jobs whose lease another process has taken over
        self._lock = threading.Lock()
        self._claimer = threading.Thread(target=self._claim_loop, name="train-leases", daemon=True)

    def start(self) -> None:
        """Claim every job an earlier run of the server left queued or running, and every new one."""
        self._claimer.start()

    def submit(self, job: TrainJob) -> None:
        self._wake.set()

    def _claim_loop(self) -> None:
        """Renew the leases of the jobs running here, end those another process took, claim the free ones."""
        while not self._stop.is_set():
            try:
                for job_id in list(self._threads):
                    if not self.leases.renew(job_id):
                        self._lost.add(job_id)
                        self._terminate(job_id)
                while not self._stop.is_set() and (claim := self.leases.claim(exclude=set(self._threads))):
                    log.info("running training job %d (before: %s)", claim.job_id, claim.previous_owner or "nobody")
                    self._launch(claim.job_id)
            except Exception:  # the database is away: the next round tries again, before the leases end
                log.exception("claiming training jobs failed")
            self._wake.wait(self.leases.seconds / 4)
            self._wake.clear()

    def start_job(self, project_id: int, params: TrainRequest, created_by: str | None) -> TrainJob:
        """Record a project's training job (its snapshot taken now) and start it. Raises NotFound for an
        unknown base model, TrainJobBusy while the project trains, TooFewImages below the minimum."""
        self.registry.get(params.base_model_version)
        job = self.jobs.create(project_id, params, created_by=created_by)
        self.submit(job)
        return job

    def cancel(self, job_id: int) -> TrainJob:
        """Cancel in the database, then end the child at once (its thread sees the status and stops)."""
        job = self.jobs.cancel(job_id)
        self._terminate(job_id)
        return job

    def stop(self, timeout: float = 30.0) -> None:
        """End the children and their threads; the jobs stay running in the database, for the next start."""
        self._stop.set()
        self._wake.set()
        running = list(self._threads)
        for job_id in list(self._children):
            self._terminate(job_id)
        for thread in [*self._threads.values(), self._claimer]:
            if thread.is_alive():
                thread.join(timeout)
        for job_id in running:  # another process may go on with them at once
            if job_id not in self._lost:
                self.leases.release(job_id)

    def job_dir(self, job_id: int) -> Path:
        return self.work_dir / f"job-{job_id}"

    def _launch(self, job_id: int) -> None:
        thread = threading.Thread(target=self._attempt, args=(job_id,), name=f"train-{job_id}", daemon=True)
        self._threads[job_id] = thread
        thread.start()

    def _terminate(self, job_id: int) -> None:
        with self._lock:
            child = self._children.get(job_id)
        if child is not None and child.poll() is None:
            child.terminate()

    def _attempt(self, job_id: int) -> None:
        try:
            self._run(job_id)
        except Exception as error:  # the job fails with the reason; the server goes on
            log.exception("training job %d failed", job_id)
            try:
                self.jobs.finish(job_id, JobStatus.failed, error=f"{type(error).__name__}: {error}")
            except NotFound:  # deleted with its project
                log.warning("training job %d was deleted with its project", job_id)
        finally:
            self._threads.pop(job_id, None)
            self._lost.discard(job_id)

    def _run(self, job_id: int) -> None:
        job = self.jobs.get(job_id)
        if not job.status.active:
            return
        folder = self.job_dir(job_id)
        data, run, settings = folder / "data", folder / "run", folder / "train.toml"
        base = self.registry.path_of(job.params.base_model_version)
        if not base.is_file():
            raise FileNotFoundError(f"the base model's file {base} is gone")
        if not data.is_dir():  # the snapshot's versions are kept: the same folder whenever it is written
            write_training_set(self.store, job.snapshot, data)
        if not settings.exists():
            settings.write_text(_toml({**FINE_TUNE_SETTINGS, "name": f"project{job.project_id}",
                                       "epochs": job.params.epochs, "val_fraction": job.params.val_fraction,
                                       "mix": job.params.mix}))
        last = run / "last.pt"
        spent = sum(epoch.seconds for epoch in job.history) / 60
        start = ["--resume", str(last)] if last.exists() else ["--init", str(base)]
        command = [sys.executable, "-m", "rowdetr.cli", "train", "--config", str(settings), "--data", str(data),
                   "--out", str(run), *start, "--max-minutes", f"{max(job.params.max_minutes - spent, 0.05):g}"]
        self.jobs.progress(job_id, [epoch.model_dump() for epoch in job.history])  # running
        returncode = self._watch(job_id, command, folder / "train.log", run)
        if returncode is None:
            return  # cancelled, or the server is stopping
        if returncode != 0:
            raise RuntimeError(f"rowdetr train exited with {returncode}: {self._log_tail(folder / 'train.log')}")
        self._register(job, folder, base)

    def _watch(self, job_id: int, command: list[str], log_path: Path, run: Path) -> int | None:
        """Run the child to its end, recording its progress; None when it was ended (cancel, stop)."""
        with open(log_path, "ab") as output:
            child = subprocess.Popen(command, stdout=output, stderr=subprocess.STDOUT, cwd=REPO_ROOT,
                                     preexec_fn=_child_setup)
        with self._lock:
            self._children[job_id] = child
        try:
            while child.poll() is None:
                if self._stop.wait(POLL_S):
                    break
                if not self._record_progress(job_id, run):
                    break
            else:
                self._record_progress(job_id, run)
                return child.returncode
            child.terminate()
            child.wait()
            return None
        except BaseException:  # the job's record is gone (its project deleted) or unreadable: no training on
            child.terminate()
            child.wait()
            raise
        finally:
            with self._lock:
                self._children.pop(job_id, None)

    def _record_progress(self, job_id: int, run: Path) -> bool:
        """Copy the run's history into the job; False once the job is no longer active (cancelled)."""
        history_path = run / "history.json"
        try:
            history = json.loads(history_path.read_text()) if history_path.exists() else None
        except (OSError, ValueError):  # written between two reads: the next poll gets it
            history = None
        job = self.jobs.progress(job_id, history) if history is not None else self.jobs.get(job_id)
        return job.status.active and job_id not in self._lost

    def _register(self, job: TrainJob, folder: Path, base: Path) -> None:
        """Export, measure and register the run's best model (not activated), and finish the job."""
        if not self.jobs.get(job.id).status.active:
            return  # cancelled as the run ended
        self.registry.models_dir.mkdir(parents=True, exist_ok=True)
        exported = folder / "model.pt"
        command = [sys.executable, "-m", "app.train_report", str(folder / "run"), str(base), str(folder / "data"),
                   str(exported)]
        returncode = self._watch(job.id, command, folder / "train.log", folder / "run")
        if returncode is None:
            return
        if returncode != 0:
            raise RuntimeError(f"measuring the trained model failed: {self._log_tail(folder / 'train.log')}")
        report = json.loads((folder / "run" / "report.json").read_text())
        destination = self.registry.models_dir / f"{report['model_version']}.pt"
        exported.replace(destination)
        self.registry.register(destination, report["model_version"], ModelSource.trained,
                               parent_version=job.params.base_model_version, snapshot=job.snapshot,
                               metrics=report["metrics"], created_by=job.created_by)
        self.jobs.finish(job.id, JobStatus.done, model_version=report["model_version"])

    @staticmethod
    def _log_tail(path: Path) -> str:
        text = path.read_text(errors="replace") if path.exists() else ""
        return text[-LOG_TAIL_CHARS:].strip()
