"""Decode benchmark: a 12 MP JPEG decoded in full and resized, against decoded at reduced scale and resized,
against the int8 forward pass that follows it.

    .venv/bin/python bench/decode.py [--runs 15] [--width 4000 --height 3000] [--quality 92] [--model resnet18-fast]

The image is a synthetic field drawn at the full size (a camera's texture, not an upscaled blur), as
JPEG. Every way ends with `--model`'s input: `full` is the plain way (`cv2.IMREAD_COLOR`, then
`INTER_AREA`), `reduced` is `prepare_image` (what a pre-label without refinement decodes), `refined` is
`prepare_image(refine=True)` (the photo kept large enough to move rows onto its plants, what a
default predict decodes). The model's network then runs in ONNX Runtime int8 (bench/runtimes.py) on
the prepared input: decoding must stay below that forward pass, or a faster network would only wait
for the decoder. All are timed alternately, so a drift in the machine's speed falls on each alike.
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
from runtimes import networks, onnx_sessions  # bench/runtimes.py

from rowdetr.data.synthetic import generate
from rowdetr.inference import decode_image, decode_reduced, encode_image, prepare_image, reduction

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
    parser.add_argument("--model", default="resnet18-fast", help="the network whose int8 forward pass decoding "
                        "must stay below (bench/runtimes.py's names: demo, resnet18-fast, resnet18)")
    parser.add_argument("--threads", type=int, default=2, help="ONNX Runtime's threads")
    add_docs_arguments(parser)
    args = parser.parse_args()

    _, raw, config, version = networks(args.model)
    int8 = onnx_sessions(args.model, raw, config, version, args.threads)[1]
    input_size = (config.input_width, config.input_height)
    data = encode_image(generate("easy", 3002, (args.width, args.height)).image, ".jpg", args.quality)
    min_side = max(input_size)
    denominator = reduction(args.width, args.height, min_side)
    reduced_shape = decode_reduced(data, min_side)[0].shape
    refined_shape = prepare_image(data, input_size, refine=True).evidence.pixels.shape
    pixels = prepare_image(data, input_size).pixels[None]

    ms = alternating_ms({
        "full": lambda: prepare_image(decode_image(data), input_size),
        "reduced": lambda: prepare_image(data, input_size),
        "refined": lambda: prepare_image(data, input_size, refine=True),
        "int8": lambda: int8.run_network(pixels),
    }, args.runs)
    megapixels = args.width * args.height / 1e6
    settings = f"{cv2.getNumThreads()} OpenCV threads, OpenCV {cv2.__version__}, ONNX Runtime {args.threads} threads"
    image = (f"{args.width}x{args.height} ({megapixels:.0f} MP) JPEG, quality {args.quality}, "
             f"{len(data) / 2**20:.1f} MiB -> {args.model} input {input_size[0]}x{input_size[1]}")
    table = markdown_table(
        ["step", "decoded at", "ms", "vs full decode", f"vs {args.model} int8 forward"],
        [["full decode (IMREAD_COLOR) + resize", f"{args.width}x{args.height}", f"{ms['full']:.1f}", "1.00x",
          f"{ms['full'] / ms['int8']:.2f}x"],
         [f"reduced decode (IMREAD_REDUCED_COLOR_{denominator}) + resize", f"{reduced_shape[1]}x{reduced_shape[0]}",
          f"{ms['reduced']:.1f}", f"{ms['full'] / ms['reduced']:.2f}x faster", f"{ms['reduced'] / ms['int8']:.2f}x"],
         ["decode for refinement + resize", f"{refined_shape[1]}x{refined_shape[0]}", f"{ms['refined']:.1f}",
          f"{ms['full'] / ms['refined']:.2f}x faster", f"{ms['refined'] / ms['int8']:.2f}x"],
         [f"{args.model} forward, ONNX Runtime int8", f"{input_size[0]}x{input_size[1]}", f"{ms['int8']:.1f}", "-",
          "1.00x"]],
        align="llrrr")
    print(f"{platform.machine()}, {os.cpu_count()} CPUs, {settings}, {time.strftime('%Y-%m-%d')}; "
          f"{args.runs} runs, medians")
    print(f"{image}\n")
    print("\n".join(table))
    verdict = "met" if ms["reduced"] < ms["int8"] else "MISSED"
    print(f"\ntarget: the reduced decode + resize ({ms['reduced']:.1f} ms) below {args.model}'s int8 forward "
          f"({ms['int8']:.1f} ms): {verdict}")
    if args.write_docs:
        write_section(DOCS_HEADING, [table], f"{settings}; {image}; {args.runs} runs, medians", args.docs)


if __name__ == "__main__":
    main()
