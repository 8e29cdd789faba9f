"""Evaluate a checkpoint on held-out synthetic images of every preset; print the README table.

    .venv/bin/python scripts/evaluate_presets.py [--model CHECKPOINT] [--count 200] [--out runs/eval]

For each preset: `rowdetr synth` (seed 3000000: never used for training or validation), then
`rowdetr predict`, then `rowdetr eval`, exactly the commands a user would run; the metrics
JSON of each preset is kept in OUT/<preset>/metrics.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2

from rowdetr.cli import main as rowdetr
from rowdetr.data.labels import read_labels
from rowdetr.visualize import GROUND_TRUTH, draw_rows, tile

HELD_OUT_SEED = 3_000_000
PRESETS = ("easy", "curved", "weedy", "mixed")


def run(*args: str) -> None:
    if rowdetr(list(args)) != 0:
        raise SystemExit(f"rowdetr {' '.join(args)} failed")


def prediction_gallery(folder: Path, destination: Path, count: int = 6) -> None:
    """Held-out images with the ground truth (thin white) under the predictions (with scores)."""
    cells = []
    for label_path in sorted((folder / "data" / "labels").glob("*.json"))[:count]:
        image = cv2.cvtColor(cv2.imread(str(folder / "data" / "images" / f"{label_path.stem}.jpg")), cv2.COLOR_BGR2RGB)
        truth = read_labels(label_path)
        pred = read_labels(folder / "pred" / "labels" / label_path.name)
        drawn = draw_rows(image, [r.points for r in truth.rows], color=GROUND_TRUTH, thickness=1, endpoint_radius=2)
        drawn = draw_rows(drawn, [r.points for r in pred.rows], thickness=2, scores=[r.score for r in pred.rows])
        cells.append(cv2.resize(drawn, (480, 288), interpolation=cv2.INTER_AREA))
    destination.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(destination), cv2.cvtColor(tile(cells, 2), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 82])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="checkpoint (default: the shipped demo model)")
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--out", default="runs/eval")
    parser.add_argument("--gallery", help="also write a picture of predictions on held-out mixed images here")
    args = parser.parse_args()
    out = Path(args.out)
    results = {}
    for preset in PRESETS:
        folder = out / preset
        if not (folder / "data" / "labels").is_dir():
            run("synth", "--preset", preset, "--count", str(args.count), "--seed", str(HELD_OUT_SEED),
                "--size", "640x384", "--out", str(folder / "data"))
        model = ["--model", args.model] if args.model else []
        run("predict", str(folder / "data" / "images"), "--out", str(folder / "pred"), "--no-overlays", *model)
        run("eval", "--gt", str(folder / "data" / "labels"), "--pred", str(folder / "pred" / "labels"),
            "--json", str(folder / "metrics.json"))
        results[preset] = json.loads((folder / "metrics.json").read_text())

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


if __name__ == "__main__":
    main()
