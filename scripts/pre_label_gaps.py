"""Where along a row the pre-labels miss the truth, by the effort bench's own measure.

    .venv/bin/python scripts/pre_label_gaps.py [--preset mixed] [--count 20] [--no-refine]

For held-out images (the seeds bench/effort.py uses), each truth row (at 0.4 x plant height, fitted as
the editor stores rows) is paired with the predicted row nearest it (median horizontal gap), and the
horizontal gaps along the truth are summarized: the largest gap over the whole row and over its inner
80 %, how much of the row the prediction reaches, and where along the row the largest gap lies. It says
whether correcting a pre-label is a matter of its ends or of its whole course.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

from effort import HELD_OUT_SEED, IMAGE_SIZE  # noqa: E402  (bench/effort.py)
from effort_plans import Reference, horizontal_gaps  # noqa: E402

from rowdetr.data.synthetic import generate  # noqa: E402
from rowdetr.geometry import RowCurve  # noqa: E402
from rowdetr.predictors import load_predictor  # noqa: E402

TOLERANCE_PX = 4.0  # the effort bench aims within its 5 px tolerance less a 1 px margin
TRUTH_HEIGHT = 0.4  # of the plants' height, as bench/effort.py's default


def row_gaps(preset: str, count: int, refine: bool) -> list[dict]:
    width, height = IMAGE_SIZE
    predictor = load_predictor(None, refine=refine)
    found = []
    for seed in range(HELD_OUT_SEED, HELD_OUT_SEED + count):
        sample = generate(preset, seed, IMAGE_SIZE)
        truths = sample.rows_at_height(TRUTH_HEIGHT * sample.scene.plant_height_m)
        refs = [Reference.of(truth, width, height) for truth in truths]
        curves = [RowCurve(coeffs=row.coeffs, width=width, height=height)
                  for row in predictor.predict(sample.image, threshold=0.5).rows]
        if not curves:
            continue
        for ref in refs:
            per_curve = [horizontal_gaps(curve, ref.samples) for curve in curves]
            best = int(np.argmin([np.median(g) for g in per_curve]))
            gaps, n = per_curve[best], len(ref.samples)
            reaches = np.isfinite(curves[best].x_at_y(ref.samples[:, 1])).any(axis=1)
            found.append({"max": gaps.max(), "inner": gaps[n // 10: n - n // 10].max(), "median": np.median(gaps),
                          "covered": reaches.mean(), "worst_at": int(np.argmax(gaps)) / (n - 1)})
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="mixed")
    parser.add_argument("--count", type=int, default=20)
    parser.add_argument("--no-refine", action="store_true")
    args = parser.parse_args()
    rows = row_gaps(args.preset, args.count, refine=not args.no_refine)
    column = {key: np.array([row[key] for row in rows]) for key in rows[0]}
    print(f"{args.preset}, {args.count} held-out images, {len(rows)} truth rows, "
          f"{'unrefined' if args.no_refine else 'refined'} pre-labels at threshold 0.5")
    print("| measure | median | share within 4 px |")
    print("|---|---:|---:|")
    for key, name in (("max", "largest gap along the row"), ("inner", "largest gap, inner 80 %"),
                      ("median", "median gap")):
        print(f"| {name} | {np.median(column[key]):.1f} px | {(column[key] <= TOLERANCE_PX).mean():.0%} |")
    print(f"| share of the row the pre-label reaches | {np.median(column['covered']):.0%} | "
          f"fully: {(column['covered'] >= 0.999).mean():.0%} |")
    bins = np.histogram(column["worst_at"], bins=5, range=(0, 1))[0]
    print("largest gap, by position along the row (camera end first, fifths):", " ".join(map(str, bins)))


if __name__ == "__main__":
    main()
