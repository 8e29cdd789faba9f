"""Torch threads under contention: an uncached predict on a real server at each thread count, with the
machine to itself and beside a busy neighbour process.

    .venv/bin/python bench/threads.py [--configs default,1,2] [--neighbours spin,torch] [--rounds 5] [--images 6]

Starts one `rowdetr serve` per configuration (`default`: no --threads, as a user starts it; a number:
`--threads N`), all at once, each with its own SQLite data folder. The neighbours are processes other
people run on a shared machine: `spin` keeps one core busy with a Python loop, `torch` multiplies
matrices on torch's default thread count (someone training a model). Each is started once and paused
(SIGSTOP) between its turns, so the conditions alternate within seconds: every round measures every
neighbour state in turn (rotated from round to round), and within a state every server in turn, each
predicting `--images` new images back to back. The ratios compare servers measured side by side.

Noise is shown three ways: the range of the per-round medians, the hypervisor's steal (the share of
this VM's CPU time given to other guests meanwhile) and the load average before and after (other
people's work on the machine is a neighbour too, in every state). Two configurations with the same
thread count (e.g. `default` and `1` on a 2-core machine) measure the noise as well.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # the test suite's live server

from live_server import LiveServer  # noqa: E402
from loadgen import Connection, run, timed  # noqa: E402
from report import add_docs_arguments, aligned, markdown_table, write_section  # noqa: E402
from timing import StolenTime, percent  # noqa: E402

from rowdetr.data.synthetic import generate  # noqa: E402
from rowdetr.inference import encode_image  # noqa: E402

ALONE = "none"
NEIGHBOUR_CODE = {
    "spin": "print('ready', flush=True)\nwhile True:\n    pass\n",
    "torch": ("import torch\na = torch.randn(256, 256)\na @ a\nprint('ready', flush=True)\n"
              "while True:\n    a @ a\n"),
}
SETTLE_S = 0.3  # after resuming or pausing a neighbour, before timing: let the scheduler see the change
DOCS_HEADING = "Torch threads beside busy processes: `bench/threads.py`"  # its section of docs/benchmarks.md
TABLE_HEADER = ("server", "neighbour", "n", "p50 ms", "p90 ms", "round p50s", "x alone", "x 1 thread")
TABLE_WIDTHS = ("<16", "<9", ">4", ">8", ">8", ">15", ">8", ">10")


@dataclass
class Config:
    name: str  # "default" or the --threads value
    live: LiveServer
    threads_in_use: int = 0  # as /api/health reports it
    projects: dict[tuple[int, str], list[int]] = field(default_factory=dict)  # (round, state) -> new image ids


class Neighbour:
    """A busy process, started once and paused except while a measurement wants it running."""

    def __init__(self, kind: str):
        env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}  # torch's own default
        self.process = subprocess.Popen([sys.executable, "-c", NEIGHBOUR_CODE[kind]], stdout=subprocess.PIPE,
                                        env=env, text=True)
        if self.process.stdout.readline().strip() != "ready":
            raise RuntimeError(f"neighbour {kind!r} did not start")
        self.pause()

    def pause(self) -> None:
        self.process.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        self.process.send_signal(signal.SIGCONT)

    def close(self) -> None:
        self.process.kill()  # SIGKILL also ends a stopped process
        self.process.wait()


def synthetic_jpeg(seed: int) -> bytes:
    return encode_image(generate("mixed", seed, (640, 384)).image, ".jpg")


def upload(live: LiveServer, name: str, images: list[bytes]) -> list[int]:
    """A new project of `images`: new image ids, so none of their predictions is cached yet."""
    with live.client() as admin:
        pid = admin.post("/api/projects", json={"name": name}).json()["id"]
        files = [("files", (f"{i:04d}.jpg", data, "image/jpeg")) for i, data in enumerate(images)]
        return [image["id"] for image in admin.post(f"/api/projects/{pid}/images", files=files).json()]


async def predict_all(live: LiveServer, ids: list[int]) -> list[float]:
    """Uncached predicts back to back on one fresh keep-alive connection: milliseconds each."""
    connection = await Connection(live.port, live.admin_token).open()
    try:
        await connection.request("GET", "/api/health")  # connected before timing starts
        return [await timed(connection.request("POST", f"/api/images/{i}/predict", b"{}")) for i in ids]
    finally:
        await connection.close()


def rotated(items: list, by: int) -> list:
    by %= len(items)
    return items[by:] + items[:by]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="default,1,2", help="'default' (no --threads) and/or thread counts")
    parser.add_argument("--neighbours", default="spin,torch", help="busy neighbours to measure beside: spin, torch")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--images", type=int, default=6, help="uncached predicts per server, state and round")
    add_docs_arguments(parser)
    args = parser.parse_args()
    names = args.configs.split(",")
    neighbour_kinds = [n for n in args.neighbours.split(",") if n]
    states = [ALONE, *neighbour_kinds]

    print(f"generating {args.images} synthetic 640x384 images ...", flush=True)
    images = [synthetic_jpeg(5000 + i) for i in range(args.images)]
    load_before = os.getloadavg()[0]
    samples: dict[tuple[str, str], list[float]] = defaultdict(list)
    round_medians: dict[tuple[str, str], list[float]] = defaultdict(list)
    stolen: dict[str, list[float]] = defaultdict(list)
    with tempfile.TemporaryDirectory() as tmp:
        configs = [Config(name, LiveServer(Path(tmp) / f"data-{name}",
                                           threads=None if name == "default" else int(name))) for name in names]
        neighbours: dict[str, Neighbour] = {}
        try:
            for config in configs:
                config.live.start()
                with config.live.client() as client:
                    config.threads_in_use = client.get("/api/health").json().get("torch_threads", 0)
                for r in range(args.rounds):
                    for state in states:
                        config.projects[r, state] = upload(config.live, f"r{r}-{state}", images)
                run(predict_all(config.live, upload(config.live, "warm-up", images[:3])))
            neighbours = {kind: Neighbour(kind) for kind in neighbour_kinds}
            print(f"measuring {args.rounds} rounds x {len(states)} states x {len(configs)} servers x "
                  f"{args.images} predicts ...", flush=True)
            for r in range(args.rounds):
                for state in rotated(states, r):
                    if state != ALONE:
                        neighbours[state].resume()
                    time.sleep(SETTLE_S)
                    meter = StolenTime()
                    for config in rotated(configs, r):
                        ms = run(predict_all(config.live, config.projects[r, state]))
                        samples[config.name, state] += ms
                        round_medians[config.name, state].append(statistics.median(ms))
                    share = meter.share()
                    if share is not None:
                        stolen[state].append(share)
                    if state != ALONE:
                        neighbours[state].pause()
        finally:
            for neighbour in neighbours.values():
                neighbour.close()
            for config in configs:
                config.live.stop()

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    run_line = (f"uncached predict on a real server (demo model, SQLite, 127.0.0.1), {cores} cores; "
                f"{args.rounds} alternating rounds of {args.images} predicts per server and neighbour state")
    neighbours_line = "neighbours: none; spin = a Python loop on one core; torch = matmuls on torch's default threads"
    cells = []
    one_thread = next((c for c in configs if c.threads_in_use == 1), None)
    for config in configs:
        label = (f"default ({config.threads_in_use} thr)" if config.name == "default"
                 else f"--threads {config.name}")
        alone = statistics.median(samples[config.name, ALONE])
        for state in states:
            ms = samples[config.name, state]
            p50 = statistics.median(ms)
            p90 = statistics.quantiles(ms, n=10)[-1]
            spread = f"{min(round_medians[config.name, state]):.0f}-{max(round_medians[config.name, state]):.0f}"
            versus = (f"{p50 / statistics.median(samples[one_thread.name, state]):.2f}" if one_thread else "-")
            cells.append([label, state, str(len(ms)), f"{p50:.1f}", f"{p90:.1f}", spread, f"{p50 / alone:.2f}", versus])
    load_line = (f"load average (1 min, every process on the machine): {load_before:.2f} before, "
                 f"{os.getloadavg()[0]:.2f} after")
    steal = ", ".join(f"{state} {percent(statistics.mean(v))} (max {percent(max(v))})" for state, v in stolen.items())
    steal_line = f"stolen by the hypervisor, mean over rounds: {steal}"
    print(f"\n{run_line}")
    print(neighbours_line)
    print(aligned(TABLE_HEADER, TABLE_WIDTHS))
    for row in cells:
        print(aligned(row, TABLE_WIDTHS))
    print(load_line)
    print(steal_line)
    if args.write_docs:
        write_section(DOCS_HEADING, [markdown_table(TABLE_HEADER, cells, align="llrrrrrr")],
                      "; ".join((run_line, neighbours_line, load_line, steal_line)), args.docs)


if __name__ == "__main__":
    main()
