"""The server's model thread against the library way: predicts on one dedicated thread, or on
Starlette's thread pool (what a FastAPI route gets from `run_in_threadpool`) behind a lock.

    .venv/bin/python bench/model_thread.py [--images 24] [--rounds 5] [--clients 1,4] [--threads 2]

Both run the demo predictor in this process on the same synthetic 640x384 JPEGs, each predict a
new image (nothing cached). `clients` coroutines on one event loop send their predicts back to back,
as labelers opening images do. Within each round the two ways take turns, one client count at a
time, so the ratio compares them at the same moment on the same machine; the table shows the median
of every predict and the ratio of the pool's to the dedicated thread's.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import queue
import statistics
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Awaitable, Callable
from concurrent.futures import Future
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from report import add_docs_arguments, aligned, markdown_table, write_section  # noqa: E402
from timing import StolenTime, percent  # noqa: E402

from rowdetr.data.synthetic import generate  # noqa: E402
from rowdetr.inference import Predictor, encode_image  # noqa: E402

DOCS_HEADING = "The model thread: `bench/model_thread.py`"
HEADER = ("clients", "way", "predicts", "p50 ms", "p95 ms", "pool / thread")
WIDTHS = (">7", "<26", ">8", ">8", ">8", ">13")
Predict = Callable[[bytes], Awaitable[float]]


class DedicatedThread:
    """One thread that runs every predict, fed by a queue (what app.model_service does)."""

    def __init__(self, predictor: Predictor):
        self.predictor = predictor
        self.tasks: queue.SimpleQueue[tuple[bytes, Future] | None] = queue.SimpleQueue()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while (task := self.tasks.get()) is not None:
            image, future = task
            future.set_result(timed_predict(self.predictor, image))

    async def predict(self, image: bytes) -> float:
        future: Future = Future()
        self.tasks.put((image, future))
        return await asyncio.wrap_future(future)

    def stop(self) -> None:
        self.tasks.put(None)
        self.thread.join()


class LockedPool:
    """Starlette's thread pool, one predict at a time: a sync route calling the predictor under a lock."""

    def __init__(self, predictor: Predictor):
        self.predictor = predictor
        self.lock = threading.Lock()

    def _locked(self, image: bytes) -> float:
        with self.lock:
            return timed_predict(self.predictor, image)

    async def predict(self, image: bytes) -> float:
        from starlette.concurrency import run_in_threadpool

        return await run_in_threadpool(self._locked, image)


def timed_predict(predictor: Predictor, image: bytes) -> float:
    began = time.perf_counter()
    predictor.predict(image)
    return (time.perf_counter() - began) * 1000


async def client_latencies(predict: Predict, images: list[bytes], clients: int) -> list[float]:
    """Each client predicts its share of `images` back to back; the wall time of every request, in ms."""

    async def client(index: int) -> list[float]:
        latencies = []
        for image in images[index::clients]:
            began = time.perf_counter()
            await predict(image)
            latencies.append((time.perf_counter() - began) * 1000)
        return latencies

    per_client = await asyncio.gather(*(client(i) for i in range(clients)))
    return [ms for latencies in per_client for ms in latencies]


async def measure(args, images: list[list[bytes]], client_counts: list[int]) -> dict[tuple[int, str], list[float]]:
    import torch

    from rowdetr.weights import default_checkpoint

    torch.set_num_threads(args.threads)
    predictor = Predictor.from_checkpoint(default_checkpoint(), refine=True)  # as `rowdetr serve` runs it
    dedicated = DedicatedThread(predictor)
    ways: dict[str, Predict] = {"dedicated thread": dedicated.predict,
                                "thread pool + lock": LockedPool(predictor).predict}
    for predict in ways.values():  # warm-up: the first passes on a thread allocate its buffers
        await client_latencies(predict, images[0][:4], 2)
    samples: dict[tuple[int, str], list[float]] = defaultdict(list)
    try:
        for round_index in range(args.rounds):
            order = list(ways.items())[:: 1 if round_index % 2 == 0 else -1]  # who goes first alternates
            for clients in client_counts:
                for name, predict in order:
                    samples[clients, name] += await client_latencies(predict, images[round_index], clients)
            print(f"round {round_index + 1}/{args.rounds} done", flush=True)
    finally:
        dedicated.stop()
    return samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=24, help="new images per round, shared out among the clients")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--clients", default="1,4")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    add_docs_arguments(parser)
    args = parser.parse_args()
    client_counts = [int(c) for c in args.clients.split(",")]
    images = [[encode_image(generate("mixed", 7000 + 100 * r + i, (640, 384)).image, ".jpg")
               for i in range(args.images)] for r in range(args.rounds)]
    stolen = StolenTime()
    samples = asyncio.run(measure(args, images, client_counts))
    share = stolen.share()

    rows = []
    for clients in client_counts:
        thread_p50 = statistics.median(samples[clients, "dedicated thread"])
        for name in ("dedicated thread", "thread pool + lock"):
            latencies = sorted(samples[clients, name])
            p50, p95 = statistics.median(latencies), latencies[int(0.95 * (len(latencies) - 1))]
            rows.append([str(clients), name, str(len(latencies)), f"{p50:.1f}", f"{p95:.1f}",
                         f"{p50 / thread_p50:.2f}x"])
    machine = f"demo model, {args.threads} torch threads, {os.cpu_count()} cores, stolen {percent(share)}"
    print(f"\n{machine}")
    print(aligned(HEADER, WIDTHS))
    for row in rows:
        print(aligned(row, WIDTHS))
    if args.write_docs:
        write_section(DOCS_HEADING, [markdown_table(HEADER, rows, align="llrrrr")], machine, args.docs)


if __name__ == "__main__":
    main()
