"""Score the network's rows and the refined rows against the planting line and against the visible row.

    .venv/bin/python scripts/evaluate_visible_rows.py [--preset mixed] [--count 60] [--shares 0,0.4,0.6]
        [--picture docs/images/refinement.jpg]

The generator's truth is each row's planting line on the ground. Its plants stand up to 0.2 m tall
(`plant_height_m`), so a person sees, and labels, the row's centre line higher up: the planting line
lifted by some share of the plants' height. For each share, the network's rows (`--no-refine`) and
the rows refined on the plants are scored with CRDA and the paper's F1 (held-out seeds 3000000+).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2

from rowdetr.data.synthetic import generate
from rowdetr.inference import Prediction, Predictor
from rowdetr.metrics import EvalImage, EvalRow, evaluate
from rowdetr.visualize import draw_rows, tile
from rowdetr.weights import default_checkpoint

HELD_OUT_SEED = 3_000_000


def scored(predictions: list[Prediction], truths: list[list]) -> tuple[float, float]:
    images = [EvalImage(img_id=str(i), width=p.width, height=p.height, gt=[EvalRow(points=row) for row in truth],
                        pred=[EvalRow(points=r.polyline, score=r.score, curve=r.curve(p.width, p.height))
                              for r in p.rows])
              for i, (p, truth) in enumerate(zip(predictions, truths, strict=True))]
    report = evaluate(images)
    return report.crda.crda, report.tusimple_rowdetr.f1


def picture(predictor: Predictor, preset: str, destination: Path, size: tuple[int, int] = (1280, 768)) -> None:
    """Held-out photos, each twice: the network's rows (left) and the refined rows (right)."""
    cells = []
    for seed in (HELD_OUT_SEED, HELD_OUT_SEED + 1):
        image = generate(preset, seed, size).image
        for refine in (False, True):
            predictor.refine = refine
            rows = predictor.predict(image).rows
            drawn = draw_rows(image, [r.polyline for r in rows], thickness=3)
            cells.append(cv2.resize(drawn, (size[0] // 2, size[1] // 2), interpolation=cv2.INTER_AREA))
    destination.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(destination), cv2.cvtColor(tile(cells, 2), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="mixed")
    parser.add_argument("--count", type=int, default=60)
    parser.add_argument("--shares", default="0,0.4,0.6", help="heights of the scored line, as shares of the plants'")
    parser.add_argument("--picture", help="also draw two held-out style photos' rows before and after refinement here")
    args = parser.parse_args()
    samples = [generate(args.preset, HELD_OUT_SEED + i) for i in range(args.count)]
    predictor = Predictor.from_checkpoint(default_checkpoint())
    predictions = {}
    for refine in (False, True):
        predictor.refine = refine
        predictions[refine] = [predictor.predict(s.image) for s in samples]
    print(f"{args.preset}, {args.count} images: CRDA / paper's F1")
    print("| scored line | network | + refinement |")
    print("|---|---|---|")
    for share in (float(v) for v in args.shares.split(",")):
        truths = [s.rows_at_height(share * s.scene.plant_height_m) for s in samples]
        cells = [" / ".join(f"{v:.3f}" for v in scored(predictions[refine], truths)) for refine in (False, True)]
        name = "planting line" if share == 0 else f"{share:g} × plant height"
        print(f"| {name} | {cells[0]} | {cells[1]} |")
    if args.picture:
        picture(predictor, "heldout", Path(args.picture))


if __name__ == "__main__":
    main()
