"""Frame time of the labeling editor with many rows, in headless Chromium against a real server.

An image gets 60 rows of 40 vertices through the API (a third each model pre-labels, confirmed and
drawn rows, so every stroke style is on screen, and every row is in the row list beside the image),
the editor opens it, and Playwright drives the mouse:
a vertex is dragged for --frames frames, the view is panned (Space+drag) and zoomed (wheel).

What one frame costs is measured in the page, on the main thread: from the start of the input event's
handling (a capture listener that runs before the editor's) to the end of the rendering that follows it
(a message posted from requestAnimationFrame runs after that frame's style, layout and paint). That is
the editor's input handling, its render, and the browser's work for the changed SVG; rasterizing runs
on other threads. Targets (issue 5): median under 8 ms, 95th percentile under 16 ms.

    .venv/bin/python bench/ui.py [--rows 60] [--vertices 40] [--frames 150] [--check]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from browser import VERTEX_CENTER_JS, launch_chromium, log_in  # noqa: E402
from live_server import ADMIN_TOKEN, LiveServer  # noqa: E402
from playwright.sync_api import sync_playwright  # noqa: E402
from report import add_docs_arguments, markdown_table, write_section  # noqa: E402  (bench/report.py)

from rowdetr.data.synthetic import generate  # noqa: E402
from rowdetr.inference import encode_image  # noqa: E402

IMAGE_SIZE = (1280, 720)
VIEWPORT = {"width": 1280, "height": 800}
TARGET_MEDIAN_MS = 8.0  # the drag's target (issue 5)
TARGET_P95_MS = 16.0
FRAME_MS = 1000 / 60  # pan and zoom: "no visible lag" read as every frame within one 60 Hz frame (p95)
DOCS_HEADING = "The browser editor: `bench/ui.py`"  # its section of docs/benchmarks.md

#: Installed in the page: one measurement per frame that handles pointer or wheel input.
MEASURE_JS = """() => {
  window.__frameMs = [];
  let started = null;
  const measure = () => {
    if (started !== null) return;  // this frame is measured already
    started = performance.now();
    requestAnimationFrame(() => {
      const channel = new MessageChannel();
      channel.port1.onmessage = () => { window.__frameMs.push(performance.now() - started); started = null; };
      channel.port2.postMessage(0);
    });
  };
  for (const type of ['pointermove', 'wheel']) window.addEventListener(type, measure, {capture: true, passive: true});
}"""
#: Resolves once the frame after the last input has been rendered.
NEXT_FRAME_JS = "() => new Promise((done) => requestAnimationFrame(() => setTimeout(done, 0)))"


def resampled(polyline: list[list[float]], vertices: int) -> list[list[float]]:
    """`vertices` points spread along a polyline by index (they stay on it)."""
    line = np.asarray(polyline, dtype=float)
    at = np.linspace(0, len(line) - 1, vertices)
    return np.stack([np.interp(at, np.arange(len(line)), line[:, i]) for i in (0, 1)], axis=1).round(2).tolist()


def many_rows(count: int, vertices: int, width: int, height: int, predicted: list[dict], seed: int = 0
              ) -> list[dict]:
    """`count` rows, `vertices` points each: a third the model's own rows (the server refuses a model row
    it did not predict), a third edited ones carrying its scores, a third gently curved drawn ones."""
    rng = np.random.default_rng(seed)
    rows = []
    for r in range(count):
        source = ("model", "edited", "human")[r % 3]
        prediction = predicted[(r // 3) % len(predicted)]
        if source == "model":
            rows.append({"points": resampled(prediction["polyline"], vertices), "source": source,
                         "score": prediction["score"]})
            continue
        base = width * (r + 0.5) / count
        t = np.linspace(0.0, 1.0, vertices)
        xs = base + (width / 2 - base) * 0.35 * t + 12 * np.sin(3 * t + r) + rng.normal(0, 0.5, vertices)
        ys = (height - 1) * (1 - t)
        points = np.clip(np.stack([xs, ys], axis=1), 0, [width, height]).round(2).tolist()
        rows.append({"points": points, "source": source,
                     **({"score": prediction["score"]} if source == "edited" else {})})
    return rows


def summary(name: str, frames: list[float]) -> dict:
    ordered = sorted(frames)
    p95 = ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)] if ordered else float("nan")
    return {"name": name, "frames": len(frames), "median": statistics.median(frames) if frames else float("nan"),
            "p95": p95, "max": max(frames) if frames else float("nan")}


def taken(page) -> list[float]:
    """The frame times measured since the last call."""
    return page.evaluate("() => window.__frameMs.splice(0)")


def drag_vertex(page, row_id: str, vertex: int, frames: int) -> list[float]:
    x, y = page.evaluate(VERTEX_CENTER_JS, [row_id, vertex])
    page.mouse.move(x, y)
    page.evaluate(NEXT_FRAME_JS)
    taken(page)
    page.mouse.down()
    for i in range(frames):
        angle = 2 * math.pi * i / 50
        page.mouse.move(x + 40 * math.sin(angle), y + 25 * (1 - math.cos(angle)))
        page.evaluate(NEXT_FRAME_JS)
    page.mouse.up()
    return taken(page)


def pan(page, frames: int) -> list[float]:
    page.mouse.move(640, 400)
    page.keyboard.down(" ")
    page.mouse.down()
    taken(page)
    for i in range(frames):
        page.mouse.move(640 + 150 * math.sin(2 * math.pi * i / frames), 400 + 60 * math.sin(4 * math.pi * i / frames))
        page.evaluate(NEXT_FRAME_JS)
    page.mouse.up()
    page.keyboard.up(" ")
    return taken(page)


def zoom(page, frames: int) -> list[float]:
    page.mouse.move(600, 380)
    taken(page)
    for i in range(frames):
        page.mouse.wheel(0, -60 if i < frames // 2 else 60)
        page.evaluate(NEXT_FRAME_JS)
    return taken(page)


def run(rows: int, vertices: int, frames: int) -> tuple[list[dict], dict]:
    with tempfile.TemporaryDirectory() as tmp:
        server = LiveServer(Path(tmp) / "data").start()
        try:
            with server.client() as admin:
                pid = admin.post("/api/projects", json={"name": "bench-ui"}).json()["id"]
                png = encode_image(generate("mixed", 3, IMAGE_SIZE).image)
                image = admin.post(f"/api/projects/{pid}/images",
                                   files=[("files", ("many.png", png, "image/png"))]).json()[0]
                predicted = admin.post(f"/api/images/{image['id']}/predict", json={"threshold": 0.5}).json()["rows"]
                saved = admin.put(f"/api/images/{image['id']}/annotation", json={
                    "base_version": 0, "rows": many_rows(rows, vertices, *IMAGE_SIZE, predicted)})
                saved.raise_for_status()
                middle_row = saved.json()["rows"][rows // 2]["id"]
            with sync_playwright() as playwright:
                browser = launch_chromium(playwright)
                browser_context = browser.new_context(viewport=VIEWPORT)
                log_in(browser_context, server.url, ADMIN_TOKEN)
                page = browser_context.new_page()
                began = time.perf_counter()
                page.goto(f"{server.url}/#/i/{image['id']}")
                page.wait_for_function("(n) => document.querySelectorAll('[data-vertex-index]').length >= n",
                                       arg=rows * vertices)
                page.wait_for_load_state("networkidle")
                open_ms = (time.perf_counter() - began) * 1000
                page.evaluate(MEASURE_JS)
                dragged = drag_vertex(page, middle_row, vertices // 2, frames)
                results = [
                    summary(f"drag a vertex ({rows} rows x {vertices} vertices)", dragged),
                    summary("pan (Space+drag)", pan(page, frames // 2)),
                    summary("zoom (wheel)", zoom(page, frames // 3)),
                ]
                context = {"open_ms": open_ms, "chromium": browser.version,
                           "handles": page.locator("[data-vertex-index]").count()}
                browser.close()
        finally:
            server.stop()
    return results, context


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=60)
    parser.add_argument("--vertices", type=int, default=40)
    parser.add_argument("--frames", type=int, default=150, help="frames of the vertex drag (pan: half, zoom: a third)")
    parser.add_argument("--check", action="store_true", help="exit 1 when the drag misses a target")
    add_docs_arguments(parser)
    args = parser.parse_args()
    results, context = run(args.rows, args.vertices, args.frames)
    caption = (f"Editor frame time, headless Chromium {context['chromium']} (--disable-gpu), viewport "
               f"{VIEWPORT['width']}x{VIEWPORT['height']}, image {IMAGE_SIZE[0]}x{IMAGE_SIZE[1]}, "
               f"{context['handles']} vertices; editor open to all rows drawn: {context['open_ms']:.0f} ms")
    cells = []
    met = True
    for result in results:
        if result is results[0]:  # the drag
            ok = met = result["median"] < TARGET_MEDIAN_MS and result["p95"] < TARGET_P95_MS
            target = f"median < {TARGET_MEDIAN_MS:g}, p95 < {TARGET_P95_MS:g}"
        else:
            ok = result["p95"] < FRAME_MS
            target = f"p95 < {FRAME_MS:.1f} (60 Hz)"
        cells.append([result["name"], str(result["frames"]), f"{result['median']:.2f}", f"{result['p95']:.2f}",
                      f"{result['max']:.2f}", target, "yes" if ok else "NO"])
    table = markdown_table(["action", "frames", "median ms", "p95 ms", "max ms", "target", "met"], cells,
                           align="lrrrrll")
    print(caption)
    print()
    print("\n".join(table))
    if args.write_docs:
        write_section(DOCS_HEADING, [table], caption, args.docs)
    return 0 if met or not args.check else 1


if __name__ == "__main__":
    sys.exit(main())
