"""Inspect benchmark: one image's rerun recording with M = 100 queries and every attention point.

    .venv/bin/python bench/inspect_recording.py [--runs 10] [--threads 2] [--presets fast,full]

For each preset (untrained weights: size and speed do not depend on them), at 640x384:
- `predict ms`: the predict call the server makes, `Predictor.predict(image, intermediates=True)`
  (decode, resize, forward, row extraction, intermediates to numpy), median of `--runs`;
- `build ms`: turning that prediction into the .rrd bytes (`recording_bytes`: JPEG, curves, every
  attention point, blueprint), median of `--runs`;
- `size MB`: the recording's size.
Targets (issue 6): size < 3 MB, build < 1.5 x predict.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run as a script from anywhere

import argparse  # noqa: E402

from report import add_docs_arguments, markdown_table, write_section  # noqa: E402  (bench/report.py)
from timing import median_ms  # noqa: E402  (bench/timing.py)

SIZE_TARGET_MB = 3.0
RATIO_TARGET = 1.5
DOCS_HEADING = "Inspection recordings: `bench/inspect_recording.py`"  # its section of docs/benchmarks.md




def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--presets", default="fast,full")
    add_docs_arguments(parser)
    args = parser.parse_args()

    import torch

    from rowdetr.data.synthetic import generate
    from rowdetr.inference import Predictor, decode_image, encode_image
    from rowdetr.inspect.frames import InspectFrame
    from rowdetr.inspect.recording import recording_bytes
    from rowdetr.model import build_model, get_config
    from rowdetr.model.fusion import fuse_for_inference

    torch.set_num_threads(args.threads)
    data = encode_image(generate("mixed", 5, (640, 384)).image)  # as the server has it: the stored file's bytes
    rows = []
    for preset in args.presets.split(","):
        torch.manual_seed(0)
        config = get_config(preset)
        predictor = Predictor(fuse_for_inference(build_model(config).eval()), config, f"untrained-{preset}")
        prediction = predictor.predict(data, 0.5, intermediates=True)
        image = decode_image(data)
        frame = InspectFrame("bench", image, prediction)
        weights = prediction.intermediates.attention_weights
        predict_ms = median_ms(lambda p=predictor: p.predict(data, 0.5, intermediates=True), args.runs)
        build_ms = median_ms(lambda frame=frame: recording_bytes(frame), args.runs)
        size_mb = len(recording_bytes(frame)) / 1e6
        rows.append((preset, weights.shape, predict_ms, build_ms, size_mb))

    context = f"threads {args.threads}, runs {args.runs}, 640x384, untrained weights"
    cells = []
    failed = False
    for preset, (M, heads, L, P), predict_ms, build_ms, size_mb in rows:
        ratio = build_ms / predict_ms
        ok_ratio, ok_size = ratio < RATIO_TARGET, size_mb < SIZE_TARGET_MB
        failed |= not (ok_ratio and ok_size)
        cells.append([preset, str(M), f"{M * heads * L * P} ({M}x{heads}x{L}x{P})", f"{predict_ms:.0f}",
                      f"{build_ms:.0f}", f"{ratio:.2f} {'ok' if ok_ratio else 'MISSED'}",
                      f"{size_mb:.2f} {'ok' if ok_size else 'MISSED'}"])
    table = markdown_table(["preset", "M", "attention points", "predict ms", "build ms",
                            f"build / predict (< {RATIO_TARGET})", f"size MB (< {SIZE_TARGET_MB:g})"], cells)
    print(context)
    print("\n".join(table))
    if args.write_docs:
        write_section(DOCS_HEADING, [table], context, args.docs)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
