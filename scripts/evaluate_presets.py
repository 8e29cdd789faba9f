"""Evaluate a checkpoint on held-out synthetic images of every preset; print the README tables.

    .venv/bin/python scripts/evaluate_presets.py [--model CHECKPOINT] [--count 200] [--out runs/eval]

For each preset: `rowdetr synth` (seed 3000000: never used for training or validation), then
`rowdetr predict --no-refine` (the network's own rows), then `rowdetr eval`, exactly the commands a
user would run; the metrics JSON of each preset is kept in OUT/<preset>/pred/metrics.json.

Then the ablation on the held-out style suite (`heldout`: generator settings outside every range
the training presets draw from, never used to train) and on `mixed`: the network alone, with its
rows refined on the plants, with the field prior too, merged with the classical detector's rows, and
the classical detector, each scored with CRDA and the paper's F1.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import cv2

from rowdetr.cli import main as rowdetr
from rowdetr.data.labels import read_labels
from rowdetr.visualize import GROUND_TRUTH, draw_rows, tile

HELD_OUT_SEED = 3_000_000
PRESETS = ("easy", "curved", "weedy", "mixed")
ABLATION_PRESETS = ("heldout", "mixed")
# name → the `rowdetr predict` options that make it (the network's model is added to all but the classical)
ABLATION = {
    "network": ("--no-refine",),
    "+ refinement": ("--refine",),
    "+ refinement + field prior": ("--refine", "--field-prior"),
    "+ refinement + classical rows": ("--refine", "--with-classical"),
    "+ refinement + classical rows + field prior": ("--refine", "--with-classical", "--field-prior"),
    "classical": ("--model", "classical"),
}


def run(*args: str) -> None:
    if rowdetr(list(args)) != 0:
        raise SystemExit(f"rowdetr {' '.join(args)} failed")


def prediction_gallery(folder: Path, destination: Path, count: int = 6, predictions: str = "pred") -> None:
    """Held-out images with the ground truth (thin white) under the predictions (with scores)."""
    cells = []
    for label_path in sorted((folder / "data" / "labels").glob("*.json"))[:count]:
        image = cv2.cvtColor(cv2.imread(str(folder / "data" / "images" / f"{label_path.stem}.jpg")), cv2.COLOR_BGR2RGB)
        truth = read_labels(label_path)
        pred = read_labels(folder / predictions / "labels" / label_path.name)
        drawn = draw_rows(image, [r.points for r in truth.rows], color=GROUND_TRUTH, thickness=1, endpoint_radius=2)
        drawn = draw_rows(drawn, [r.points for r in pred.rows], thickness=2, scores=[r.score for r in pred.rows])
        cells.append(cv2.resize(drawn, (480, 288), interpolation=cv2.INTER_AREA))
    destination.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(destination), cv2.cvtColor(tile(cells, 2), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 82])


def synthesize(folder: Path, preset: str, count: int) -> None:
    if not (folder / "data" / "labels").is_dir():
        run("synth", "--preset", preset, "--count", str(count), "--seed", str(HELD_OUT_SEED),
            "--size", "640x384", "--out", str(folder / "data"))


def predict_and_score(folder: Path, name: str, options: list[str]) -> dict:
    """`rowdetr predict` with `options` into folder/name, then `rowdetr eval`: the metrics."""
    out = folder / name
    run("predict", str(folder / "data" / "images"), "--out", str(out), "--no-overlays", *options)
    run("eval", "--gt", str(folder / "data" / "labels"), "--pred", str(out / "labels"),
        "--json", str(out / "metrics.json"))
    return json.loads((out / "metrics.json").read_text())


def ablation_table(out: Path, count: int, model: list[str]) -> str:
    lines = ["| method | " + " | ".join(f"{p} CRDA | {p} F1 (paper's)" for p in ABLATION_PRESETS) + " |",
             "|---|" + "---|---|" * len(ABLATION_PRESETS)]
    scores = {}
    for preset in ABLATION_PRESETS:
        folder = out / preset
        synthesize(folder, preset, count)
        for name, options in ABLATION.items():
            slug = "ablation-" + re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")
            chosen = list(options) if name == "classical" else [*options, *model]
            scores[preset, name] = predict_and_score(folder, slug, chosen)
    for name in ABLATION:
        cells = [f"{scores[p, name]['crda']['crda']:.3f} | {scores[p, name]['tusimple_rowdetr']['f1']:.3f}"
                 for p in ABLATION_PRESETS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="checkpoint (default: the shipped demo model)")
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--out", default="runs/eval")
    parser.add_argument("--gallery", help="also write a picture of predictions on held-out mixed images here")
    parser.add_argument("--heldout-gallery", help="also write a picture of predictions on held-out style images here")
    parser.add_argument("--no-ablation", action="store_true", help="only the per-preset table")
    args = parser.parse_args()
    out = Path(args.out)
    model = ["--model", args.model] if args.model else []
    results = {}
    for preset in PRESETS:
        folder = out / preset
        synthesize(folder, preset, args.count)
        results[preset] = predict_and_score(folder, "pred", [*model, "--no-refine"])  # the network's own rows

    lines = [
        "| preset | TuSimple F1 | TuSimple acc | FPR | FNR | F1 (paper's) | LPD px | LPD % W | lpd_rowdetr "
        "| MPD | CRDA |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for preset, m in results.items():
        t, r = m["tusimple"], m["tusimple_rowdetr"]
        lines.append(
            f"| {preset} | {t['f1']:.3f} | {t['accuracy']:.3f} | {t['fpr']:.3f} | {t['fnr']:.3f} | {r['f1']:.3f} | "
            f"{m['lpd']['lpd_px']:.1f} | {100 * m['lpd']['lpd_fraction']:.2f} | {m['lpd_rowdetr']['lpd']:.3f} | "
            f"{m['mpd']['mpd']:.4f} | {m['crda']['crda']:.3f} |"
        )
    if args.gallery:
        prediction_gallery(out / "mixed", Path(args.gallery))
    table = "\n".join(lines)
    (out / "table.md").write_text(table + "\n")
    print(table)
    if not args.no_ablation:
        ablation = ablation_table(out, args.count, model)
        (out / "ablation.md").write_text(ablation + "\n")
        print()
        print(ablation)
        if args.heldout_gallery:
            prediction_gallery(out / "heldout", Path(args.heldout_gallery),
                               predictions="ablation-refinement-field-prior")


if __name__ == "__main__":
    main()
