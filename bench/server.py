"""Server benchmark: latency under concurrent clients, pre-labeling throughput, resident memory.

    .venv/bin/python bench/server.py [--clients 1,4,16] [--requests 200] [--images 32]

Starts a real `rowdetr serve` (demo model, SQLite, 127.0.0.1) in a child process and drives it with
N client threads on loopback, each with its own keep-alive connection. In the same run it measures
the bare `Predictor` in this process (one image at a time and in batches), so the ratios compare
like with like on the same machine at the same moment:

- uncached predict: server p50 / bare predictor median (target ≤ 1.2×)
- pre-labeling: a project's pre-label job in images/s / the predictor's batch throughput (≥ 0.8×)
- /api/fit p99 at 16 clients (target < 5 ms); the server's resident memory (≤ 1 GB)
- /api/health, a route that does nothing, is the floor: what loopback HTTP costs on this machine

Clients of /api/fit, cached predict and save are paced like people (`--fit-hz`: a drag sends a fit
every third frame; `--open-hz`: opening and saving images), with latency counted from each
request's scheduled time. Uncached predicts are sent back to back (one client = the bare model).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from annotations.schemas import MIN_THRESHOLD  # noqa: E402
from app.server_process import LiveServer  # noqa: E402
from rowdetr.data.synthetic import generate  # noqa: E402
from rowdetr.inference import encode_image  # noqa: E402


@dataclass
class Latency:
    what: str
    clients: int
    samples: list[float]

    def pct(self, q: float) -> float:
        return float(np.percentile(self.samples, q))


def synthetic_jpeg(seed: int) -> bytes:
    return encode_image(generate("mixed", seed, (640, 384)).image, ".jpg")


def run_clients(live: LiveServer, clients: int, work) -> list[float]:
    """Run `work(client, index) -> list[ms]` in `clients` threads at once; all latencies."""
    results: list[list[float]] = [[] for _ in range(clients)]
    barrier = threading.Barrier(clients)

    def one(index: int) -> None:
        with live.client() as client:
            client.get("/api/health")  # open the connection before timing
            barrier.wait()
            results[index] = work(client, index)

    threads = [threading.Thread(target=one, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return [ms for r in results for ms in r]


def timed(call) -> float:
    began = time.perf_counter()
    response = call()
    elapsed = (time.perf_counter() - began) * 1000
    if response.status_code >= 400:
        raise RuntimeError(f"{response.request.method} {response.request.url}: {response.status_code} {response.text}")
    return elapsed


def paced(count: int, interval_ms: float, call) -> list[float]:
    """`call(k)` every `interval_ms`, as a labeler's browser would; latency counted from the scheduled
    send time, so a server that falls behind pays for the queue it built (no coordinated omission)."""
    start = time.perf_counter() + interval_ms / 1000 * np.random.default_rng().random()  # clients out of step
    latencies = []
    for k in range(count):
        scheduled = start + k * interval_ms / 1000
        delay = scheduled - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        response = call(k)
        if response.status_code >= 400:
            raise RuntimeError(f"{response.request.url}: {response.status_code} {response.text}")
        latencies.append((time.perf_counter() - scheduled) * 1000)
    return latencies


def rss_mb(pid: int) -> tuple[float, float]:
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        fields[key] = value
    return int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024


JOB_THRESHOLD = 0.5  # the pre-label job's default threshold


def bare_predictor(images: list[bytes], threads: int) -> tuple[float, float]:
    """(median ms of one-image predict, batch images/s) for the demo model in this process.

    One image at MIN_THRESHOLD (what the server's predict computes and caches), batches of 8 at the
    pre-label job's threshold (what a job computes).
    """
    import torch

    from rowdetr.inference import Predictor
    from rowdetr.weights import default_checkpoint

    torch.set_num_threads(threads)
    predictor = Predictor.from_checkpoint(default_checkpoint())
    for image in images[:3]:
        predictor.predict(image)
    single = []
    for image in images:
        began = time.perf_counter()
        predictor.predict(image, threshold=MIN_THRESHOLD)
        single.append((time.perf_counter() - began) * 1000)
    began = time.perf_counter()
    predictor.predict_batch(images, threshold=JOB_THRESHOLD, batch_size=8)  # what a pre-label job asks for
    throughput = len(images) / (time.perf_counter() - began)
    return statistics.median(single), throughput


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", default="1,4,16")
    parser.add_argument("--requests", type=int, default=200, help="requests per client count (fit, save, cached)")
    parser.add_argument("--images", type=int, default=32, help="images per uncached-predict round")
    parser.add_argument("--job-images", type=int, default=96, help="images in the pre-label job's project")
    parser.add_argument("--threads", type=int, default=2, help="torch threads, server and bare predictor alike")
    parser.add_argument("--fit-hz", type=float, default=20.0,
                        help="/api/fit requests per second per client (a drag, throttled to every 3rd frame)")
    parser.add_argument("--open-hz", type=float, default=2.0,
                        help="cached predicts and saves per second per client (much busier than a labeler)")
    args = parser.parse_args()
    client_counts = [int(c) for c in args.clients.split(",")]

    counts = [args.images] * len(client_counts) + [args.job_images]  # one project per round, the last for the job
    print(f"generating {sum(counts)} synthetic 640x384 images ...", flush=True)
    rounds = [[synthetic_jpeg(1000 * r + i) for i in range(count)] for r, count in enumerate(counts)]

    with tempfile.TemporaryDirectory() as tmp:
        live = LiveServer(Path(tmp) / "data", threads=args.threads).start()
        try:
            with live.client() as admin:
                model_version = admin.get("/api/health").json()["model_version"]
                projects = []
                for r, images in enumerate(rounds):
                    pid = admin.post("/api/projects", json={"name": f"bench-{r}"}).json()["id"]
                    files = [("files", (f"{i:04d}.jpg", data, "image/jpeg")) for i, data in enumerate(images)]
                    ids = [img["id"] for img in admin.post(f"/api/projects/{pid}/images", files=files).json()]
                    projects.append((pid, ids))
            fit_body = {"points": [[100.0 + 3 * i, 380.0 - 19 * i] for i in range(20)], "width": 640, "height": 384}
            results: list[Latency] = []
            for round_index, clients in enumerate(client_counts):
                per_client = max(1, args.requests // clients)
                slow_per_client = max(1, per_client // 4)  # cached predicts and saves: fewer, paced slower
                _, ids = projects[round_index]

                def health(client, index, n=per_client):
                    return paced(n, 1000 / args.fit_hz, lambda k: client.get("/api/health"))

                results.append(Latency(f"/api/health @{args.fit_hz:g} Hz", clients,
                                       run_clients(live, clients, health)))

                def fit(client, index, n=per_client):
                    return paced(n, 1000 / args.fit_hz, lambda k: client.post("/api/fit", json=fit_body))

                results.append(Latency(f"/api/fit @{args.fit_hz:g} Hz", clients, run_clients(live, clients, fit)))

                def uncached(client, index, ids=ids, clients=clients):
                    mine = ids[index::clients]
                    return [timed(lambda i=i: client.post(f"/api/images/{i}/predict", json={})) for i in mine]

                results.append(Latency("predict uncached", clients, run_clients(live, clients, uncached)))

                def cached(client, index, ids=ids, n=slow_per_client):
                    return paced(n, 1000 / args.open_hz,
                                 lambda k: client.post(f"/api/images/{ids[k % len(ids)]}/predict", json={}))

                results.append(Latency(f"predict cached @{args.open_hz:g} Hz", clients,
                                       run_clients(live, clients, cached)))

                def save(client, index, ids=ids, n=slow_per_client):
                    iid = ids[index]  # one image per client: saves never conflict, each is a new revision
                    version = client.get(f"/api/images/{iid}/annotation").json()["version"]

                    def put(k: int):
                        rows = [{"points": [[50.0 + 40 * j + k, 380.0], [60.0 + 40 * j, 190.0], [70.0 + 40 * j, 5.0]]}
                                for j in range(12)]
                        return client.put(f"/api/images/{iid}/annotation", json={"base_version": version + k,
                                                                                 "rows": rows})

                    return paced(n, 1000 / args.open_hz, put)

                results.append(Latency(f"save 12 rows @{args.open_hz:g} Hz", clients, run_clients(live, clients, save)))

            pid, ids = projects[-1]
            with live.client() as admin:
                began = time.perf_counter()
                job = admin.post(f"/api/projects/{pid}/prelabel", json={}).json()
                while (job := admin.get(f"/api/jobs/{job['id']}").json())["status"] in ("queued", "running"):
                    time.sleep(0.1)  # a progress bar's polling, not a load of its own
                prelabel_rate = job["done"] / (time.perf_counter() - began)
            rss, peak = rss_mb(live.pid)
        finally:
            live.stop()

    single_ms, batch_rate = bare_predictor(rounds[-1], args.threads)

    print(f"\nserver: {model_version}, SQLite, 127.0.0.1, {args.threads} torch threads; this 2-core CPU")
    print(f"{'request':<26} {'clients':>7} {'n':>5} {'p50 ms':>8} {'p95 ms':>8} {'p99 ms':>8}")
    for r in results:
        print(f"{r.what:<26} {r.clients:>7} {len(r.samples):>5} {r.pct(50):8.2f} {r.pct(95):8.2f} {r.pct(99):8.2f}")
    uncached_1 = next(r for r in results if r.what == "predict uncached" and r.clients == 1)
    fit_16 = next(r for r in results if r.what.startswith("/api/fit") and r.clients == max(client_counts))
    print(f"\nbare predictor: {single_ms:.1f} ms per image, batch of 8: {batch_rate:.1f} images/s")
    print(f"pre-label job:  {prelabel_rate:.1f} images/s ({job['done']} images)")
    print(f"server memory:  {rss:.0f} MB resident now, {peak:.0f} MB peak")
    print("\ntarget                                         measured    ok")
    checks = [
        (f"/api/fit p99 at {fit_16.clients} clients < 5 ms", f"{fit_16.pct(99):.2f} ms", fit_16.pct(99) < 5),
        ("uncached predict p50 <= 1.2x bare predictor", f"{uncached_1.pct(50) / single_ms:.2f}x",
         uncached_1.pct(50) / single_ms <= 1.2),
        ("pre-labeling >= 0.8x predictor batch rate", f"{prelabel_rate / batch_rate:.2f}x",
         prelabel_rate / batch_rate >= 0.8),
        ("server peak memory <= 1 GB", f"{peak:.0f} MB", peak <= 1024),
    ]
    for name, value, ok in checks:
        print(f"{name:<46} {value:>9}    {'yes' if ok else 'NO'}")


if __name__ == "__main__":
    main()
