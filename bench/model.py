"""Model benchmark: parameters, batch-1 latency and peak memory per backbone, beside the paper's.

    .venv/bin/python bench/model.py [--runs 20] [--threads 2] [--only resnet18,demo]

Each model is measured in its own subprocess, so peak resident memory is that model's alone:
`peak RSS − RSS after imports` (the interpreter with torch loaded). Latency is the median of
`--runs` timed forward passes after warm-up, at a fixed thread count, for the backbone alone
and for the whole model (`overhead` = whole / backbone − 1: what the encoder and decoder add).
Every model is measured as `Predictor` runs it: BatchNorm folded and RepVGG blocks re-parameterized
(`fuse_for_inference`). `NAME` rows use the paper's sizes (preset "full"), `NAME-fast` rows the
"fast" preset's slimmer encoder and decoder. The demo row runs the real `Predictor` (resize, forward,
row extraction) on 8 held-out synthetic `mixed` images (a run predicts all 8; the table gives ms per image)
three ways, taking turns run by run: the network's rows alone,
refined on the plants (`refined ms`, what `rowdetr predict` and the server run by default), and
refined with the optional field prior too (`+prior ms`).

The second table (`bench/runtimes.py`, `--runtimes`) runs each of the demo, `resnet18-fast` and `resnet18`
networks in every runtime (eager fp32, channels-last, bf16 autocast, ONNX Runtime fp32 and int8) at batch 1
and 8, with the speed-up over eager fp32 first, how much of the machine's measured peak each runtime
reaches (bench/peak.py) and, for the demo model, the accuracy change that scripts/evaluate_runtimes.py
measured (`--accuracy`, its JSON; '-' where it measured none).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

# bench/report.py, bench/runtimes.py and bench/timing.py (this folder is first on sys.path)
import runtimes
from peak import measure_peaks
from report import ROOT, add_docs_arguments, aligned, markdown_table, write_section
from timing import interleaved_median_ms, median_ms

MODELS = ("resnet18", "resnet18-fast", "resnet34", "resnet34-fast", "resnet50", "resnet50-fast", "demo")
PAPER = {"resnet18": "31 M, 6.7 ms (RTX 4090 FP32)"}
DOCS_HEADING = "Model latency and size: `bench/model.py`"  # its section of docs/benchmarks.md
PRINT_WIDTHS = ("<14", ">8", ">8", ">9", ">9", ">8", ">8", ">8", ">8", ">9", ">10")  # every column but the paper's
DOCS_HEADER = ("model", "input", "params (M)", "backbone params (M)", "backbone ms", "model ms", "predict ms",
               "refined ms", "+prior ms", "encoder+decoder overhead", "extra RSS MB", "paper")
# The demo's predicts run over this many `mixed` images: refinement's work grows with the rows an image has.
PREDICT_IMAGES = 8
HELD_OUT_SEED = 3_000_000  # the held-out seeds of scripts/evaluate_presets.py, never trained on
REFINE_TARGET = 0.30  # refinement and the field prior may add this much to a demo predict


@dataclass
class Measurement:
    name: str
    input_size: str
    params_total: int
    params_backbone: int
    backbone_ms: float
    model_ms: float
    predict_ms: float | None
    extra_rss_mb: float
    refined_ms: float | None = None  # with rows refined on the plants (the default)
    prior_ms: float | None = None  # refined, and the field prior applied

    @property
    def overhead(self) -> float:
        return self.model_ms / self.backbone_ms - 1

    def cells(self) -> list[str]:
        """The table's row for this model, one string per `DOCS_HEADER` column."""
        predict, refined, prior = (f"{ms:.1f}" if ms is not None else "-"
                                   for ms in (self.predict_ms, self.refined_ms, self.prior_ms))
        return [self.name, self.input_size, f"{self.params_total / 1e6:.2f}", f"{self.params_backbone / 1e6:.2f}",
                f"{self.backbone_ms:.1f}", f"{self.model_ms:.1f}", predict, refined, prior, f"{self.overhead:+.0%}",
                f"{self.extra_rss_mb:.0f}", PAPER.get(self.name, "")]


def rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0




def measure(name: str, runs: int, threads: int) -> Measurement:
    import torch

    torch.set_num_threads(threads)
    from rowdetr.model import build_model, count_parameters, get_config
    from rowdetr.model.fusion import fuse_for_inference

    baseline = rss_mb()
    predict_ms = refined_ms = prior_ms = None
    if name == "demo":
        from rowdetr.data.synthetic import generate
        from rowdetr.inference import Predictor
        from rowdetr.weights import default_checkpoint

        predictors = [Predictor.from_checkpoint(default_checkpoint(), refine=refine, field_prior=prior)
                      for refine, prior in ((False, False), (True, False), (True, True))]
        model, config = predictors[0].model, predictors[0].config
        images = [generate("mixed", HELD_OUT_SEED + i, (640, 384)).image for i in range(PREDICT_IMAGES)]
        predict_ms, refined_ms, prior_ms = (ms / len(images) for ms in interleaved_median_ms(
            [lambda p=predictor: [p.predict(image) for image in images] for predictor in predictors], runs))
    else:
        backbone, _, variant = name.partition("-")
        config = get_config(variant or "full", backbone=backbone)
        model = fuse_for_inference(build_model(config).eval())
    x = torch.randn(1, 3, config.input_height, config.input_width)
    with torch.inference_mode():
        backbone_ms = median_ms(lambda: model.backbone(x), runs)
        model_ms = median_ms(lambda: model(x), runs)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return Measurement(
        name=name,
        input_size=f"{config.input_width}x{config.input_height}",
        params_total=count_parameters(model),
        params_backbone=count_parameters(model.backbone),
        backbone_ms=backbone_ms,
        model_ms=model_ms,
        predict_ms=predict_ms,
        extra_rss_mb=peak - baseline,
        refined_ms=refined_ms,
        prior_ms=prior_ms,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--only", default=",".join(MODELS))
    parser.add_argument("--runtimes", default=",".join(runtimes.MODELS),
                        help="models whose network runs in every runtime, the second table ('' for none)")
    parser.add_argument("--batches", default="1,8", help="batch sizes of the runtime table")
    parser.add_argument("--accuracy", type=Path, default=ROOT / "runs" / "eval" / "runtimes.json",
                        help="scripts/evaluate_runtimes.py's figures for the accuracy columns")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # internal: measure one model, print JSON
    parser.add_argument("--one-runtimes", help=argparse.SUPPRESS)  # internal: one model's runtimes, JSON
    add_docs_arguments(parser)
    args = parser.parse_args()
    batches = [int(batch) for batch in args.batches.split(",")]
    if args.one:
        print(json.dumps(asdict(measure(args.one, args.runs, args.threads))))
        return
    if args.one_runtimes:
        timings = runtimes.measure_runtimes(args.one_runtimes, args.runs, args.threads, batches)
        print(json.dumps([asdict(timing) for timing in timings]))
        return

    rows = []
    for name in filter(None, args.only.split(",")):
        done = subprocess.run([sys.executable, __file__, "--one", name, "--runs", str(args.runs),
                               "--threads", str(args.threads)], capture_output=True, text=True, check=True)
        rows.append(Measurement(**json.loads(done.stdout.strip().splitlines()[-1])))
    timings = []
    for name in filter(None, args.runtimes.split(",")):
        done = subprocess.run([sys.executable, __file__, "--one-runtimes", name, "--runs", str(args.runs),
                               "--threads", str(args.threads), "--batches", args.batches],
                              capture_output=True, text=True, check=True)
        timings += [runtimes.RuntimeTiming(**timing) for timing in json.loads(done.stdout.strip().splitlines()[-1])]
    accuracy = json.loads(args.accuracy.read_text()) if args.accuracy.is_file() else None
    peaks = measure_peaks(args.threads) if timings else None

    context = f"batch 1, {args.threads} threads, median of {args.runs} runs, fp32 eager, fused for inference, CPU"
    print(context)
    header = (f"{'model':<14} {'input':>8} {'params':>8} {'backbone':>9} {'backbone':>9} {'model':>8} "
              f"{'predict':>8} {'refined':>8} {'+prior':>8} {'overhead':>9} {'extra RSS':>10}  paper")
    print(header)
    print(f"{'':<14} {'':>8} {'(M)':>8} {'params(M)':>9} {'(ms)':>9} {'(ms)':>8} {'(ms)':>8} {'(ms)':>8} {'(ms)':>8} "
          f"{'(ratio)':>9} "
          f"{'(MB)':>10}")
    for m in rows:
        *measured, paper = m.cells()
        print(f"{aligned(measured, PRINT_WIDTHS)}  {paper}")
    print("targets: overhead <= +30 % of the backbone's latency; demo predict <= 300 MB extra RSS; "
          f"refinement + field prior <= +{REFINE_TARGET:.0%} of a demo predict")
    for m in rows:
        if m.predict_ms is None:
            continue
        for what, ms in (("refinement", m.refined_ms), ("refinement + field prior", m.prior_ms)):
            added = ms / m.predict_ms - 1
            verdict = "met" if added <= REFINE_TARGET else "MISSED"
            print(f"{m.name}: {what} {ms:.1f} ms against {m.predict_ms:.1f} ms: {added:+.0%} ({verdict})")
    fast = [m for m in rows if m.name.endswith("-fast")]
    if fast:
        worst = max(fast, key=lambda m: m.overhead)
        print(f"worst '-fast' overhead: {worst.name} {worst.overhead:+.0%} "
              f"({'meets' if worst.overhead <= 0.30 else 'misses'} the +30 % target)")
    if timings:
        print()
        print(f"every runtime: network only (uint8 images in, curves and scores out), {args.threads} threads, "
              f"median of {args.runs} interleaved runs; speed-up over eager fp32 at the same batch")
        runtimes.print_table(timings, accuracy, peaks)
        print("\n".join(runtimes.target_lines(timings)))
    if args.write_docs:
        import torch  # noqa: F401  (the measurements ran in subprocesses: the docs' line names this torch's version)

        tables = [markdown_table(DOCS_HEADER, [m.cells() for m in rows], align="llrrrrrrrrl")] if rows else []
        if timings:
            tables.append(markdown_table(runtimes.HEADER, runtimes.table_cells(timings, accuracy, peaks),
                                         align="lrlrrrrrr"))
            context += "; runtime table: " + runtimes.peak_line(peaks, timings)
        write_section(DOCS_HEADING, tables, context, args.docs)


if __name__ == "__main__":
    main()
