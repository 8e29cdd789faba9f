"""Server benchmark: latency under concurrent clients, pre-labeling throughput, resident memory.

    .venv/bin/python bench/server.py [--clients 1,4,16] [--seconds 3] [--images 32] [--rounds 3]

Starts a real `rowdetr serve` (demo model, SQLite, 127.0.0.1) in a child process and drives it with
N clients on loopback (`bench/loadgen.py`: coroutines on one event loop, one keep-alive connection
each, so the clients take as little of the machine's cores as they can). The bare `Predictor` runs in
this process, alternating with the server's (image by image for single predicts, job by job for
pre-labeling), so each ratio compares like with like on the same machine at the same moment (a VM's
speed can drift from minute to minute):

- uncached predict: server p50 / bare predictor median, one image at a time (target ≤ 1.2×)
- pre-labeling: pre-label jobs' images/s (the job's own start and end times) / the predictor's
  batch throughput, both warmed up at that batch size (target ≥ 0.8×)
- /api/fit p99 at 16 clients (target < 5 ms); the server's resident memory (≤ 1 GB)
- uncached predict while a training job fine-tunes the model in its child process (at lower priority)
  against the same predicts before it started and after it was cancelled (target ≤ 1.5×)
- /api/health, a route that does nothing, is the floor: what loopback HTTP costs on this machine

Each phase also reports how much of the VM's CPU time its hypervisor gave to other guests meanwhile
(Linux's steal time): where a target is missed, it says whether the machine was being taken from.

Clients of /api/fit, cached predict and save are paced like people (`--fit-hz`: a drag sends a fit
every third frame; `--open-hz`: opening and saving images). Uncached predicts are sent back to back.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # the test suite's live server

from live_server import LiveServer  # noqa: E402
from loadgen import Connection, labeler_works, paced, run, run_clients, timed  # noqa: E402
from report import add_docs_arguments, aligned, markdown_table, write_section  # noqa: E402
from timing import StolenTime, percent  # noqa: E402

from annotations.schemas import MIN_THRESHOLD  # noqa: E402
from rowdetr.data.synthetic import generate  # noqa: E402
from rowdetr.inference import Predictor, encode_image  # noqa: E402

JOB_THRESHOLD = MIN_THRESHOLD  # a pre-label job predicts every candidate, whatever its own threshold
JOB_BATCH = 8  # the server's default --prelabel-batch
FIT_P99_TARGET_MS = 5.0  # /api/fit p99 at the most clients
TRAINING_SLOWDOWN_TARGET = 1.5  # uncached predict p50 while a training job runs, over its p50 without one
TRAIN_IMAGES = 12  # labeled images of the training job's project (the server needs at least 4)
DOCS_HEADING = "The labeling server: `bench/server.py`"  # its section of docs/benchmarks.md
LATENCY_HEADER = ("request", "clients", "n", "p50 ms", "p95 ms", "p99 ms", "stolen")
LATENCY_WIDTHS = ("<26", ">7", ">5", ">8", ">8", ">8", ">8")


@dataclass
class Latency:
    what: str
    clients: int
    samples: list[float]
    stolen: float | None  # the share of CPU time the hypervisor took while these were measured

    def pct(self, q: float) -> float:
        return float(np.percentile(self.samples, q))

    def cells(self) -> list[str]:
        """The latency table's row, one string per `LATENCY_HEADER` column."""
        return [self.what, str(self.clients), str(len(self.samples)), f"{self.pct(50):.2f}", f"{self.pct(95):.2f}",
                f"{self.pct(99):.2f}", percent(self.stolen)]


def synthetic_jpeg(seed: int) -> bytes:
    return encode_image(generate("mixed", seed, (640, 384)).image, ".jpg")


def rss_mb(pid: int) -> tuple[float, float]:
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        fields[key] = value
    return int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024


def load_predictor(threads: int, warmup: list[bytes]) -> Predictor:
    """The demo model in this process as `rowdetr serve` runs it by default (rows refined on the plants),
    as a user of the library would run it, warmed up both ways."""
    import torch

    from rowdetr.weights import default_checkpoint

    torch.set_num_threads(threads)
    predictor = Predictor.from_checkpoint(default_checkpoint(), refine=True)
    for image in warmup[:3]:
        predictor.predict(image)
    predictor.predict_batch(warmup[:JOB_BATCH], threshold=JOB_THRESHOLD, batch_size=JOB_BATCH)
    return predictor


def bare_single_ms(predictor: Predictor, image: bytes) -> float:
    """One image at MIN_THRESHOLD: what the server's predict computes and caches."""
    began = time.perf_counter()
    predictor.predict(image, threshold=MIN_THRESHOLD)
    return (time.perf_counter() - began) * 1000


def bare_batch_seconds(predictor: Predictor, images: list[bytes]) -> float:
    """Seconds to predict `images` in batches, at the job's threshold: what a job computes."""
    began = time.perf_counter()
    predictor.predict_batch(images, threshold=JOB_THRESHOLD, batch_size=JOB_BATCH)
    return time.perf_counter() - began


def upload(live: LiveServer, name: str, images: list[bytes]) -> tuple[int, list[int]]:
    """A new project holding `images` (new image ids, so nothing is cached for them yet)."""
    with live.client() as admin:
        pid = admin.post("/api/projects", json={"name": name}).json()["id"]
        files = [("files", (f"{i:04d}.jpg", data, "image/jpeg")) for i, data in enumerate(images)]
        return pid, [img["id"] for img in admin.post(f"/api/projects/{pid}/images", files=files).json()]


async def run_job(live: LiveServer, pid: int) -> tuple[int, float]:
    """Pre-label a project: (images done, seconds between the job's creation and its last write).

    A connection of its own: between two jobs the bare predictor runs for seconds, longer than the
    server keeps an idle keep-alive connection open (uvicorn's 5 s).
    """
    connection = await Connection(live.port, live.admin_token).open()
    try:
        job = (await connection.request("POST", f"/api/projects/{pid}/prelabel", b"{}")).json()
        while job["status"] in ("queued", "running"):
            await asyncio.sleep(0.1)  # a progress bar's polling, not a load of its own
            job = (await connection.request("GET", f"/api/jobs/{job['id']}")).json()
    finally:
        await connection.close()
    if job["status"] != "done" or job["errors"]:
        raise RuntimeError(f"pre-label job ended {job['status']} with {job['errors']} errors: {job}")
    elapsed = datetime.fromisoformat(job["updated_at"]) - datetime.fromisoformat(job["created_at"])
    return job["done"], elapsed.total_seconds()


def label_for_training(live: LiveServer, pid: int, ids: list[int]) -> None:
    """Submit a few straight rows on each image: enough for the server to train on (their accuracy is no concern)."""
    rows = [{"points": [[80.0 + 120 * j, 380.0], [160.0 + 40 * j, 120.0]]} for j in range(4)]
    with live.client() as admin:
        for iid in ids:
            version = admin.get(f"/api/images/{iid}/annotation").json()["version"]
            admin.put(f"/api/images/{iid}/annotation",
                      json={"base_version": version, "rows": rows, "status": "submitted"}).raise_for_status()


async def predicts_ms(connection: Connection, ids: list[int]) -> list[float]:
    return [await timed(connection.request("POST", f"/api/images/{iid}/predict", b"{}")) for iid in ids]


async def predict_while_training(live: LiveServer, train_pid: int, before: list[int], during: list[int],
                                 after: list[int], budget_minutes: float) -> tuple[list[float], list[float]]:
    """Uncached predicts without a training job (before it starts and after it is cancelled) and while
    its first epoch is done and it goes on: (without ms, with ms)."""
    connection = await Connection(live.port, live.admin_token).open()
    try:
        without = await predicts_ms(connection, before)
        body = json.dumps({"max_minutes": budget_minutes, "epochs": 1000, "val_fraction": 0.25}).encode()
        job = (await connection.request("POST", f"/api/projects/{train_pid}/train", body)).json()
        while job["status"] == "queued":  # running from its first finished epoch on: the child is training
            await asyncio.sleep(0.5)
            job = (await connection.request("GET", f"/api/train-jobs/{job['id']}")).json()
        if job["status"] != "running":
            raise RuntimeError(f"the training job ended {job['status']} before predicts were measured: {job}")
        with_training = await predicts_ms(connection, during)
        job = (await connection.request("GET", f"/api/train-jobs/{job['id']}")).json()
        if job["status"] != "running":
            raise RuntimeError(f"the training job ended {job['status']} while predicts were measured")
        await connection.request("POST", f"/api/train-jobs/{job['id']}/cancel", b"{}")
        while job["status"] == "running":
            await asyncio.sleep(0.5)
            job = (await connection.request("GET", f"/api/train-jobs/{job['id']}")).json()
        without += await predicts_ms(connection, after)
    finally:
        await connection.close()
    return without, with_training


async def latency_rounds(live: LiveServer, args, client_counts: list[int], projects) -> list[Latency]:
    """/api/health, /api/fit, uncached and cached predict and saves at each client count."""
    results: list[Latency] = []
    for (_, ids), clients in zip(projects, client_counts, strict=True):
        results += await one_client_count(live, args, clients, ids)
    return results


async def one_client_count(live: LiveServer, args, clients: int, ids: list[int]) -> list[Latency]:
    slow_per_client = max(1, round(args.seconds * args.open_hz))  # cached predicts, paced as opening images

    async def uncached(c: Connection, index: int) -> list[float]:
        return [await timed(c.request("POST", f"/api/images/{i}/predict", b"{}")) for i in ids[index::clients]]

    async def cached(c: Connection, index: int) -> list[float]:
        return await paced(slow_per_client, 1000 / args.open_hz,
                           lambda k: c.request("POST", f"/api/images/{ids[k % len(ids)]}/predict", b"{}"))

    health, fit, save = labeler_works(args, ids)
    works = (health, fit, ("predict uncached", uncached), (f"predict cached @{args.open_hz:g} Hz", cached), save)
    results = []
    for what, work in works:
        stolen = StolenTime()
        samples = await run_clients(live.port, live.admin_token, clients, work)
        results.append(Latency(what, clients, samples, stolen.share()))
    return results


async def uncached_versus_bare(live: LiveServer, predictor: Predictor, rounds: list[list[int]],
                               images: list[bytes]) -> tuple[list[float], list[float]]:
    """Image by image, the bare predictor and then the server on the same image (a new id each round).

    Pairing each server predict with a bare one a moment before it leaves the VM's drift out of the
    ratio, which alternating whole rounds of images does not: the speed drifts within a round too.
    """
    server_ms, bare_ms = [], []
    connection = await Connection(live.port, live.admin_token).open()
    try:
        for ids in rounds:
            for image, iid in zip(images, ids, strict=True):
                bare_ms.append(bare_single_ms(predictor, image))
                server_ms.append(await timed(connection.request("POST", f"/api/images/{iid}/predict", b"{}")))
    finally:
        await connection.close()
    return server_ms, bare_ms


async def jobs_versus_bare(live: LiveServer, predictor: Predictor, projects: list[int],
                           images: list[bytes]) -> tuple[float, float]:
    """Alternate rounds: the bare predictor's batches, then a pre-label job on the same images.

    The first job is a warm-up (the server's first batch-size forward pass allocates its buffers), as
    `load_predictor` is for the bare predictor. Returns (job images/s, bare images/s) over the rest.
    """
    job_images = job_seconds = bare_images = bare_seconds = 0.0
    await run_job(live, projects[0])
    for pid in projects[1:]:
        bare_seconds += bare_batch_seconds(predictor, images)
        bare_images += len(images)
        done, seconds = await run_job(live, pid)
        job_images += done
        job_seconds += seconds
    return job_images / job_seconds, bare_images / bare_seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", default="1,4,16")
    parser.add_argument("--seconds", type=float, default=3.0,
                        help="how long each paced client sends (16 clients x 3 s x 20 Hz = 960 fits: a steady p99)")
    parser.add_argument("--images", type=int, default=32, help="images per uncached-predict round")
    parser.add_argument("--job-images", type=int, default=96, help="images in each pre-label job's project")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of uncached predicts and of pre-label jobs")
    parser.add_argument("--threads", type=int, default=2, help="torch threads, server and bare predictor alike")
    parser.add_argument("--train-minutes", type=float, default=3.0,
                        help="the training job's budget (it is cancelled once its predicts are measured)")
    parser.add_argument("--fit-hz", type=float, default=20.0,
                        help="/api/fit requests per second per client (a drag, throttled to every 3rd frame)")
    parser.add_argument("--open-hz", type=float, default=2.0,
                        help="cached predicts and saves per second per client (much busier than a labeler)")
    add_docs_arguments(parser)
    args = parser.parse_args()
    client_counts = [int(c) for c in args.clients.split(",")]

    print(f"generating {len(client_counts) * args.images + args.job_images} synthetic 640x384 images ...", flush=True)
    latency_images = [[synthetic_jpeg(1000 * r + i) for i in range(args.images)] for r in range(len(client_counts))]
    ratio_images = latency_images[0]
    job_images = [synthetic_jpeg(90_000 + i) for i in range(args.job_images)]
    predictor = load_predictor(args.threads, job_images)

    with tempfile.TemporaryDirectory() as tmp:
        live = LiveServer(Path(tmp) / "data", threads=args.threads).start()
        try:
            with live.client() as admin:
                model_version = admin.get("/api/health").json()["model_version"]
            if model_version != predictor.model_version:  # the ratios would compare different work
                raise SystemExit(f"the server runs {model_version}, the bare predictor {predictor.model_version}")
            latency_projects = [upload(live, f"latency-{r}", images) for r, images in enumerate(latency_images)]
            ratio_rounds = [upload(live, f"uncached-{r}", ratio_images)[1] for r in range(args.rounds)]
            job_projects = [upload(live, f"job-{r}", job_images)[0] for r in range(args.rounds + 1)]
            train_pid, train_ids = upload(live, "training", job_images[:TRAIN_IMAGES])
            label_for_training(live, train_pid, train_ids)
            training_rounds = [upload(live, f"training-{when}", ratio_images)[1] for when in ("before", "during",
                                                                                              "after")]
            print("measuring ...", flush=True)
            results = run(latency_rounds(live, args, client_counts, latency_projects))
            meter = StolenTime()
            server_ms, bare_ms = run(uncached_versus_bare(live, predictor, ratio_rounds, ratio_images))
            stolen_uncached, meter = meter.share(), StolenTime()
            prelabel_rate, batch_rate = run(jobs_versus_bare(live, predictor, job_projects, job_images))
            stolen_jobs, meter = meter.share(), StolenTime()
            idle_ms, training_ms = run(predict_while_training(live, train_pid, *training_rounds, args.train_minutes))
            stolen_training = meter.share()
            rss, peak = rss_mb(live.pid)
        finally:
            live.stop()

    server = f"{model_version}, SQLite, 127.0.0.1, {args.threads} torch threads"
    print(f"\nserver: {server}; {os.cpu_count()} cores")
    print("(stolen: the share of this VM's CPU time its hypervisor gave to other guests meanwhile)")
    print(aligned(LATENCY_HEADER, LATENCY_WIDTHS))
    for r in results:
        print(aligned(r.cells(), LATENCY_WIDTHS))
    fit_16 = next(r for r in results if r.what.startswith("/api/fit") and r.clients == max(client_counts))
    health_16 = next(r for r in results if r.what.startswith("/api/health") and r.clients == max(client_counts))
    uncached, single_ms = statistics.median(server_ms), statistics.median(bare_ms)
    print(f"\n{args.rounds} rounds of {args.images} images, server and bare predictor alternating image by image:")
    print(f"  server uncached predict {uncached:.1f} ms p50, bare predictor {single_ms:.1f} ms median "
          f"(stolen {percent(stolen_uncached)})")
    print(f"{args.rounds} alternating rounds of {args.job_images} images (after a warm-up job):")
    print(f"  pre-label jobs {prelabel_rate:.1f} images/s, bare predictor in batches of {JOB_BATCH} "
          f"{batch_rate:.1f} images/s (stolen {percent(stolen_jobs)})")
    idle_p50, training_p50 = statistics.median(idle_ms), statistics.median(training_ms)
    print(f"uncached predict while a training job runs {training_p50:.1f} ms p50, without one {idle_p50:.1f} ms "
          f"(before it and after it, {len(idle_ms)} images; stolen {percent(stolen_training)})")
    print(f"server memory: {rss:.0f} MB resident now, {peak:.0f} MB peak")
    print("\ntarget                                         measured    ok")
    checks = [
        (f"/api/fit p99 at {fit_16.clients} clients < {FIT_P99_TARGET_MS:g} ms", f"{fit_16.pct(99):.2f} ms",
         fit_16.pct(99) < FIT_P99_TARGET_MS),
        ("uncached predict p50 <= 1.2x bare predictor", f"{uncached / single_ms:.2f}x", uncached / single_ms <= 1.2),
        ("pre-labeling >= 0.8x predictor batch rate", f"{prelabel_rate / batch_rate:.2f}x",
         prelabel_rate / batch_rate >= 0.8),
        ("server peak memory <= 1 GB", f"{peak:.0f} MB", peak <= 1024),
        (f"predict while training <= {TRAINING_SLOWDOWN_TARGET:g}x without", f"{training_p50 / idle_p50:.2f}x",
         training_p50 / idle_p50 <= TRAINING_SLOWDOWN_TARGET),
    ]
    for name, value, ok in checks:
        print(f"{name:<46} {value:>9}    {'yes' if ok else 'NO'}")
    if fit_16.pct(99) >= FIT_P99_TARGET_MS and health_16.pct(99) >= FIT_P99_TARGET_MS:
        print(f"  (/api/health, which does nothing, had p99 {health_16.pct(99):.2f} ms in the same round: this "
              f"machine's loopback floor then; {percent(health_16.stolen)} of its CPU time was stolen)")
    if args.write_docs:
        latency = markdown_table(LATENCY_HEADER, [r.cells() for r in results], align="lrrrrrr")
        targets = markdown_table(("target", "measured", "met"),
                                 [(name, value, "yes" if ok else "NO") for name, value, ok in checks], align="lrl")
        write_section(DOCS_HEADING, [latency, targets],
                      f"{server}, clients of bench/loadgen.py on the same machine (stolen: the hypervisor's share "
                      f"of its CPU time meanwhile)", args.docs)


if __name__ == "__main__":
    main()
