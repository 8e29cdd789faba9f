"""Labeling effort: actions and time a scripted labeler needs per image, from scratch and correcting pre-labels.

    .venv/bin/python bench/effort.py [--images 20] [--presets mixed,heldout]
        [--strategies scratch,basic,row-tools] [--cap 150] [--headed] [--write-docs]

A real `rowdetr serve` (the demo model, refining its rows on the plants as it does by default) gets
held-out synthetic images (seeds from 3000000, which no training or validation used: `mixed`, and the
held-out style `heldout`), and Debian's Chromium opens each in the editor (`#/i/{id}`). A scripted
labeler then works the image with the editor's own tools only, pointer and keys through Playwright, until
every ground-truth row has a row within the tolerance and no other row is left, presses Ctrl+S and reads
the saved annotation back through the API to check it. It reads the ground truth and the page's DOM (the
rows' vertices, what is under a point) to decide what to do, as a person looks at the photo; it never
edits through the API.

Strategies (each on its own copy of every image, so none sees another's work):

- scratch: the image has no pre-labels; each truth row is drawn with N, the fewest clicks along it whose
  curve is within the tolerance, Enter. The editor predicts pre-labels when it opens an image nobody
  saved, and the threshold slider or H only hides them (Ctrl+S still saves them, and an export keeps the
  ones at or above the project's threshold), so the scratch copies get an empty saved revision through
  the API before they are opened: an image whose project was never pre-labeled, at no cost to the labeler;
- basic: pre-labels corrected with the basic tools: vertex drags, Delete for rows that are not there,
  N ... Enter for rows the model missed (or for a row cheaper to redraw than to bend), Shift+A at the end
  to accept the pre-labels left untouched (all within the tolerance by then);
- row-tools: as basic, plus S (every visible row snapped onto the plants first, undone with Ctrl+Z when
  that leaves more to fix), C then a click for each missing row (once per row; drawn if what comes back
  does not do), R (simplify to 4 vertices, then drag those), Shift+drag (move a whole row sideways) and E
  (redraw the stretch where a row is off).

For a row that is off the labeler simulates the edits the way static/js/editor.js makes them
(bench/effort_plans.py) and makes the cheapest sequence that gets within the tolerance, then looks again.

Counting: one key press, one click, one drag is one action (Shift+drag and Ctrl+S too); a selection
click or Tab counts, and so does "-" where the labeler zooms out because something over the canvas covers
the point it wants to press (the banner saying every pre-label is below the threshold sits over the
image's top edge once the visible ones are accepted, edited or deleted). Each image gets at most --cap
actions; images that hit it are reported. An image is verified when its saved annotation, as an export
holds it (no untouched pre-label below the project's threshold), has a row within the tolerance of every
truth row, no other row, and only confirmed or drawn rows. Time is the wall time from the editor showing
the image to the verified save; "median s, tools" leaves out the scripted labeler's own planning (what
remains is Playwright's, the browser's and the server's work: the tools' speed, not a person's).

Ground truth: each row's centre line at 0.4 of the plants' height (`rows_at_height`), not the planting
line (`rows`). Plants stand up to 0.2 m (`mixed`) and 0.3 m (`heldout`) tall, so on a row that leans in
the image the row a person sees and labels, and the one refinement, snapping and click-to-row move rows
onto, lies beside the planting line; README's table of scored lines has the refined pre-labels closest
to the line at 0.4 (`--truth-height` changes it). A row matches a truth row when the largest horizontal gap between its
curve and the truth's own degree-2 fit, over the truth row's extent, is at most 5 px (`--measure mean`:
the mean gap instead); the editor draws every row as a degree-2 curve, so that fit is as close as any row
can be, and it is what the labeler's clicks and drags aim at (the run prints how many truth rows it
misses by more than the tolerance). Where a row's curve does not reach a height of the truth row, the
gap there is the distance to the row's nearer end. A seed with a truth row that no drawn row gets within
the tolerance of (one bending far more than a degree-2 curve can) is passed over for the next, and named.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests"))  # the test suite's live server and browser helpers

from browser import CHROMIUM, CHROMIUM_ARGS, HIT_JS, VERTEX_SCREEN_FN, log_in  # noqa: E402
from effort_plans import (  # noqa: E402
    Judge,
    Plan,
    Reference,
    assess,
    cheapest_fix,
    drawing_clicks,
    fitted,
    pick_point,
    replace_plan,
)
from live_server import ADMIN_TOKEN, LiveServer  # noqa: E402
from playwright.sync_api import Error as PlaywrightError  # noqa: E402
from playwright.sync_api import sync_playwright  # noqa: E402
from report import add_docs_arguments, aligned, markdown_table, write_section  # noqa: E402

from annotations.schemas import Row, Status  # noqa: E402
from app.routes.transfer import exported_rows  # noqa: E402
from rowdetr.data.synthetic import generate  # noqa: E402
from rowdetr.geometry import RowCurve  # noqa: E402
from rowdetr.inference import encode_image  # noqa: E402

HELD_OUT_SEED = 3_000_000  # the seeds scripts/evaluate_presets.py holds out from training
IMAGE_SIZE = (640, 384)
VIEWPORT = {"width": 1280, "height": 800}
STRATEGIES = ("scratch", "basic", "row-tools")
TARGETS = {"mixed": 5.0, "heldout": 3.0}  # scratch actions / correcting actions, at least (issue 18)
TOOLS = ("select", "draw", "drag", "delete", "accept", "snap", "pick", "simplify", "shift-drag", "redraw", "view",
         "save")
GRAB_RADIUS_PX = 3  # a vertex dot's radius on screen, within which the labeler presses
DOCS_HEADING = "Labeling effort: `bench/effort.py`"  # its section of docs/benchmarks.md

#: The rows the labeler can see (not hidden below the threshold): id, source, selection, vertices.
SHOWN_ROWS_JS = """() => Array.from(document.querySelectorAll('svg.canvas g[data-row-id]:not([data-hidden])'), (g) => ({
  id: g.dataset.rowId, source: g.dataset.source, selected: g.classList.contains('selected'),
  points: Array.from(g.querySelectorAll('[data-vertex-index]'),
                     (c) => [Number(c.getAttribute('cx')), Number(c.getAttribute('cy'))]),
}))"""

#: A screen point on the vertex handle where that handle is what a press there reaches (null where none is),
#: and whether its centre is on the canvas at all (not under something over it).
GRAB_VERTEX_JS = f"""([rowId, index]) => {{
  const centre = ({VERTEX_SCREEN_FN})(rowId, index);
  if (!centre) return {{grab: null, onCanvas: true}};
  const [cx, cy, r] = [...centre, {GRAB_RADIUS_PX}];
  const atCentre = document.elementFromPoint(cx, cy);
  const onCanvas = Boolean(atCentre && atCentre.closest('svg.canvas'));
  for (const reach of [0, 0.5, 0.8]) {{
    for (let k = 0; k < (reach ? 8 : 1); k++) {{
      const [x, y] = [cx + reach * r * Math.cos(k * Math.PI / 4), cy + reach * r * Math.sin(k * Math.PI / 4)];
      const hit = ({HIT_JS})([x, y]);
      if (hit.rowId === rowId && hit.vertex === index) return {{grab: [x, y], onCanvas}};
    }}
  }}
  return {{grab: null, onCanvas}};
}}"""

#: A screen point on the row's curve (middle first) where a press reaches this row, or null.
GRAB_ROW_JS = """(rowId) => {
  const path = document.querySelector(`svg.canvas [data-row-id="${rowId}"] .curve`);
  if (!path) return null;
  const m = path.getScreenCTM();
  const length = path.getTotalLength();
  for (let i = 0; i <= 40; i++) {
    const fraction = 0.5 + (i % 2 ? 1 : -1) * Math.ceil(i / 2) / 42;
    const p = path.getPointAtLength(length * fraction);
    const [x, y] = [p.x * m.a + p.y * m.c + m.e, p.x * m.b + p.y * m.d + m.f];
    const target = document.elementFromPoint(x, y);
    const row = target && target.closest('[data-row-id]');
    if (row && row.dataset.rowId === rowId) return [x, y];
  }
  return null;
}"""

#: Whether a press at the screen point reaches the canvas (not a banner or panel over it).
ON_CANVAS_JS = """([x, y]) => {
  const target = document.elementFromPoint(x, y);
  return Boolean(target && target.closest('svg.canvas'));
}"""

SETTLE_JS = "() => new Promise((done) => requestAnimationFrame(() => requestAnimationFrame(done)))"


@dataclass
class Sample:
    preset: str
    seed: int
    png: bytes
    refs: list[Reference]


def samples(preset: str, count: int, truth_height: float, judge: Judge) -> tuple[list[Sample], list[int]]:
    """`count` held-out samples, and the seeds passed over: those with a truth row no row the editor can draw
    comes within the tolerance of (a row bending more than a degree-2 curve can follow), which no strategy
    could finish."""
    result, passed_over = [], []
    seed = HELD_OUT_SEED
    while len(result) < count:
        sample = generate(preset, seed, IMAGE_SIZE)
        truths = sample.rows_at_height(truth_height * sample.scene.plant_height_m)
        refs = [Reference.of(t, *IMAGE_SIZE) for t in truths]
        if all(judge.fixed(drawing_clicks(ref, judge), ref) for ref in refs):
            result.append(Sample(preset, seed, encode_image(sample.image), refs))
        else:
            passed_over.append(seed)
        seed += 1
    return result, passed_over


@dataclass
class ShownRow:
    id: str
    source: str
    selected: bool
    points: np.ndarray


class CapReachedError(Exception):
    """The image took the most actions it may."""


@dataclass
class Labeler:
    """The editor page, driven by pointer and keys only; every action is counted by the tool it serves."""

    page: object
    judge: Judge
    cap: int
    actions: Counter = field(default_factory=Counter)
    blocked: int = 0  # presses something over the canvas would have caught (the view was zoomed out first)
    notes: list[str] = field(default_factory=list)  # what --verbose prints about the image
    planning_seconds: float = 0.0  # the script's own thinking, which a timing of the tools leaves out

    @contextlib.contextmanager
    def planning(self) -> Iterator[None]:
        began = time.perf_counter()
        try:
            yield
        finally:
            self.planning_seconds += time.perf_counter() - began

    @property
    def total(self) -> int:
        return sum(self.actions.values())

    def count(self, tool: str) -> None:
        if self.total >= self.cap:
            raise CapReachedError
        self.actions[tool] += 1

    def settle(self) -> None:
        self.page.evaluate(SETTLE_JS)

    # What the labeler sees

    def rows(self) -> list[ShownRow]:
        self.settle()
        return [ShownRow(r["id"], r["source"], r["selected"], np.array(r["points"], dtype=np.float64).reshape(-1, 2))
                for r in self.page.evaluate(SHOWN_ROWS_JS)]

    def screen(self, point) -> tuple[float, float]:
        box = self.page.locator("svg.canvas image.photo").bounding_box()
        return (box["x"] + point[0] * box["width"] / self.judge.width,
                box["y"] + point[1] * box["height"] / self.judge.height)

    def zoom(self) -> float:
        return self.page.locator("svg.canvas image.photo").bounding_box()["width"] / self.judge.width

    # Actions

    def press(self, key: str, tool: str) -> None:
        self.count(tool)
        self.page.keyboard.press(key)
        self.settle()

    def click(self, point, tool: str) -> None:
        """A click at an image point. Where something over the canvas covers it (the banner saying every
        pre-label is below the threshold, over the image's top edge), the view is zoomed out with "-" first,
        which moves the image's edges from under it."""
        for _ in range(3):
            x, y = self.screen(point)
            if self.page.evaluate(ON_CANVAS_JS, [x, y]):
                break
            self.blocked += 1
            self.press("-", "view")
        self.count(tool)
        self.page.mouse.click(x, y)

    def selected(self, row_id: str) -> bool:
        return any(r.id == row_id and r.selected for r in self.rows())

    def select(self, row_id: str) -> None:
        """Click the row where nothing covers it; where nothing is free, Tab until it is selected."""
        if self.selected(row_id):
            return
        point = self.page.evaluate(GRAB_ROW_JS, row_id)
        if point is not None:
            self.count("select")
            self.page.mouse.click(*point)
            if self.selected(row_id):
                return
        for _ in range(len(self.rows()) + 2):
            if not self.page.evaluate("document.activeElement.matches('svg.canvas')"):
                self.page.locator("svg.canvas").focus()  # Tab past the last row went on to the side panel
            self.press("Tab", "select")
            if self.selected(row_id):
                return
        raise RuntimeError(f"row {row_id} cannot be selected")

    def drag_to(self, start, end) -> None:
        self.page.mouse.move(*start)
        self.page.mouse.down()
        self.page.mouse.move(*end, steps=4)
        self.page.mouse.up()
        self.settle()

    def drag_vertex(self, row_id: str, index: int, target) -> bool:
        """Drag the vertex onto `target` (image pixels). Where something over the canvas covers the handle the
        view is zoomed out first; where a neighbouring row covers it, its row is selected first (the selected
        row is drawn on top). False where even then it cannot be reached."""
        for _ in range(3):
            found = self.page.evaluate(GRAB_VERTEX_JS, [row_id, index])
            if found["onCanvas"]:
                break
            self.blocked += 1
            self.press("-", "view")
        if found["grab"] is None and not self.selected(row_id):
            self.select(row_id)
            found = self.page.evaluate(GRAB_VERTEX_JS, [row_id, index])
        if found["grab"] is None:
            return False
        self.count("drag")
        self.drag_to(found["grab"], self.screen(target))
        return True

    def shift_drag(self, row_id: str, dx: float) -> bool:
        grab = self.page.evaluate(GRAB_ROW_JS, row_id)
        if grab is None:
            return False
        self.count("shift-drag")
        self.page.keyboard.down("Shift")
        try:
            self.drag_to(grab, (grab[0] + dx * self.zoom(), grab[1]))
        finally:
            self.page.keyboard.up("Shift")
        return True

    def delete(self, row_id: str) -> None:
        self.select(row_id)
        self.press("Delete", "delete")

    def simplify(self, row_id: str) -> None:
        self.select(row_id)
        self.press("r", "simplify")

    def redraw(self, row_id: str, clicks: np.ndarray) -> None:
        self.select(row_id)
        self.press("e", "redraw")
        for point in clicks:
            self.click(point, "redraw")
        self.press("Enter", "redraw")

    def draw(self, clicks: np.ndarray) -> None:
        self.press("n", "draw")
        for point in clicks:
            self.click(point, "draw")
        self.press("Enter", "draw")

    def pick(self, point) -> None:
        """C, then a click on the row: the server answers with the whole row."""
        self.press("c", "pick")
        with self.page.expect_response(lambda r: r.url.endswith("/row_at")):
            self.click(point, "pick")
        self.settle()

    def snap_all(self) -> None:
        if any(r.selected for r in self.rows()):
            self.press("Escape", "snap")  # with no row selected, S snaps every visible one
        self.count("snap")
        with self.page.expect_response(lambda r: r.url.endswith("/snap")):
            self.page.keyboard.press("s")
        self.settle()

    def save(self) -> None:
        self.press("Control+s", "save")
        self.page.wait_for_function(
            "() => document.querySelector('.statusbar .dirty').textContent === '✓ saved'", timeout=30_000)

    def carry_out(self, row_id: str, plan: Plan) -> None:
        """Make a plan's steps (bench/effort_plans.py); stops early where a handle cannot be reached."""
        for step in plan.steps:
            if step[0] == "drag" and not self.drag_vertex(row_id, step[1], step[2]):
                return
            if step[0] == "shift" and not self.shift_drag(row_id, step[1]):
                return
            if step[0] == "simplify":
                self.simplify(row_id)
            elif step[0] == "redraw":
                self.redraw(row_id, step[1])
            elif step[0] == "replace":
                self.delete(row_id)
                self.draw(step[1])


def curves_of(rows: list[ShownRow], judge: Judge) -> list:
    return [fitted(r.points, judge.width, judge.height) for r in rows]


def remaining_cost(rows: list[ShownRow], refs: list[Reference], judge: Judge, row_tools: bool) -> int:
    """What the plans say the image still takes: fixes, deletions (select + Delete) and drawings."""
    found = assess(curves_of(rows, judge), refs, judge)
    fixes = sum(cheapest_fix(rows[r].points, refs[j], judge, row_tools, rows[r].selected).cost for r, j in found.off)
    draws = sum(3 + len(drawing_clicks(refs[j], judge)) - 1 for j in found.missing)
    return fixes + 2 * len(found.extra) + draws


def snap_if_it_helps(labeler: Labeler, refs: list[Reference]) -> None:
    """S on every visible row, then Ctrl+Z if the rows need more work after it than before."""
    judge = labeler.judge
    rows = labeler.rows()
    with labeler.planning():
        before = remaining_cost(rows, refs, judge, True)
    labeler.snap_all()
    rows = labeler.rows()
    with labeler.planning():
        after = remaining_cost(rows, refs, judge, True)
    labeler.notes.append(f"snap: {before} -> {after} actions left")
    if after > before:
        labeler.press("Control+z", "snap")


def correct(labeler: Labeler, refs: list[Reference], row_tools: bool) -> None:
    """Fix what the image's rows lack, one row at a time, looking again after each: rows that are not there
    go, off rows are bent (or redrawn), missing rows are picked (row tools, once each) or drawn; last,
    Shift+A accepts the untouched pre-labels."""
    judge = labeler.judge
    tries: Counter = Counter()
    picked: set[int] = set()
    while True:
        rows = labeler.rows()
        with labeler.planning():
            found = assess(curves_of(rows, judge), refs, judge)
            plan = None
            if not found.extra and found.off:
                r, j = found.off[0]
                tries[j] += 1
                if tries[j] > 2:  # bending it twice did not do: draw it anew
                    plan = replace_plan(refs[j], judge, 0 if rows[r].selected else 1)
                else:
                    plan = cheapest_fix(rows[r].points, refs[j], judge, row_tools, rows[r].selected)
            elif not found.extra and found.missing:
                j = found.missing[0]
                click = pick_point(refs, j) if row_tools and j not in picked else None
                clicks = drawing_clicks(refs[j], judge)
        if found.done:
            if not any(r.source == "model" for r in rows):
                return
            labeler.press("Shift+A", "accept")
        elif found.extra:
            labeler.delete(rows[found.extra[0]].id)
        elif plan is not None:
            labeler.carry_out(rows[found.off[0][0]].id, plan)
        elif click is not None:
            picked.add(j)
            labeler.pick(click)
        else:
            labeler.draw(clicks)


def label(labeler: Labeler, refs: list[Reference], strategy: str) -> None:
    if strategy == "scratch":
        for ref in refs:
            with labeler.planning():
                clicks = drawing_clicks(ref, labeler.judge)
            labeler.draw(clicks)
        correct(labeler, refs, row_tools=False)  # a click that landed a little off is fixed like a pre-label
        return
    if strategy == "row-tools" and labeler.rows():
        snap_if_it_helps(labeler, refs)
    correct(labeler, refs, row_tools=strategy == "row-tools")


@dataclass
class Result:
    preset: str
    seed: int
    strategy: str
    actions: Counter
    seconds: float  # from the editor showing the image to the verified save
    planning: float  # of it, the scripted labeler's own thinking
    capped: bool
    verified: bool
    blocked: int
    notes: list[str]

    @property
    def total(self) -> int:
        return sum(self.actions.values())


def verified(admin, image_id: int, refs: list[Reference], judge: Judge, threshold: float) -> bool:
    """The saved annotation, as an export holds it: every truth row matched, no other row, all confirmed or drawn."""
    saved = admin.get(f"/api/images/{image_id}/annotation").json()
    rows = exported_rows([Row(**r) for r in saved["rows"]], Status(saved["status"]), threshold)
    curves = [RowCurve(coeffs=np.array([r.u, r.v]), width=judge.width, height=judge.height) for r in rows]
    return assess(curves, refs, judge).done and all(r.source != "model" for r in rows)


def run_image(context, server_url: str, admin, image_id: int, sample: Sample, strategy: str, judge: Judge,
              cap: int, threshold: float, errors: list[str]) -> Result:
    """One image with one strategy, in a page of its own. An image the page cannot open, or a tool that stops
    answering, is an image not verified (with why in the notes), not the end of the run."""
    page = context.new_page()
    page.on("pageerror", lambda error: errors.append(f"{strategy} {sample.preset} {sample.seed}: {error}"))
    labeler = Labeler(page, judge, cap)
    began = time.perf_counter()
    capped = ok = False
    try:
        page.goto(f"{server_url}/#/i/{image_id}")
        page.wait_for_function("() => /· v\\d/.test(document.querySelector('.status-badge')?.textContent || '')",
                               timeout=60_000)
        began = time.perf_counter()
        label(labeler, sample.refs, strategy)
        labeler.save()
        ok = verified(admin, image_id, sample.refs, judge, threshold)
    except CapReachedError:
        capped = True
    except (PlaywrightError, RuntimeError) as error:
        labeler.notes.append(f"FAILED: {str(error).splitlines()[0]}")
        errors.append(f"{strategy} {sample.preset} {sample.seed}: {str(error).splitlines()[0]}")
    finally:
        seconds = time.perf_counter() - began
        page.close()
    return Result(sample.preset, sample.seed, strategy, labeler.actions, seconds, labeler.planning_seconds, capped,
                  ok, labeler.blocked, labeler.notes)


def upload(admin, name: str, data: list[Sample], empty: bool) -> tuple[int, list[int]]:
    """A project holding the samples; `empty`: each gets an empty saved revision (no pre-labels shown)."""
    pid = admin.post("/api/projects", json={"name": name}).json()["id"]
    files = [("files", (f"{s.preset}-{s.seed}.png", s.png, "image/png")) for s in data]
    response = admin.post(f"/api/projects/{pid}/images", files=files)
    response.raise_for_status()
    ids = [image["id"] for image in response.json()]
    if empty:
        for iid in ids:
            admin.put(f"/api/images/{iid}/annotation", json={"base_version": 0, "rows": []}).raise_for_status()
    return pid, ids


# ------------------------------------------------------------------------------------------------
# Report

HEADER = ("strategy", "images", "median actions", "mean actions", "median s", "median s, tools", "capped",
          "not verified", "scratch ÷ this")
WIDTHS = ("<10", ">6", ">14", ">12", ">9", ">15", ">6", ">12", ">14")


def summary_rows(results: list[Result], strategies: list[str]) -> list[list[str]]:
    by = {s: [r for r in results if r.strategy == s] for s in strategies}
    scratch = by.get("scratch")
    rows = []
    for strategy in strategies:
        done = by[strategy]
        if not done:
            continue
        totals = [r.total for r in done]
        ratio = "–"
        if scratch and strategy != "scratch":
            ratio = f"{statistics.mean(r.total for r in scratch) / statistics.mean(totals):.2f}×"
        rows.append([strategy, str(len(done)), f"{statistics.median(totals):g}", f"{statistics.mean(totals):.1f}",
                     f"{statistics.median(r.seconds for r in done):.1f}",
                     f"{statistics.median(r.seconds - r.planning for r in done):.1f}", str(sum(r.capped for r in done)),
                     str(sum(not r.verified and not r.capped for r in done)), ratio])
    return rows


def tool_rows(results: list[Result], strategies: list[str]) -> list[list[str]]:
    rows = []
    for strategy in strategies:
        done = [r for r in results if r.strategy == strategy]
        if done:
            rows.append([strategy] + [f"{statistics.mean(r.actions[t] for r in done):.1f}" for t in TOOLS])
    return rows


def target_lines(preset: str, results: list[Result], strategies: list[str]) -> list[tuple[str, str, bool]]:
    scratch = [r.total for r in results if r.strategy == "scratch"]
    target = TARGETS.get(preset)
    lines = []
    for strategy in strategies:
        done = [r.total for r in results if r.strategy == strategy]
        if strategy == "scratch" or not scratch or not done or target is None:
            continue
        ratio = statistics.mean(scratch) / statistics.mean(done)
        lines.append((f"{preset}: {strategy} >= {target:g}x fewer actions than scratch", f"{ratio:.2f}x",
                      ratio >= target))
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=20, help="held-out images per preset")
    parser.add_argument("--presets", default="mixed,heldout")
    parser.add_argument("--strategies", default=",".join(STRATEGIES))
    parser.add_argument("--cap", type=int, default=150, help="most actions per image")
    parser.add_argument("--tolerance", type=float, default=5.0, help="px a row may be off its truth row")
    parser.add_argument("--measure", choices=("max", "mean"), default="max", help="of the gaps along the truth row")
    parser.add_argument("--truth-height", type=float, default=0.4,
                        help="the labeled line's height, as a share of the plants' (0: the planting line)")
    parser.add_argument("--headed", action="store_true", help="show the browser (needs a display)")
    parser.add_argument("--with-classical", action="store_true",
                        help="the server merges its pre-labels with the classical detector's rows (rowdetr.fusion)")
    parser.add_argument("--verbose", action="store_true", help="print each image's actions by tool")
    add_docs_arguments(parser)
    args = parser.parse_args()
    presets = args.presets.split(",")
    strategies = args.strategies.split(",")
    unknown = set(strategies) - set(STRATEGIES)
    if unknown:
        parser.error(f"--strategies: unknown {', '.join(sorted(unknown))} (choose from {', '.join(STRATEGIES)})")
    judge = Judge(*IMAGE_SIZE, tolerance=args.tolerance, measure=args.measure)

    print(f"generating {args.images} held-out images of {', '.join(presets)} ...", flush=True)
    data, passed_over = {}, {}
    for preset in presets:
        data[preset], passed_over[preset] = samples(preset, args.images, args.truth_height, judge)
        refs = [ref for s in data[preset] for ref in s.refs]
        off = sum(ref.own_gap > judge.tolerance for ref in refs)
        print(f"  {preset}: seeds {data[preset][0].seed}-{data[preset][-1].seed}, {len(refs)} truth rows, {off} of "
              f"them further than {judge.tolerance:g} px from their own degree-2 fit somewhere (the curve every row "
              f"is drawn as, and the one aimed at)")
        if passed_over[preset]:
            print(f"  passed over: seeds {', '.join(map(str, passed_over[preset]))}: a truth row no degree-2 row "
                  f"comes within {judge.tolerance:g} px of")

    results: list[Result] = []
    errors: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        server = LiveServer(Path(tmp) / "data", *(["--with-classical"] if args.with_classical else [])).start()
        try:
            with server.client() as admin, sync_playwright() as playwright:
                model_version = admin.get("/api/health").json()["model_version"]
                projects = {(p, s): upload(admin, f"effort-{p}-{s}", data[p], empty=s == "scratch")
                            for p in presets for s in strategies}
                thresholds = {key: admin.get(f"/api/projects/{pid}").json()["threshold"]
                              for key, (pid, _) in projects.items()}
                args_list = [a for a in CHROMIUM_ARGS if not (args.headed and a == "--headless")]
                browser = playwright.chromium.launch(executable_path=CHROMIUM, args=args_list,
                                                     headless=not args.headed)
                chromium_version = browser.version
                context = browser.new_context(viewport=VIEWPORT)
                log_in(context, server.url, ADMIN_TOKEN)
                for preset in presets:
                    for i, sample in enumerate(data[preset]):
                        for strategy in strategies:  # interleaved: a slower minute of the machine hits all alike
                            pid, ids = projects[(preset, strategy)]
                            result = run_image(context, server.url, admin, ids[i], sample, strategy, judge, args.cap,
                                               thresholds[(preset, strategy)], errors)
                            results.append(result)
                            note = " CAPPED" if result.capped else "" if result.verified else " NOT VERIFIED"
                            print(f"  {preset} {sample.seed} {strategy:<9} {len(sample.refs):>2} rows: "
                                  f"{result.total:>3} actions {result.seconds:5.1f} s "
                                  f"({result.planning:.1f} s planning){note}", flush=True)
                            if args.verbose:
                                print(f"      {dict(result.actions)} {'; '.join(result.notes)}", flush=True)
                browser.close()
        finally:
            server.stop()

    criterion = (f"{args.measure} horizontal gap <= {judge.tolerance:g} px to the truth at "
                 f"{args.truth_height:g} x plant height")
    print(f"\n{model_version}; Chromium {chromium_version}; {IMAGE_SIZE[0]}x{IMAGE_SIZE[1]}; {criterion}; "
          f"cap {args.cap} actions")
    tables, checks = [], []
    for preset in presets:
        mine = [r for r in results if r.preset == preset]
        rows = summary_rows(mine, strategies)
        skipped = f", passed over {', '.join(map(str, passed_over[preset]))}" if passed_over[preset] else ""
        print(f"\n{preset} (seeds {data[preset][0].seed}-{data[preset][-1].seed}{skipped}):")
        print(aligned(HEADER, WIDTHS))
        for row in rows:
            print(aligned(row, WIDTHS))
        print("mean actions per image by tool: " + ", ".join(TOOLS))
        for row in tool_rows(mine, strategies):
            print("  " + " ".join(f"{cell:>10}" for cell in row))
        capped = [f"{r.strategy} {r.seed}" for r in mine if r.capped]
        if capped:
            print(f"capped: {', '.join(capped)}")
        tables.append(markdown_table((f"{preset}: strategy", *HEADER[1:]), rows, align="lrrrrrrrr"))
        tables.append(markdown_table((f"{preset}: actions per image", *TOOLS), tool_rows(mine, strategies),
                                     align="l" + "r" * len(TOOLS)))
        checks += target_lines(preset, mine, strategies)
    blocked = sum(r.blocked for r in results)
    if blocked:
        print(f"\n{blocked} presses were aimed where something over the canvas covers the image: zoomed out first")
    print("\ntarget                                                        measured  met")
    for name, value, ok in checks:
        print(f"{name:<61} {value:>8}  {'yes' if ok else 'NO'}")
    if errors:
        print(f"\n{len(errors)} page errors:\n  " + "\n  ".join(errors[:10]))
    if args.write_docs:
        passed = ", ".join(f"{p} {seed}" for p in presets for seed in passed_over[p])
        tables.append(markdown_table(("target", "measured", "met"),
                                     [(n, v, "yes" if ok else "NO") for n, v, ok in checks], align="lrl"))
        write_section(DOCS_HEADING, tables,
                      f"{model_version} on `rowdetr serve`, Debian's Chromium {chromium_version}, {args.images} "
                      f"held-out {IMAGE_SIZE[0]}x{IMAGE_SIZE[1]} images per preset (seeds from {HELD_OUT_SEED}; "
                      f"passed over: {passed or 'none'}); a row matches at {criterion}; cap {args.cap} actions",
                      args.docs)


if __name__ == "__main__":
    main()
