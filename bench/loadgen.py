"""A lean HTTP/1.1 load generator for the server benchmark: asyncio, one keep-alive connection per client.

The benchmark measures the server, so the client should cost as little as possible: on a machine of
few cores the clients share the server's cores. A full HTTP client in a thread per client would
spend more CPU than the server's /api/fit itself, and a thread that had its answer would wait for
the GIL (up to the switch interval) before it could stop its clock. Here every client is a coroutine
on one event loop, sends pre-encoded requests and reads just the status line, the headers it needs
and the body.

The event loop is uvloop's, as the server's is (`run`): it spends less CPU per request than
asyncio's own loop, CPU the clients would otherwise take from the server they measure.

Latency is counted from each request's scheduled send time (`paced`), so a server that falls behind
pays for the queue it built (no coordinated omission).
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

import numpy as np

try:
    from uvloop import run
except ImportError:  # uvloop is not built for Windows
    run = asyncio.run


class HttpError(RuntimeError):
    """The server answered 4xx/5xx where the benchmark expected success."""


@dataclass
class Answer:
    status: int
    body: bytes

    def json(self):
        return json.loads(self.body)


class Connection:
    """One keep-alive HTTP/1.1 connection to 127.0.0.1, bearer-authenticated; one request at a time."""

    def __init__(self, port: int, token: str):
        self.port = port
        self.token = token
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def open(self) -> Connection:
        self.reader, self.writer = await asyncio.open_connection("127.0.0.1", self.port)
        return self

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            await self.writer.wait_closed()

    async def request(self, method: str, path: str, body: bytes | None = None) -> Answer:
        head = (f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\n"
                f"Authorization: Bearer {self.token}\r\n")
        if body is not None:
            head += f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n"
        self.writer.write(head.encode() + b"\r\n" + (body or b""))
        status_line = await self.reader.readline()
        status = int(status_line.split()[1])
        length = 0
        while (line := await self.reader.readline()) not in (b"\r\n", b""):
            name, _, value = line.partition(b":")
            if name.lower() == b"content-length":
                length = int(value)
            elif name.lower() == b"transfer-encoding":
                raise HttpError(f"{path}: chunked answers are not expected from this server")
        answer = Answer(status, await self.reader.readexactly(length))
        if status >= 400:
            raise HttpError(f"{method} {path}: {status} {answer.body[:300]!r}")
        return answer


async def timed(call: Awaitable[Answer]) -> float:
    """Milliseconds one request took."""
    began = time.perf_counter()
    await call
    return (time.perf_counter() - began) * 1000


async def paced(count: int, interval_ms: float, send: Callable[[int], Awaitable[Answer]]) -> list[float]:
    """`send(k)` every `interval_ms`, as a labeler's browser would.

    A request late because the server's last answer came late is timed from its scheduled send time:
    the server pays for the queue it built (no coordinated omission). A request late only because
    this client's timer fired late (epoll sleeps in whole milliseconds) is timed from when it was sent.
    """
    start = time.perf_counter() + interval_ms / 1000 * np.random.default_rng().random()  # clients out of step
    latencies = []
    for k in range(count):
        scheduled = start + k * interval_ms / 1000
        if time.perf_counter() < scheduled:  # the last answer came in time
            await asyncio.sleep(scheduled - time.perf_counter())
            began = max(scheduled, time.perf_counter())
        else:
            began = scheduled
        await send(k)
        latencies.append((time.perf_counter() - began) * 1000)
    return latencies


async def run_clients(port: int, token: str, clients: int,
                      work: Callable[[Connection, int], Awaitable[list[float]]]) -> list[float]:
    """Run `work(connection, client_index) -> latencies` for `clients` clients at once; all latencies."""
    connections = [await Connection(port, token).open() for _ in range(clients)]
    try:
        for connection in connections:
            await connection.request("GET", "/api/health")  # the connection is open before timing starts
        results = await asyncio.gather(*(work(connection, i) for i, connection in enumerate(connections)))
    finally:
        for connection in connections:
            await connection.close()
    return [ms for latencies in results for ms in latencies]


Work = Callable[[Connection, int], Awaitable[list[float]]]  # one client's requests, their latencies in ms


def labeler_works(args, image_ids: list[int]) -> list[tuple[str, Work]]:
    """What a labeler's browser sends, paced like people: /api/health and /api/fit at `args.fit_hz` (a drag sends
    a fit every third frame), saves of 12 rows at `args.open_hz`, each for `args.seconds`; client k saves
    `image_ids[k]`."""
    fit_body = json.dumps({"points": [[100.0 + 3 * i, 380.0 - 19 * i] for i in range(20)],
                           "width": 640, "height": 384}).encode()
    fits = max(1, round(args.seconds * args.fit_hz))
    saves = max(1, round(args.seconds * args.open_hz))
    fit_interval, open_interval = 1000 / args.fit_hz, 1000 / args.open_hz

    async def health(c: Connection, k: int) -> list[float]:
        return await paced(fits, fit_interval, lambda n: c.request("GET", "/api/health"))

    async def fit(c: Connection, k: int) -> list[float]:
        return await paced(fits, fit_interval, lambda n: c.request("POST", "/api/fit", fit_body))

    async def save(c: Connection, k: int) -> list[float]:
        iid = image_ids[k]  # one image per client: saves never conflict, each is a new revision
        version = (await c.request("GET", f"/api/images/{iid}/annotation")).json()["version"]

        def put(n: int):
            rows = [{"points": [[50.0 + 40 * j + n, 380.0], [60.0 + 40 * j, 190.0], [70.0 + 40 * j, 5.0]]}
                    for j in range(12)]
            return c.request("PUT", f"/api/images/{iid}/annotation",
                             json.dumps({"base_version": version + n, "rows": rows}).encode())

        return await paced(saves, open_interval, put)

    return [(f"/api/health @{args.fit_hz:g} Hz", health), (f"/api/fit @{args.fit_hz:g} Hz", fit),
            (f"save 12 rows @{args.open_hz:g} Hz", save)]
