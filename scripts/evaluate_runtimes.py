"""Accuracy of every runtime against eager fp32 torch on held-out `mixed` fields; print the table.

    .venv/bin/python scripts/evaluate_runtimes.py [--model CHECKPOINT] [--count 200] [--out runs/eval]
                                                  [--threads 2] [--calibration 64]

The images are scripts/evaluate_presets.py's held-out `mixed` set (seed 3000000, written by `rowdetr synth`,
reused when it is there), so the fp32 row is that script's `mixed` row. Every runtime predicts the network's
own rows (`--no-refine`, threshold 0.5: what that table scores) and is scored with `rowdetr eval`'s metrics;
the int8 file is quantized from the checkpoint as `--runtime onnx-int8` does, calibrated on its own seeds.
The issue's bound: paper F1 within 1 point and LPD within 0.2 % of the width of fp32's. OUT/runtimes.json
keeps the figures, which bench/model.py shows beside its timings.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from evaluate_presets import synthesize  # this folder is first on sys.path

from rowdetr.data.labels import read_label_dir
from rowdetr.inference import ModelImage, Predictor
from rowdetr.metrics import MetricsReport, evaluate
from rowdetr.metrics.rows import eval_image
from rowdetr.predict_files import prediction_labels
from rowdetr.predictors import ONNX, ONNX_INT8, load_predictor
from rowdetr.weights import default_checkpoint

THRESHOLD = 0.5  # `rowdetr predict`'s default, which the presets table scores
F1_BOUND = 0.01  # one point of the paper's F1
LPD_BOUND = 0.002  # 0.2 % of the image width
EAGER, CHANNELS_LAST, BF16 = "torch fp32", "torch channels-last", "torch bf16 autocast"
RUNTIMES = (EAGER, CHANNELS_LAST, BF16, "onnx fp32", "onnx int8")


class ChannelsLastPredictor(Predictor):
    """The torch network with its activations stored channels-last (NHWC), which oneDNN's convolutions prefer."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.model = self.model.to(memory_format=torch.channels_last)

    def _to_tensor(self, images: list[ModelImage]) -> torch.Tensor:
        return super()._to_tensor(images).contiguous(memory_format=torch.channels_last)


class AutocastPredictor(Predictor):
    """The torch network under CPU bf16 autocast: matrix products and convolutions in bf16, the rest fp32."""

    def _forward(self, images, intermediates):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return super()._forward(images, intermediates)


def load(runtime: str, checkpoint: Path, threads: int) -> Predictor:
    if runtime == EAGER:
        return Predictor.from_checkpoint(checkpoint)
    if runtime == CHANNELS_LAST:
        return ChannelsLastPredictor.from_checkpoint(checkpoint)
    if runtime == BF16:
        return AutocastPredictor.from_checkpoint(checkpoint)
    return load_predictor(checkpoint, runtime=ONNX if runtime == "onnx fp32" else ONNX_INT8, threads=threads)


def score(predictor: Predictor, folder: Path) -> MetricsReport:
    """The network's rows on every held-out image, scored against the ground truth."""
    truth = read_label_dir(folder / "data" / "labels")
    images = [folder / "data" / "images" / f"{img_id}.jpg" for img_id in truth]
    predictions = predictor.predict_batch(images, threshold=THRESHOLD, batch_size=8)
    return evaluate([eval_image(gt, prediction_labels(img_id, prediction))
                     for (img_id, (_, gt)), prediction in zip(truth.items(), predictions, strict=True)])


def figures(report: MetricsReport) -> dict[str, float]:
    return {"f1": report.tusimple_rowdetr.f1, "lpd_fraction": report.lpd.lpd_fraction, "lpd_px": report.lpd.lpd_px,
            "crda": report.crda.crda}


def table(results: dict[str, dict[str, float]]) -> list[str]:
    reference = results[EAGER]
    lines = ["| runtime | F1 (paper's) | Δ F1 (points) | LPD % W | Δ LPD (% W) | CRDA | within bound |",
             "|---|---:|---:|---:|---:|---:|---|"]
    for runtime, figure in results.items():
        f1_delta, lpd_delta = figure["f1"] - reference["f1"], figure["lpd_fraction"] - reference["lpd_fraction"]
        within = abs(f1_delta) <= F1_BOUND and abs(lpd_delta) <= LPD_BOUND
        lines.append(f"| {runtime} | {figure['f1']:.3f} | {100 * f1_delta:+.2f} | {100 * figure['lpd_fraction']:.2f} "
                     f"| {100 * lpd_delta:+.3f} | {figure['crda']:.3f} | {'yes' if within else 'NO'} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=None, help="checkpoint (default: the shipped demo model)")
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--out", type=Path, default=Path("runs/eval"))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--only", default=",".join(RUNTIMES), help=f"some of: {', '.join(RUNTIMES)}")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    checkpoint = args.model or default_checkpoint()
    chosen = [EAGER, *(name for name in args.only.split(",") if name != EAGER)]
    unknown = sorted(set(chosen) - set(RUNTIMES))
    if unknown:
        parser.error(f"--only: unknown runtime(s) {', '.join(unknown)}; choose from {', '.join(RUNTIMES)}")
    folder = args.out / "mixed"
    synthesize(folder, "mixed", args.count)
    found = len(read_label_dir(folder / "data" / "labels"))
    if found != args.count:
        parser.error(f"--out {args.out}: holds {found} held-out images, not --count {args.count}; choose another --out")
    results = {}
    for runtime in chosen:
        results[runtime] = figures(score(load(runtime, checkpoint, args.threads), folder))
        print(f"{runtime}: F1 {results[runtime]['f1']:.4f}, LPD {100 * results[runtime]['lpd_fraction']:.3f} % W",
              flush=True)
    model_version = Predictor.from_checkpoint(checkpoint).model_version
    lines = table(results)
    print(f"{model_version}, {args.count} held-out mixed images, network rows at threshold {THRESHOLD}; bound: "
          f"|Δ F1| <= {100 * F1_BOUND:.0f} point, |Δ LPD| <= {100 * LPD_BOUND:.1f} % W")
    print("\n".join(lines))
    written = args.out / "runtimes.json"
    written.write_text(json.dumps({"model_version": model_version, "images": args.count, "runtimes": results},
                                  indent=2))
    print(f"wrote {written}")


if __name__ == "__main__":
    main()
