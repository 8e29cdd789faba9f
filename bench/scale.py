"""Scale-out benchmark: the Ray pipeline against the bare predictor, its memory, and 1 against 2 server processes.

    .venv/bin/python bench/scale.py [--images 2000] [--rate-images 1000] [--rounds 3] [--clients 32] [--seconds 3]

Three measurements, each ratio taken within this run so that a drifting VM reaches both sides alike:

- throughput: `rowdetr predict --ray`'s pipeline (`predict_on_ray`, a local Ray started here) over
  `--rate-images` synthetic JPEGs with 1 and with 2 actors of 1 torch thread, against the bare `Predictor`'s
  `predict_batch` at 1 thread in this process on the same files (decode included, as `rowdetr predict` does).
  They take turns round by round, and the bare predictor runs (on half the images) before, between and after
  the others: each run's ratio is over the mean of the bare rates just before and just after it, and the table
  gives the median of those ratios over the rounds, so that a machine whose speed drifts within a round reaches a
  run and its reference alike. A pipeline's rate is taken over its middle half of images, watching
  its `predicted.tsv` grow: its actors' start-up (and the images decoded meanwhile) before it, the last
  blocks (predicted with no decode beside them) after it. The end-to-end rate, start-up included, is
  printed beside it. With 1 actor the pipeline decodes in tasks beside it, on the core it leaves free, so it
  can beat the bare predictor, which decodes in its own thread; 2 actors take both cores and decode their
  own images (`--ray-decode auto`), and a third pipeline of 2 actors with decode tasks beside them shows
  what that saves.
  Targets: 1 actor ≥ 0.9 × the bare rate, 2 actors ≥ 0.9 × 2 × the bare rate (0.9× per core). Two bare
  predictors in two processes at once, nothing else running, show what the machine's cores give two actors
  at best.
- memory: one pipeline of `--images` images with 2 actors, the resident memory of this process (the driver,
  which writes the files) and of Ray's worker processes (`ray::...`) sampled meanwhile; growth is the median
  over the last quarter of the time images were written over the median over its first quarter (target
  ≤ 10 %).
- API latency: two `rowdetr serve` processes on one PostgreSQL database and data folder (as N processes
  behind a proxy run), `--clients` clients of bench/loadgen.py, all on the first process or split evenly
  between both, the two set-ups alternating route by route: /api/health (the loopback floor), /api/fit
  and saves of 12 rows, paced like people as in bench/server.py.

PostgreSQL must be up (`bash scripts/services.sh`); the database is a throw-away one made and dropped here
through `--postgres` (a role that may CREATE DATABASE; by default the tests' ROWDETR_TEST_POSTGRES).
"""

from __future__ import annotations

import argparse
import itertools
import os
import secrets
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # the test suite's live server

from live_server import LiveServer  # noqa: E402
from loadgen import Connection, Work, labeler_works, run  # noqa: E402
from report import add_docs_arguments, aligned, markdown_table, write_section  # noqa: E402
from timing import StolenTime, percent  # noqa: E402

POSTGRES_ADMIN_URL = os.environ.get("ROWDETR_TEST_POSTGRES",
                                    "postgresql+psycopg://rowdetr:rowdetr@127.0.0.1:5432/postgres")
DOCS_HEADING = "Scale-out: `bench/scale.py`"  # its section of docs/benchmarks.md
THRESHOLD = 0.5  # `rowdetr predict`'s default, the pipeline's and the bare predictor's alike
PER_CORE_TARGET = 0.9  # pipeline images/s per actor over the bare predictor's images/s at the same threads
RATE_SPAN = (0.25, 0.75)  # the shares of a pipeline's images between which its rate is taken
MEMORY_GROWTH_TARGET = 0.10  # last quarter's resident memory over the first quarter's, minus 1
FIT_P99_TARGET_MS = 5.0  # bench/server.py's /api/fit target, here at the most clients on 2 processes
LATENCY_HEADER = ("request", "processes", "clients", "n", "p50 ms", "p95 ms", "p99 ms", "stolen")
LATENCY_WIDTHS = ("<22", ">9", ">7", ">6", ">8", ">8", ">8", ">8")


@dataclass(frozen=True)
class Sample:
    """One look at a running pipeline: seconds since it started, images written, resident MB."""

    seconds: float
    done: int
    driver_mb: float
    workers_mb: float

    @property
    def total_mb(self) -> float:
        return self.driver_mb + self.workers_mb


def middle_rate(samples: Sequence[Sample], span: tuple[float, float] = RATE_SPAN) -> float:
    """Images per second between the first samples that saw `span[0]` and `span[1]` of the images written.

    Ray Data hands back whole blocks, so the count grows in steps and each end of the span is the moment a
    block came back: the count there is exact. Its actors' start-up comes before the span, and so does the
    backlog of images the decode tasks prepared meanwhile, as long as the run is long enough; the last
    blocks, predicted after every decode has finished, come after it.
    """
    total = samples[-1].done
    low = next(s for s in samples if s.done >= span[0] * total)
    high = next(s for s in samples if s.done >= span[1] * total)
    if high.seconds <= low.seconds or high.done <= low.done:
        raise ValueError(f"the pipeline wrote its {total} images in too few blocks to time: use more images")
    return (high.done - low.done) / (high.seconds - low.seconds)


def quarter_growth(samples: Sequence[Sample], mb: Callable[[Sample], float]) -> float:
    """How much `mb` grew from the first quarter of the writing time to the last: median over median, minus 1.

    The writing time runs from the first images written to the end; before it the actors are still loading
    their models.
    """
    writing = [s for s in samples if s.done > 0]
    if not writing:
        raise ValueError("no samples while images were written")
    began, ended = writing[0].seconds, writing[-1].seconds
    quarter = (ended - began) / 4
    first = [mb(s) for s in writing if s.seconds <= began + quarter]
    last = [mb(s) for s in writing if s.seconds >= ended - quarter]
    return statistics.median(last) / statistics.median(first) - 1


def write_images(folder: Path, count: int, distinct: int) -> list[Path]:
    """`count` synthetic 640x384 JPEGs, `distinct` different ones repeated (a pipeline's work does not depend
    on which field it sees, and drawing 2,000 would take longer than predicting them)."""
    from rowdetr.data.synthetic import generate
    from rowdetr.inference import encode_image

    folder.mkdir(parents=True, exist_ok=True)
    images = [encode_image(generate("mixed", seed, (640, 384)).image, ".jpg") for seed in range(min(count, distinct))]
    paths = [folder / f"{i:05d}.jpg" for i in range(count)]
    for i, path in enumerate(paths):
        path.write_bytes(images[i % len(images)])
    return paths


def linked(paths: list[Path], folder: Path) -> list[Path]:
    """A folder of links to `paths`: a pipeline over some of the images without writing them again."""
    folder.mkdir(parents=True)
    links = [folder / path.name for path in paths]
    for link, path in zip(links, paths, strict=True):
        link.symlink_to(path)
    return links


def ray_worker_processes():
    """Ray's worker processes under this driver: their titles start with "ray::" (an actor, a task, idle)."""
    import psutil

    workers = []
    for child in psutil.Process().children(recursive=True):
        try:
            if child.cmdline()[:1] and child.cmdline()[0].startswith("ray::"):
                workers.append(child)
        except psutil.Error:  # gone meanwhile
            continue
    return workers


def wait_for_ray_to_exit(timeout: float = 60.0) -> None:
    """Until the local Ray's processes (workers, raylet, GCS) have gone: those still exiting after
    `ray.shutdown()` would take the cores from the servers timed next."""
    import psutil

    def is_ray(process: psutil.Process) -> bool:
        try:
            return "ray" in " ".join(process.cmdline()[:2])
        except psutil.Error:  # gone meanwhile
            return False

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(is_ray(child) for child in psutil.Process().children(recursive=True)):
        time.sleep(0.2)


def resident_mb() -> tuple[float, float]:
    """(this process's RSS, the sum of Ray's worker processes' RSS), in MB."""
    import psutil

    workers = 0.0
    for worker in ray_worker_processes():
        try:
            workers += worker.memory_info().rss
        except psutil.Error:
            continue
    return psutil.Process().memory_info().rss / 2**20, workers / 2**20


class Sampler(threading.Thread):
    """Every `interval` s: images written so far (lines of the pipeline's `predicted.tsv`) and, if `memory`,
    resident memory (which takes a look at every Ray process: CPU the actors would miss in a timed run)."""

    def __init__(self, done_log: Path, interval: float, memory: bool):
        super().__init__(daemon=True)
        self.done_log, self.interval, self.memory = done_log, interval, memory
        self.samples: list[Sample] = []
        self.stopped = threading.Event()
        self.began = time.perf_counter()

    def run(self) -> None:
        while not self.stopped.is_set():
            done = self.done_log.read_bytes().count(b"\n") if self.done_log.exists() else 0
            driver, workers = resident_mb() if self.memory else (0.0, 0.0)
            self.samples.append(Sample(time.perf_counter() - self.began, done, driver, workers))
            self.stopped.wait(self.interval)

    def stop(self) -> list[Sample]:
        self.stopped.set()
        self.join()
        return self.samples


@dataclass
class PipelineRun:
    actors: int
    images: int
    seconds: float  # the whole call, model loading and actor start included
    samples: list[Sample]

    @property
    def rate(self) -> float:
        return middle_rate(self.samples)


def run_pipeline(images: Path, out: Path, actors: int, batch_size: int, interval: float,
                 memory: bool = False, decode: str = "auto") -> PipelineRun:
    """`rowdetr predict --ray` on `images` into the new folder `out`, with `actors` actors of 1 thread, decoding
    where `decode` says (`--ray-decode`)."""
    from rowdetr.ray_predict import DONE_LOG, RayOptions, predict_on_ray

    sampler = Sampler(out / DONE_LOG, interval, memory)
    sampler.start()
    began = time.perf_counter()
    try:
        written, _ = predict_on_ray([str(images)], out, RayOptions(actors=actors, threads=1, decode=decode),
                                    threshold=THRESHOLD, batch_size=batch_size, overlays=False)
    finally:
        samples = sampler.stop()
    seconds = time.perf_counter() - began
    samples.append(Sample(seconds, written, *(resident_mb() if memory else (0.0, 0.0))))  # the end
    return PipelineRun(actors, written, seconds, samples)


def bare_rate(predictor, paths: list[Path], batch_size: int) -> float:
    """The bare predictor's images/s over `paths`, read and decoded here as `rowdetr predict` does."""
    began = time.perf_counter()
    predictor.predict_batch([path.read_bytes() for path in paths], threshold=THRESHOLD, batch_size=batch_size)
    return len(paths) / (time.perf_counter() - began)


def warm_bare_predictor(paths: list[Path], batch_size: int):
    """The predictor each actor loads (1 thread, refined), warmed up on the first images. OpenCV is held to one
    thread too, as in an actor: otherwise its decode and resize would borrow the other core."""
    import cv2
    import torch

    from rowdetr.predictors import load_predictor

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    predictor = load_predictor(None, refine=True, threads=1)
    bare_rate(predictor, paths[:2 * batch_size], batch_size)
    return predictor


def _bare_process(paths: list[Path], batch_size: int, start, rates) -> None:
    """One of `parallel_bare_rate`'s processes: the bare predictor of 1 thread, timed from a common start."""
    predictor = warm_bare_predictor(paths, batch_size)
    start.wait()
    rates.put(bare_rate(predictor, paths, batch_size))


def parallel_bare_rate(paths: list[Path], batch_size: int, processes: int = 2) -> float:
    """The summed images/s of `processes` bare predictors running at once, each in its own process over
    `paths`: what the machine's cores give when nothing but prediction runs on them, the ceiling a
    pipeline of that many actors on this machine can reach."""
    import multiprocessing

    context = multiprocessing.get_context("spawn")  # a fresh interpreter, as an actor is
    start, rates = context.Barrier(processes), context.Queue()
    workers = [context.Process(target=_bare_process, args=(paths, batch_size, start, rates))
               for _ in range(processes)]
    for worker in workers:
        worker.start()
    total = sum(rates.get(timeout=600) for _ in workers)
    for worker in workers:
        worker.join()
    return total


@dataclass
class Throughput:
    bare: list[float]  # every bare rate measured, five a round
    parallel_bare: list[float]  # two bare predictors in two processes at once, summed
    one_actor: list[PipelineRun]
    two_actors: list[PipelineRun]  # decoding in the actors, as `--ray-decode auto` does on 2 cores
    two_actors_decode_tasks: list[PipelineRun]
    references: list[list[float]]  # per round, the bare rate around each of the four runs above (`bracketed`)
    stolen: float | None

    def ratios(self) -> dict[str, float]:
        """Each run's rate per core over its own reference, the median over the rounds."""
        runs = {"parallel": self.parallel_bare, "one": [r.rate for r in self.one_actor],
                "two": [r.rate for r in self.two_actors], "two_tasks": [r.rate for r in self.two_actors_decode_tasks]}
        per_core = {"parallel": 2, "one": 1, "two": 2, "two_tasks": 2}
        return {name: statistics.median(rate / (per_core[name] * refs[i])
                                        for rate, refs in zip(rates, self.references, strict=True))
                for i, (name, rates) in enumerate(runs.items())}


def bracketed(bare_rates: Sequence[float]) -> list[float]:
    """The reference of each of n runs from the n + 1 bare rates measured before, between and after them: the
    mean of the two around it, so that a machine that slows down or speeds up within a round reaches a run and
    its reference alike."""
    return [(before + after) / 2 for before, after in itertools.pairwise(bare_rates)]


def measure_throughput(folder: Path, paths: list[Path], rounds: int, batch_size: int, interval: float) -> Throughput:
    """Round by round: two bare predictors in two processes, the pipeline with 1 actor, with 2 actors, with 2
    actors and decode tasks beside them (after a warm-up of each), with the bare predictor before, between and
    after them on half the images."""
    predictor = warm_bare_predictor(paths, batch_size)
    bare_paths = paths[:max(len(paths) // 2, 4 * batch_size)]
    out = folder / "out"
    run_pipeline(folder / "warm-up", out / "warm-up", 2, batch_size, interval)  # Ray's worker processes start
    result = Throughput([], [], [], [], [], [], None)
    meter = StolenTime()
    for r in range(rounds):
        bare = [bare_rate(predictor, bare_paths, batch_size)]
        result.parallel_bare.append(parallel_bare_rate(paths, batch_size))
        bare.append(bare_rate(predictor, bare_paths, batch_size))
        result.one_actor.append(run_pipeline(folder / "images", out / f"1-{r}", 1, batch_size, interval))
        bare.append(bare_rate(predictor, bare_paths, batch_size))
        result.two_actors.append(run_pipeline(folder / "images", out / f"2-{r}", 2, batch_size, interval))
        bare.append(bare_rate(predictor, bare_paths, batch_size))
        result.two_actors_decode_tasks.append(run_pipeline(folder / "images", out / f"2t-{r}", 2, batch_size,
                                                           interval, decode="tasks"))
        bare.append(bare_rate(predictor, bare_paths, batch_size))
        result.bare += bare
        result.references.append(bracketed(bare))
        print(f"  round {r + 1}: bare {', '.join(f'{b:.1f}' for b in bare)}; 2 bare processes "
              f"{result.parallel_bare[-1]:.1f}, 1 actor {result.one_actor[-1].rate:.1f}, 2 actors "
              f"{result.two_actors[-1].rate:.1f}, 2 actors with decode tasks "
              f"{result.two_actors_decode_tasks[-1].rate:.1f} images/s", flush=True)
    result.stolen = meter.share()
    return result


@dataclass
class Latency:
    what: str
    processes: int
    clients: int
    samples: list[float]
    stolen_shares: list[float | None]  # the hypervisor's share of CPU time in each round of these samples

    @property
    def stolen(self) -> float | None:
        shares = [share for share in self.stolen_shares if share is not None]
        return statistics.mean(shares) if shares else None

    def pct(self, q: float) -> float:
        return float(np.percentile(self.samples, q))

    def cells(self) -> list[str]:
        return [self.what, str(self.processes), str(self.clients), str(len(self.samples)), f"{self.pct(50):.2f}",
                f"{self.pct(95):.2f}", f"{self.pct(99):.2f}", percent(self.stolen)]




async def split_clients(ports: Sequence[int], token: str, clients: int, work: Work) -> list[float]:
    """`clients` clients at once, client k on server `ports[k % len(ports)]`; every latency."""
    import asyncio

    connections = [await Connection(ports[k % len(ports)], token).open() for k in range(clients)]
    try:
        for connection in connections:
            await connection.request("GET", "/api/health")  # open and answered before timing starts
        results = await asyncio.gather(*(work(c, k) for k, c in enumerate(connections)))
    finally:
        for connection in connections:
            await connection.close()
    return [ms for latencies in results for ms in latencies]


async def measure_api(servers: list[LiveServer], args, image_ids: list[int]) -> list[Latency]:
    """Each route with every client on the first server, then split over both; `--rounds` times, pooled."""
    pooled: dict[tuple[str, int], Latency] = {}
    for _ in range(args.rounds):
        for what, work in labeler_works(args, image_ids):
            for processes in (1, 2):
                meter = StolenTime()
                samples = await split_clients([s.port for s in servers[:processes]], servers[0].admin_token,
                                              args.clients, work)
                latency = pooled.setdefault((what, processes), Latency(what, processes, args.clients, [], []))
                latency.samples += samples
                latency.stolen_shares.append(meter.share())
    return list(pooled.values())


def throwaway_database(admin_url: str):
    """A new, empty PostgreSQL database: (its URL, a function that drops it)."""
    import sqlalchemy as sa
    from sqlalchemy.pool import NullPool

    admin = sa.create_engine(sa.make_url(admin_url), isolation_level="AUTOCOMMIT", poolclass=NullPool,
                             connect_args={"connect_timeout": 5})
    name = f"rowdetr_bench_{secrets.token_hex(6)}"
    try:
        with admin.connect() as connection:
            connection.exec_driver_sql(f'CREATE DATABASE "{name}"')
    except sa.exc.OperationalError as error:
        raise SystemExit(f"PostgreSQL is not reachable ({str(error.orig).strip()}): run `bash scripts/services.sh`"
                         ) from None

    def drop() -> None:
        with admin.connect() as connection:
            connection.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.dispose()

    return sa.make_url(admin_url).set(database=name).render_as_string(hide_password=False), drop


def api_latencies(args, folder: Path) -> list[Latency]:
    """Two servers on one throw-away database and data folder, a project of one image per client."""
    from rowdetr.data.synthetic import generate
    from rowdetr.inference import encode_image

    url, drop = throwaway_database(args.postgres)
    folder.mkdir(parents=True)
    servers: list[LiveServer] = []
    try:
        for name in ("a", "b"):  # a first: it makes the tables
            server = LiveServer(folder / "data", "--db", url)
            server.log_path = folder / f"server-{name}.log"
            servers.append(server.start())
        with servers[0].client() as admin:
            pid = admin.post("/api/projects", json={"name": "scale"}).json()["id"]
            files = [("files", (f"{i:04d}.jpg", encode_image(generate("mixed", i, (640, 384)).image, ".jpg"),
                                "image/jpeg")) for i in range(args.clients)]  # different: the store keeps one of twins
            uploaded = admin.post(f"/api/projects/{pid}/images", files=files)
            uploaded.raise_for_status()
        image_ids = [img["id"] for img in uploaded.json()]
        if len(set(image_ids)) != args.clients:
            raise RuntimeError(f"{args.clients} images uploaded, {len(set(image_ids))} stored: saves would conflict")
        return run(measure_api(servers, args, image_ids))
    finally:
        for server in servers:
            server.stop()
        drop()


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {value}")
    return value


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be above 0, not {text}")
    return value


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=positive_int, default=2000, help="images of the memory run")
    parser.add_argument("--rate-images", type=positive_int, default=1000,
                        help="images of each throughput run: a quarter of them outnumbers the start-up's backlog")
    parser.add_argument("--distinct", type=positive_int, default=64, help="different synthetic images among them")
    parser.add_argument("--rounds", type=positive_int, default=3,
                        help="alternating rounds of the throughput runs and of the API set-ups")
    parser.add_argument("--batch-size", type=positive_int, default=8, help="images per predict_batch, bare and actor")
    parser.add_argument("--sample-interval", type=positive_float, default=0.05,
                        help="seconds between two counts of a timed pipeline's images written")
    parser.add_argument("--memory-interval", type=positive_float, default=0.25,
                        help="seconds between two looks at the memory run's processes")
    parser.add_argument("--clients", type=positive_int, default=32)
    parser.add_argument("--seconds", type=positive_float, default=3.0, help="how long each paced client sends")
    parser.add_argument("--fit-hz", type=positive_float, default=20.0, help="/api/health and /api/fit per client")
    parser.add_argument("--open-hz", type=positive_float, default=2.0, help="saves per second per client")
    parser.add_argument("--postgres", default=POSTGRES_ADMIN_URL,
                        help="a PostgreSQL URL whose role may CREATE DATABASE (a throw-away one is made)")
    add_docs_arguments(parser)
    return parser.parse_args(argv)


def main() -> None:
    args = parse_args()
    import ray

    from rowdetr.ray_predict import connect

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        print(f"writing {args.images} synthetic 640x384 JPEGs ({args.distinct} distinct) ...", flush=True)
        paths = write_images(folder / "images", args.images, args.distinct)
        rate_folder = folder / "rate"
        rate_paths = linked(paths[:args.rate_images], rate_folder / "images")
        linked(paths[:4 * args.batch_size], rate_folder / "warm-up")
        connect(None, num_cpus=3)  # a local Ray: 2 one-thread actors and a decode task
        print("throughput ...", flush=True)
        throughput = measure_throughput(rate_folder, rate_paths, args.rounds, args.batch_size, args.sample_interval)
        print("memory ...", flush=True)
        meter = StolenTime()
        memory = run_pipeline(folder / "images", folder / "memory", 2, args.batch_size, args.memory_interval,
                              memory=True)
        memory_stolen = meter.share()
        ray.shutdown()
        wait_for_ray_to_exit()
        print("API latency ...", flush=True)
        latencies = api_latencies(args, folder / "api")

    bare = statistics.median(throughput.bare)
    parallel = statistics.median(throughput.parallel_bare)
    one = statistics.median(r.rate for r in throughput.one_actor)
    two = statistics.median(r.rate for r in throughput.two_actors)
    two_tasks = statistics.median(r.rate for r in throughput.two_actors_decode_tasks)
    ratios = throughput.ratios()
    one_ratio, two_ratio = ratios["one"], ratios["two"]

    def pipeline_row(name: str, rate: float, runs: list[PipelineRun], ratio: float) -> tuple[str, ...]:
        return (name, f"{rate:.1f}", f"{statistics.median(r.images / r.seconds for r in runs):.1f}", f"{ratio:.2f}x")

    rate_rows = [
        ("bare Predictor, 1 thread", f"{bare:.1f}", "-", "1.00x"),
        ("2 bare Predictors, 2 processes", f"{parallel:.1f}", "-", f"{ratios['parallel']:.2f}x"),
        pipeline_row("Ray, 1 actor x 1 thread, decode tasks", one, throughput.one_actor, one_ratio),
        pipeline_row("Ray, 2 actors x 1 thread, decode in actors", two, throughput.two_actors, two_ratio),
        pipeline_row("Ray, 2 actors x 1 thread, decode tasks", two_tasks, throughput.two_actors_decode_tasks,
                     ratios["two_tasks"]),
    ]
    rate_header = ("pipeline", "images/s", "images/s end to end", "per core / bare")
    print(f"\nthroughput: medians of {args.rounds} rounds of {args.rate_images} images, batches of "
          f"{args.batch_size}, each run over the bare rates around it (stolen {percent(throughput.stolen)})")
    print(aligned(rate_header, ("<44", ">9", ">20", ">16")))
    for row in rate_rows:
        print(aligned(row, ("<44", ">9", ">20", ">16")))

    memory_rows = []
    for name, mb in (("driver", lambda s: s.driver_mb), ("Ray workers", lambda s: s.workers_mb),
                     ("both", lambda s: s.total_mb)):
        values = [mb(s) for s in memory.samples if s.done > 0]
        memory_rows.append((name, f"{values[0]:.0f}", f"{max(values):.0f}", f"{values[-1]:.0f}",
                            f"{quarter_growth(memory.samples, mb):+.1%}"))
    memory_header = ("process", "MB at first image", "peak MB", "MB at end", "growth, first to last quarter")
    print(f"\nmemory: {memory.images} images, 2 actors, {len(memory.samples)} samples, {memory.rate:.1f} images/s "
          f"(stolen {percent(memory_stolen)})")
    print(aligned(memory_header, ("<12", ">18", ">8", ">10", ">30")))
    for row in memory_rows:
        print(aligned(row, ("<12", ">18", ">8", ">10", ">30")))

    print(f"\nAPI: {args.clients} clients, 1 process or 2 on one PostgreSQL")
    print(aligned(LATENCY_HEADER, LATENCY_WIDTHS))
    for latency in latencies:
        print(aligned(latency.cells(), LATENCY_WIDTHS))

    growth = quarter_growth(memory.samples, lambda s: s.total_mb)
    fit_two = next(r for r in latencies if r.what.startswith("/api/fit") and r.processes == 2)
    checks = [
        (f"1 actor >= {PER_CORE_TARGET:g}x bare 1-thread rate", f"{one_ratio:.2f}x", one_ratio >= PER_CORE_TARGET),
        (f"2 actors >= {PER_CORE_TARGET:g}x 2 x bare 1-thread rate", f"{two_ratio:.2f}x", two_ratio >= PER_CORE_TARGET),
        (f"memory over {memory.images} images: growth <= {MEMORY_GROWTH_TARGET:.0%}", f"{growth:+.1%}",
         growth <= MEMORY_GROWTH_TARGET),
        (f"/api/fit p99 at {args.clients} clients on 2 processes < {FIT_P99_TARGET_MS:g} ms",
         f"{fit_two.pct(99):.2f} ms", fit_two.pct(99) < FIT_P99_TARGET_MS),
    ]
    print()
    for name, value, ok in checks:
        print(f"{name:<56} {value:>9}    {'yes' if ok else 'NO'}")
    if args.write_docs:
        tables = [markdown_table(rate_header, rate_rows, align="lrrr"),
                  markdown_table(memory_header, memory_rows, align="lrrrr"),
                  markdown_table(LATENCY_HEADER, [r.cells() for r in latencies], align="lrrrrrrr"),
                  markdown_table(("target", "measured", "met"),
                                 [(name, value, "yes" if ok else "NO") for name, value, ok in checks], align="lrl")]
        write_section(DOCS_HEADING, tables,
                      f"demo model refined, local Ray, actors of 1 torch thread, batches of {args.batch_size}, "
                      f"{args.rounds} alternating rounds of {args.rate_images} images, each run over the bare rates "
                      f"around it (stolen {percent(throughput.stolen)}), memory over {memory.images} images; "
                      f"API on 2 `rowdetr serve` over one PostgreSQL, {args.clients} clients of bench/loadgen.py",
                      args.docs)


if __name__ == "__main__":
    main()
