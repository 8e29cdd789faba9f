"""Score the network's rows and the refined rows against the planting line and against the visible row.

    .venv/bin/python scripts/evaluate_visible_rows.py [--preset mixed] [--count 60] [--shares 0,0.4,0.6]

The generator's truth is each row's planting line on the ground. Its plants stand up to 0.2 m tall
(`plant_height_m`), so a person sees, and labels, the row's centre line higher up: the planting line
lifted by some share of the plants' height. For each share, the network's rows (`--no-refine`) and
the rows refined on the plants are scored with CRDA and the paper's F1 (held-out seeds 3000000+).
"""

from __future__ import annotations

import argparse

from rowdetr.data.synthetic import generate
from rowdetr.inference import Prediction, Predictor
from rowdetr.metrics import EvalImage, EvalRow, evaluate
from rowdetr.weights import default_checkpoint

HELD_OUT_SEED = 3_000_000


def scored(predictions: list[Prediction], truths: list[list]) -> tuple[float, float]:
    images = [EvalImage(img_id=str(i), width=p.width, height=p.height, gt=[EvalRow(points=row) for row in truth],
                        pred=[EvalRow(points=r.polyline, score=r.score, curve=r.curve(p.width, p.height))
                              for r in p.rows])
              for i, (p, truth) in enumerate(zip(predictions, truths, strict=True))]
    report = evaluate(images)
    return report.crda.crda, report.tusimple_rowdetr.f1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="mixed")
    parser.add_argument("--count", type=int, default=60)
    parser.add_argument("--shares", default="0,0.4,0.6", help="heights of the scored line, as shares of the plants'")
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


if __name__ == "__main__":
    main()
