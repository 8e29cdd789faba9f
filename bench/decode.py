"""Decode benchmark: a 12 MP JPEG decoded in full and resized, against decoded at reduced scale and resized.

    .venv/bin/python bench/decode.py [--runs 15] [--width 4000 --height 3000] [--quality 92]

The image is a synthetic field drawn at the full size (a camera's texture, not an upscaled blur), as
JPEG. Both ways end with the model's input (the demo checkpoint's size): `full` is the plain way
(`cv2.IMREAD_COLOR`, then `INTER_AREA`), `reduced` is `Predictor.prepare`. The
two are timed alternately, so a drift in the machine's speed falls on both.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable

import cv2
from report import add_docs_arguments, markdown_table, write_section  # bench/report.py (this folder is on sys.path)

from rowdetr.data.synthetic import generate
from rowdetr.inference import Predictor, decode_image, decode_reduced, encode_image, prepare_image, reduction
from rowdetr.weights import default_checkpoint

DOCS_HEADING = "Decoding large photos: `bench/decode.py`"  # its section of docs/benchmarks.md


def alternating_ms(fns: dict[str, Callable[[], object]], runs: int, warmup: int = 2) -> dict[str, float]:
    """Median milliseconds of each function, the functions called in turn `runs` times after a warm-up."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(runs):
        for name, fn in fns.items():
            began = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - began) * 1000)
    return {name: statistics.median(values) for name, values in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--width", type=int, default=4000)
    parser.add_argument("--height", type=int, default=3000)
    parser.add_argument("--quality", type=int, default=92)
    add_docs_arguments(parser)
    args = parser.parse_args()

    input_size = Predictor.from_checkpoint(default_checkpoint()).input_size
    data = encode_image(generate("easy", 3002, (args.width, args.height)).image, ".jpg", args.quality)
    min_side = max(input_size)
    denominator = reduction(args.width, args.height, min_side)
    reduced_shape = decode_reduced(data, min_side)[0].shape

    def full() -> object:
        return prepare_image(decode_image(data), input_size)

    def reduced() -> object:
        return prepare_image(data, input_size)

    ms = alternating_ms({"full": full, "reduced": reduced}, args.runs)
    megapixels = args.width * args.height / 1e6
    settings = f"{cv2.getNumThreads()} OpenCV threads, OpenCV {cv2.__version__}"
    image = (f"{args.width}x{args.height} ({megapixels:.0f} MP) JPEG, quality {args.quality}, "
             f"{len(data) / 2**20:.1f} MiB -> model input {input_size[0]}x{input_size[1]}")
    table = markdown_table(
        ["decode + resize", "decoded at", "ms", "vs full"],
        [["full (IMREAD_COLOR)", f"{args.width}x{args.height}", f"{ms['full']:.1f}", "1.00x"],
         [f"reduced (IMREAD_REDUCED_COLOR_{denominator})", f"{reduced_shape[1]}x{reduced_shape[0]}",
          f"{ms['reduced']:.1f}", f"{ms['full'] / ms['reduced']:.2f}x faster"]],
        align="llrr")
    print(f"{platform.machine()}, {os.cpu_count()} CPUs, {settings}, {time.strftime('%Y-%m-%d')}; "
          f"{args.runs} runs, medians")
    print(f"{image}\n")
    print("\n".join(table))
    if args.write_docs:
        write_section(DOCS_HEADING, [table], f"{settings}; {image}; {args.runs} runs, medians", args.docs)


if __name__ == "__main__":
    main()
