"""Fine-tuning from the store: what k labeled images of a new field buy, trained through the server's API.

    .venv/bin/python bench/finetune.py [--ks 0,10,30] [--seeds 3] [--minutes 10] [--eval 200] [--pool 60]
        [--selections random,uncertain] [--mix mixed:8] [--with-classical] [--write-docs]

A real `rowdetr serve` (the demo model) gets a pool of images of the `heldout` style (its camera height,
lens, row spacing, plant size, magenta cast and red soil all lie outside the ranges the demo model was
trained on: rowdetr/data/synthetic/presets.py). For each k and selection, a project of its own is
labeled through the API: k pool images are picked (`random`: a seeded draw; `uncertain`: the server's
least-certain-first queue, `GET /next?order=uncertain`, which re-ranks after every submit) and saved as
submitted with their ground truth as the rows (the visible row, 0.4 × the plants' height above the
planting line, as a person labels it). `POST /api/projects/{pid}/train` then fine-tunes the demo model on
them within `--minutes`, and the model it registers is activated on an evaluation project of `--eval`
other held-out images (seeds no pool used), predicted through the API: paper F1 and its recall (rows
found), LPD, CRDA, and the effort bench's planned actions per image (bench/effort_plans.py's cost of
correcting the pre-labels with the row tools, without the browser). k = 0 is the demo model itself.
`random` runs `--seeds` draws at the smallest k > 0, so the table shows the spread a gain must beat.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # the test suite's live server

from effort import ShownRow, remaining_cost  # noqa: E402  (bench/effort.py)
from effort_plans import Judge, Reference  # noqa: E402
from live_server import LiveServer  # noqa: E402
from report import add_docs_arguments, aligned, markdown_table, write_section  # noqa: E402

from annotations.schemas import DEFAULT_THRESHOLD  # noqa: E402
from rowdetr.data.synthetic import generate  # noqa: E402
from rowdetr.geometry import curve_from_coeffs  # noqa: E402
from rowdetr.inference import encode_image  # noqa: E402
from rowdetr.metrics import EvalImage, EvalRow, evaluate  # noqa: E402

PRESET = "heldout"
POOL_SEED, EVAL_SEED = 4_000_000, 4_100_000  # held out: no training or validation set uses these seeds
SIZE = (640, 384)
TRUTH_SHARE = 0.4  # the labeled line: this share of the plants' height above the planting line
TARGET_CRDA, TARGET_F1_GAIN = 0.80, 0.10  # with 30 labeled images and at most 10 minutes of training
DOCS_HEADING = "Fine-tuning from the store: `bench/finetune.py`"
HEADER = ("k", "selection", "seed", "F1 (paper)", "rows found", "LPD (% W)", "CRDA", "actions / image",
          "training s", "model")
WIDTHS = (">3", "<10", ">4", ">10", ">10", ">9", ">6", ">15", ">10", "<24")


@dataclass
class Field:
    """One held-out image: its PNG and the rows a person would label on it."""
    png: bytes
    truth: list[np.ndarray]


@dataclass
class Outcome:
    k: int
    selection: str
    seed: int
    f1: float
    recall: float
    lpd_fraction: float
    crda: float
    actions: float
    training_seconds: float | None
    model_version: str

    def cells(self) -> list[str]:
        return [str(self.k), self.selection, str(self.seed) if self.k else "-", f"{self.f1:.3f}",
                f"{self.recall:.0%}", f"{100 * self.lpd_fraction:.2f}", f"{self.crda:.3f}", f"{self.actions:.1f}",
                f"{self.training_seconds:.0f}" if self.training_seconds is not None else "-", self.model_version]


def fields(first_seed: int, count: int) -> list[Field]:
    made = []
    for seed in range(first_seed, first_seed + count):
        sample = generate(PRESET, seed, SIZE)
        made.append(Field(encode_image(sample.image), sample.rows_at_height(TRUTH_SHARE * sample.scene.plant_height_m)))
    return made


def upload(admin, name: str, images: list[Field]) -> tuple[int, list[int]]:
    pid = admin.post("/api/projects", json={"name": name}).json()["id"]
    ids = []
    for start in range(0, len(images), 20):  # the server's batch limit
        batch = images[start:start + 20]
        files = [("files", (f"{start + i:04d}.png", f.png, "image/png")) for i, f in enumerate(batch)]
        response = admin.post(f"/api/projects/{pid}/images", files=files)
        response.raise_for_status()
        ids += [image["id"] for image in response.json()]
    return pid, ids


def submit_truth(admin, iid: int, truth: list[np.ndarray]) -> None:
    version = admin.get(f"/api/images/{iid}/annotation").json()["version"]
    rows = [{"points": row.round(2).tolist()} for row in truth]
    admin.put(f"/api/images/{iid}/annotation",
              json={"base_version": version, "rows": rows, "status": "submitted"}).raise_for_status()


def label(admin, pid: int, ids: list[int], pool: list[Field], k: int, selection: str, seed: int) -> None:
    """Submit k pool images' truth, picked at random or least certain first by the server's queue."""
    if selection == "random":
        for index in np.random.default_rng(seed).choice(len(ids), size=k, replace=False):
            submit_truth(admin, ids[index], pool[index].truth)
        return
    for _ in range(k):
        image = admin.get(f"/api/projects/{pid}/next", params={"order": "uncertain"}).json()
        submit_truth(admin, image["id"], pool[ids.index(image["id"])].truth)


def train(admin, pid: int, minutes: float, mix: str | None) -> tuple[str, float]:
    """Fine-tune through the API; (the registered model's version, the job's seconds)."""
    body = {"max_minutes": minutes, "epochs": 1000, **({"mix": mix} if mix else {})}
    response = admin.post(f"/api/projects/{pid}/train", json=body)
    response.raise_for_status()
    job = response.json()
    shown = -1
    while job["status"] in ("queued", "running"):
        time.sleep(2)
        job = admin.get(f"/api/train-jobs/{job['id']}").json()
        if job["epoch"] != shown and job["loss"] is not None:
            shown = job["epoch"]
            print(f"    epoch {shown}, loss {job['loss']:.3f}", flush=True)
    if job["status"] != "done":
        raise RuntimeError(f"training job ended {job['status']}: {job.get('error')}")
    seconds = (datetime.fromisoformat(job["updated_at"]) - datetime.fromisoformat(job["created_at"])).total_seconds()
    return job["model_version"], seconds


def scored(admin, eval_pid: int, eval_ids: list[int], held_out: list[Field], version: str | None,
           judge: Judge) -> dict:
    """Activate `version` on the evaluation project (None: the server's own model) and score its predictions."""
    if version is not None:
        admin.put(f"/api/projects/{eval_pid}/model", json={"model_version": version}).raise_for_status()
    images, actions = [], []
    for iid, field in zip(eval_ids, held_out, strict=True):
        predicted = admin.post(f"/api/images/{iid}/predict", json={}).json()
        if version is not None and not predicted["model_version"].startswith(version):
            raise RuntimeError(f"predicted with {predicted['model_version']}, not the activated {version}")
        rows = [r for r in predicted["rows"] if r["score"] >= DEFAULT_THRESHOLD]
        polylines = [np.asarray(r["polyline"], dtype=float) for r in rows]
        # The exact curve, as `rowdetr eval` scores RowDetr's files: a row clipped to a sliver of the image
        # has too few points for a polyline fit.
        pred = [EvalRow(points=p, score=r["score"], curve=curve_from_coeffs(np.array([r["u"], r["v"]]), *SIZE))
                for p, r in zip(polylines, rows, strict=True)]
        images.append(EvalImage(img_id=str(iid), width=SIZE[0], height=SIZE[1],
                                gt=[EvalRow(points=t) for t in field.truth], pred=pred))
        refs = [Reference.of(t, *SIZE) for t in field.truth]
        shown = [ShownRow(str(i), "model", False, p) for i, p in enumerate(polylines)]
        actions.append(remaining_cost(shown, refs, judge, row_tools=True))
    report = evaluate(images)
    return {"f1": report.tusimple_rowdetr.f1, "recall": report.tusimple_rowdetr.recall,
            "lpd_fraction": report.lpd.lpd_fraction, "crda": report.crda.crda, "actions": statistics.mean(actions)}


def target_lines(outcomes: list[Outcome]) -> list[str]:
    base = next(o for o in outcomes if o.k == 0)
    lines = []
    for o in outcomes:
        if o.k >= 30:
            met = o.crda >= TARGET_CRDA and o.f1 - base.f1 >= TARGET_F1_GAIN
            lines.append(f"k={o.k} {o.selection}: CRDA {o.crda:.3f} (target >= {TARGET_CRDA}), "
                         f"F1 {o.f1 - base.f1:+.3f} over the demo model (target >= +{TARGET_F1_GAIN}): "
                         + ("met" if met else "MISSED"))
    spread = [o.f1 for o in outcomes if o.selection == "random" and o.k == min(x.k for x in outcomes if x.k)]
    if len(spread) > 1:
        lines.append(f"F1 over {len(spread)} random draws at the smallest k: mean {statistics.mean(spread):.3f}, "
                     f"stdev {statistics.stdev(spread):.3f} (demo model {base.f1:.3f})")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ks", default="0,10,30", help="labeled images per run")
    parser.add_argument("--seeds", type=int, default=3, help="random draws at the smallest k > 0")
    parser.add_argument("--selections", default="random,uncertain", help="how the k images are picked")
    parser.add_argument("--minutes", type=float, default=10.0, help="each training job's budget")
    parser.add_argument("--eval", type=int, default=200, help="held-out images every model is scored on")
    parser.add_argument("--pool", type=int, default=60, help="images the k labeled ones are picked from")
    parser.add_argument("--mix", default=None, help="PRESET:N synthetic images per epoch against forgetting")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--with-classical", action="store_true",
                        help="the server merges every model's rows with the classical detector's (rowdetr.fusion)")
    add_docs_arguments(parser)
    args = parser.parse_args()
    ks = [int(k) for k in args.ks.split(",")]
    selections = args.selections.split(",")
    smallest = min((k for k in ks if k), default=0)
    if max(ks) > args.pool:
        parser.error(f"--ks: {max(ks)} labeled images need a --pool of at least that many (it is {args.pool})")

    print(f"generating {args.pool} pool and {args.eval} evaluation images of '{PRESET}' ...", flush=True)
    pool, held_out = fields(POOL_SEED, args.pool), fields(EVAL_SEED, args.eval)
    judge = Judge(*SIZE)
    outcomes: list[Outcome] = []
    with tempfile.TemporaryDirectory(prefix="bench-finetune-") as scratch:
        server_args = ["--with-classical"] if args.with_classical else []
        live = LiveServer(Path(scratch) / "data", *server_args, threads=args.threads).start()
        try:
            with live.client() as admin:
                admin.timeout = 120
                demo = admin.get("/api/health").json()["model_version"]
                eval_pid, eval_ids = upload(admin, "evaluation", held_out)
                print(f"k=0: {demo} on {args.eval} images ...", flush=True)
                outcomes.append(Outcome(0, "-", 0, **scored(admin, eval_pid, eval_ids, held_out, None, judge),
                                        training_seconds=None, model_version=demo))
                runs = [(k, selection, seed) for k in ks if k for selection in selections
                        for seed in (range(args.seeds) if selection == "random" and k == smallest else [0])
                        if selection == "random" or seed == 0]
                for k, selection, seed in runs:
                    print(f"k={k} {selection} seed {seed}: labeling, training for up to {args.minutes:g} min ...",
                          flush=True)
                    pid, ids = upload(admin, f"k{k}-{selection}-{seed}", pool)
                    label(admin, pid, ids, pool, k, selection, seed)
                    version, seconds = train(admin, pid, args.minutes, args.mix)
                    figures = scored(admin, eval_pid, eval_ids, held_out, version, judge)
                    outcomes.append(Outcome(k, selection, seed, **figures, training_seconds=seconds,
                                            model_version=version))
                    print("  " + aligned(outcomes[-1].cells(), WIDTHS), flush=True)
        finally:
            live.stop()

    print(aligned(HEADER, WIDTHS))
    for outcome in outcomes:
        print(aligned(outcome.cells(), WIDTHS))
    lines = target_lines(outcomes)
    print("\n".join(lines))
    if args.write_docs:
        context = (f"'{PRESET}' style, {args.eval} evaluation images, a pool of {args.pool}, training budget "
                   f"{args.minutes:g} min, mix {args.mix or 'none'}, {args.threads} threads"
                   + (", rows merged with the classical detector's" if args.with_classical else "") + "; "
                   + "; ".join(lines))
        write_section(DOCS_HEADING, [markdown_table(HEADER, [o.cells() for o in outcomes], align="rllrrrrrrl")],
                      context, args.docs)


if __name__ == "__main__":
    main()
