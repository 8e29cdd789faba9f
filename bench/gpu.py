"""GPU latency and throughput of the paper-size model, beside the paper's 6.7 ms (RTX 4090, FP32).

    .venv/bin/python bench/gpu.py [--model full] [--batches 1,64] [--runs 50] [--modes fp32,fp16,compile,graphs]

On a CUDA machine it builds RowDetr[resnet18] at 640x384 (`--model full`, or `fast`), folds it for
inference as `Predictor` does, and times the network's forward pass (no pre- or post-processing) for
each batch size in four ways, taking turns run by run:

- `fp32`: eager, TF32 off;
- `fp16`: eager under `torch.autocast(float16)`;
- `compile`: fp16, `torch.compile(mode="max-autotune-no-cudagraphs")`;
- `graphs`: fp16, the forward captured once in a CUDA graph and replayed (inputs copied in place).

Each timing is the median of `--runs` calls, synchronized with CUDA events. The table gives ms per
batch, images per second and the speed-up over eager fp32; targets on an H100: batch 1 fp16 at most
2 ms, batched at least 2000 images/s. Without CUDA it says so and exits with status 2.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections.abc import Callable
from dataclasses import dataclass

from report import add_docs_arguments, markdown_table, write_section

MODES = ("fp32", "fp16", "compile", "graphs")
PAPER_MS = 6.7  # RowDetr[resnet18], batch 1, RTX 4090, FP32
TARGET_BATCH1_FP16_MS = 2.0
TARGET_IMAGES_PER_S = 2000.0
DOCS_HEADING = "GPU: `bench/gpu.py`"
NO_CUDA_STATUS = 2


@dataclass
class Timing:
    mode: str
    batch: int
    ms: float

    @property
    def images_per_s(self) -> float:
        return self.batch / self.ms * 1000


def parse_list(text: str, allowed: tuple[str, ...] | None = None, what: str = "value") -> list[str]:
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"no {what} given")
    if allowed is not None:
        unknown = [item for item in items if item not in allowed]
        if unknown:
            raise argparse.ArgumentTypeError(f"unknown {what} {', '.join(unknown)}; choose from {', '.join(allowed)}")
    return items


def batch_sizes(text: str) -> list[int]:
    sizes = []
    for item in parse_list(text, what="batch size"):
        if not item.isdigit() or int(item) < 1:
            raise argparse.ArgumentTypeError(f"batch size {item!r} is not a whole number of at least 1")
        sizes.append(int(item))
    return sizes


def arguments(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", choices=("full", "fast"), default="full", help="the config preset (resnet18)")
    parser.add_argument("--batches", type=batch_sizes, default=[1, 64], help="comma-separated batch sizes")
    parser.add_argument("--modes", type=lambda text: parse_list(text, MODES, "mode"), default=list(MODES))
    parser.add_argument("--runs", type=int, default=50)
    add_docs_arguments(parser)
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error("--runs: must be at least 1")
    return args


def cuda_timed_ms(fn: Callable[[], object], runs: int, warmup: int = 10) -> float:
    """Median milliseconds of `fn()` on the GPU, each call between two CUDA events."""
    import torch

    for _ in range(warmup):
        fn()
    torch.cuda.synchronize()
    times = []
    for _ in range(runs):
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        fn()
        end.record()
        end.synchronize()
        times.append(start.elapsed_time(end))
    return statistics.median(times)


def runners(model, batch: int, height: int, width: int, modes: list[str]) -> dict[str, Callable[[], object]]:
    """One callable per mode, each running the network on a batch already on the GPU."""
    import torch

    images = torch.randn(batch, 3, height, width, device="cuda")
    def network(x):
        return model(x).curves  # a tensor, as a compiled or captured graph returns

    def half(fn):
        def run():
            with torch.autocast("cuda", dtype=torch.float16):
                return fn(images)

        return run

    made: dict[str, Callable[[], object]] = {}
    for mode in modes:
        if mode == "fp32":
            made[mode] = lambda: network(images)
        elif mode == "fp16":
            made[mode] = half(network)
        elif mode == "compile":
            made[mode] = half(torch.compile(network, mode="max-autotune-no-cudagraphs"))
        elif mode == "graphs":
            static_input = images.clone()
            stream = torch.cuda.Stream()
            stream.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(stream), torch.autocast("cuda", dtype=torch.float16):
                for _ in range(3):  # warm-up on a side stream, as capture requires
                    network(static_input)
            torch.cuda.current_stream().wait_stream(stream)
            graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(graph), torch.autocast("cuda", dtype=torch.float16):
                network(static_input)

            def replay(graph=graph, static_input=static_input):
                static_input.copy_(images)
                graph.replay()

            made[mode] = replay
    return made


def measure(args: argparse.Namespace) -> tuple[list[Timing], str]:
    import torch

    from rowdetr.model import build_model, get_config
    from rowdetr.model.fusion import fuse_for_inference

    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    config = get_config(args.model, backbone="resnet18")
    model = fuse_for_inference(build_model(config).eval()).cuda()
    timings = []
    with torch.inference_mode():
        for batch in args.batches:
            calls = runners(model, batch, config.input_height, config.input_width, args.modes)
            # taking turns: a clock or thermal drift reaches every mode alike
            samples: dict[str, list[float]] = {mode: [] for mode in calls}
            for _ in range(3):
                for mode, call in calls.items():
                    samples[mode].append(cuda_timed_ms(call, max(1, args.runs // 3)))
            timings += [Timing(mode, batch, statistics.median(ms)) for mode, ms in samples.items()]
    device = f"{torch.cuda.get_device_name()}, torch {torch.__version__}, {config.input_width}x{config.input_height}"
    return timings, device


def table(timings: list[Timing]) -> list[str]:
    eager = {t.batch: t.ms for t in timings if t.mode == "fp32"}
    cells = []
    for t in timings:
        speedup = f"{eager[t.batch] / t.ms:.2f}x" if t.batch in eager else "-"
        paper = f"{PAPER_MS}" if t.batch == 1 and t.mode == "fp32" else ""
        cells.append([t.mode, str(t.batch), f"{t.ms:.2f}", f"{t.images_per_s:.0f}", speedup, paper])
    return markdown_table(["mode", "batch", "ms / batch", "images/s", "vs eager fp32", "paper ms (4090 fp32)"],
                          cells, align="lrrrrr")


def target_lines(timings: list[Timing]) -> list[str]:
    batch1 = [t.ms for t in timings if t.batch == 1 and t.mode != "fp32"]
    best_rate = max((t.images_per_s for t in timings if t.batch > 1), default=None)
    lines = []
    if batch1:
        lines.append(f"batch 1, fp16 paths: {min(batch1):.2f} ms (target <= {TARGET_BATCH1_FP16_MS} ms on an H100): "
                     f"{'met' if min(batch1) <= TARGET_BATCH1_FP16_MS else 'NOT met'}")
    if best_rate is not None:
        lines.append(f"batched: {best_rate:.0f} images/s (target >= {TARGET_IMAGES_PER_S:.0f}): "
                     f"{'met' if best_rate >= TARGET_IMAGES_PER_S else 'NOT met'}")
    return lines


def main(argv: list[str] | None = None) -> int:
    args = arguments(argv)
    import torch

    if not torch.cuda.is_available():
        print(f"bench/gpu.py needs a CUDA GPU: torch {torch.__version__} sees none "
              f"(a CPU-only torch, or no driver). Run it on a CUDA machine.", file=sys.stderr)
        return NO_CUDA_STATUS
    timings, device = measure(args)
    rows = table(timings)
    caption = f"{device}; median of {args.runs} forward passes per mode and batch"
    print(caption)
    print()
    print("\n".join(rows))
    for line in target_lines(timings):
        print(line)
    if args.write_docs:
        write_section(DOCS_HEADING, [rows], caption, args.docs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
