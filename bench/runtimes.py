"""One model's network in every runtime, side by side: bench/model.py's runtime table.

Each runtime computes what the exported graph computes, uint8 RGB images in, curves and scores out, so the
figures compare like with like: eager fp32 torch, torch with channels-last activations, torch under CPU
bf16 autocast, ONNX Runtime fp32 and ONNX Runtime int8 (`rowdetr.quantize`). The runtimes take turns,
`RUNS_PER_TURN` timed runs each after an untimed one (`interleaved_median_ms`), so a busy machine slows all
of them alike and each is timed as it runs in a loop of its own. Random networks (the `resnet18`
rows) are quantized on a few calibration images: their int8 timing is real, their rows mean nothing.
Where the CPU has no native bf16 (bench/peak.py finds its matrix product emulated), bf16 autocast is not
timed: a full-size network would take minutes a pass, and the table says why the row is empty.
Each row also says how much of the machine it uses: the network's GFLOP per image over its time, against
the peak a large matrix product reaches in that runtime's precision (bench/peak.py).
"""

from __future__ import annotations

import atexit
import copy
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from peak import Peaks
from report import aligned
from timing import interleaved_median_ms

EAGER, CHANNELS_LAST, BF16, ORT_FP32, ORT_INT8 = ("eager fp32", "channels-last", "bf16 autocast", "ORT fp32",
                                                  "ORT int8")
RUNTIMES = (EAGER, CHANNELS_LAST, BF16, ORT_FP32, ORT_INT8)
#: scripts/evaluate_runtimes.py's names for the same runtimes (its JSON gives the accuracy columns)
EVALUATED_AS = {EAGER: "torch fp32", CHANNELS_LAST: "torch channels-last", BF16: "torch bf16 autocast",
                ORT_FP32: "onnx fp32", ORT_INT8: "onnx int8"}
MODELS = ("demo", "resnet18-fast", "resnet18")
TARGET_MS = {"demo": 4.0, "resnet18-fast": 35.0, "resnet18": 60.0}  # batch 1, per image, the targets
THROUGHPUT_TARGET = 2.5  # pre-labeling with int8 against eager fp32, both at the largest batch measured
RUNS_PER_TURN = 5  # a runtime's runs in a row: a robot's loop runs one network, not five in turn
BENCH_CALIBRATION = 8  # images: the int8 file's speed does not depend on how well it was calibrated
HEADER = ("model", "batch", "runtime", "speed-up", "ms / image", "GFLOP/s", "of peak", "Δ F1 (points)",
          "Δ LPD (% W)")
PRINT_WIDTHS = ("<14", ">5", "<14", ">8", ">10", ">8", ">8", ">13", ">11")


@dataclass
class RuntimeTiming:
    model: str
    model_version: str
    batch: int
    runtime: str
    ms_per_image: float | None  # None: not timed (bf16 where the CPU only emulates it)
    gflop_per_image: float = 0.0  # convolutions and matrix products, as torch counts them


def networks(name: str):
    """The model's fused network for torch, its raw (unfused) copy for export, its config and version."""
    from rowdetr.model import build_model, get_config
    from rowdetr.model.fusion import fuse_for_inference

    if name == "demo":
        from rowdetr.checkpoint import load_checkpoint
        from rowdetr.weights import default_checkpoint

        loaded = load_checkpoint(default_checkpoint())
        raw, config, version = loaded.model.eval(), loaded.config, loaded.model_version
    else:
        backbone, _, variant = name.partition("-")
        config = get_config(variant or "full", backbone=backbone)
        raw, version = build_model(config).eval(), f"{name}-random"
    return fuse_for_inference(copy.deepcopy(raw)).eval(), raw, config, version


def field_batch(batch: int, config):
    """`batch` synthetic fields at the model's input size, (B, H, W, 3) RGB uint8."""
    import numpy as np

    from rowdetr.data.synthetic import generate
    from rowdetr.inference import prepare_image

    size = (config.input_width, config.input_height)
    return np.stack([prepare_image(generate("mixed", seed, (640, 384)).image, size).pixels for seed in range(batch)])


def onnx_sessions(name: str, raw, config, version: str, threads: int) -> list:
    """ONNX Runtime predictors of the network exported in fp32 and quantized to int8, in that order, timed
    through `run_network` as the predictor runs it (a batch split between its lanes). The demo checkpoint's
    files go to the library's cache folder (`$ROWDETR_CACHE_DIR`), so a rerun starts at once."""
    from rowdetr.onnx_export import cached_export, export_model
    from rowdetr.onnx_predictor import OnnxPredictor
    from rowdetr.quantize import cached_quantized, quantize_file
    from rowdetr.weights import default_checkpoint

    def sessions(paths: list[Path]) -> list:
        return [OnnxPredictor.load(path, threads, int8=index == 1) for index, path in enumerate(paths)]

    if name == "demo":
        return sessions([cached_export(default_checkpoint()),
                         cached_quantized(default_checkpoint(), BENCH_CALIBRATION)])
    # the files stay until the process ends: a predictor's lanes load theirs on its first batch
    scratch = Path(tempfile.mkdtemp(prefix="bench-runtimes-"))
    atexit.register(shutil.rmtree, scratch, ignore_errors=True)
    fp32_path = export_model(copy.deepcopy(raw), config, version, scratch / "fp32.onnx").path
    return sessions([fp32_path, quantize_file(fp32_path, scratch / "int8.onnx", BENCH_CALIBRATION).path])


def measure_runtimes(name: str, runs: int, threads: int, batches: list[int]) -> list[RuntimeTiming]:
    """Every runtime of model `name` at each batch size, per image."""
    import torch
    from peak import bf16_is_native, network_gflop

    from rowdetr.model import normalize_images

    torch.set_num_threads(threads)
    fused, raw, config, version = networks(name)
    channels_last = copy.deepcopy(fused).to(memory_format=torch.channels_last)
    time_bf16 = bf16_is_native(threads)
    sessions = onnx_sessions(name, raw, config, version, threads)
    timings = []
    for batch in batches:
        pixels = field_batch(batch, config)
        planar = torch.from_numpy(pixels).permute(0, 3, 1, 2).contiguous()  # NCHW, as eager torch is benchmarked
        interleaved = planar.contiguous(memory_format=torch.channels_last)

        def bf16_forward(planar=planar):
            with torch.autocast("cpu", dtype=torch.bfloat16):
                return fused(normalize_images(planar))

        calls: list[Callable[[], object]] = [
            lambda planar=planar: fused(normalize_images(planar)),
            lambda interleaved=interleaved: channels_last(normalize_images(interleaved)),
            bf16_forward,
            *(lambda session=session, pixels=pixels: session.run_network(pixels) for session in sessions)]
        timed = [runtime for runtime in RUNTIMES if time_bf16 or runtime != BF16]
        with torch.inference_mode():
            gflop = network_gflop(fused, normalize_images(planar))
            medians = dict(zip(timed, interleaved_median_ms(
                [call for runtime, call in zip(RUNTIMES, calls, strict=True) if runtime in timed], runs, warmup=2,
                block=RUNS_PER_TURN),
                strict=True))
        timings += [RuntimeTiming(name, version, batch, runtime,
                                  medians[runtime] / batch if runtime in medians else None, gflop)
                    for runtime in RUNTIMES]
    return timings


def accuracy_cells(timing: RuntimeTiming, accuracy: dict | None) -> tuple[str, str]:
    """Δ F1 and Δ LPD against eager fp32 from scripts/evaluate_runtimes.py's JSON, '-' where it has none."""
    if accuracy is None or accuracy.get("model_version") != timing.model_version:
        return "-", "-"
    results = accuracy["runtimes"]
    figures, reference = results.get(EVALUATED_AS[timing.runtime]), results.get(EVALUATED_AS[EAGER])
    if figures is None or reference is None:
        return "-", "-"
    return (f"{100 * (figures['f1'] - reference['f1']):+.2f}",
            f"{100 * (figures['lpd_fraction'] - reference['lpd_fraction']):+.3f}")


def speed_cells(timing: RuntimeTiming, eager_ms: float, peaks: Peaks) -> list[str]:
    """Speed-up over eager fp32, ms per image, achieved GFLOP/s and its share of the precision's peak."""
    if timing.ms_per_image is None:
        return ["-", "emulated", "-", "-"]
    achieved = timing.gflop_per_image / (timing.ms_per_image / 1000)
    return [f"{eager_ms / timing.ms_per_image:.2f}x", f"{timing.ms_per_image:.1f}", f"{achieved:.0f}",
            f"{achieved / peaks.for_runtime(timing.runtime):.0%}"]


def table_cells(timings: list[RuntimeTiming], accuracy: dict | None, peaks: Peaks) -> list[list[str]]:
    """One row per (model, batch, runtime), `HEADER`'s columns; speed-up over eager fp32 at the same batch."""
    eager = {(t.model, t.batch): t.ms_per_image for t in timings if t.runtime == EAGER}
    return [[t.model, str(t.batch), t.runtime, *speed_cells(t, eager[t.model, t.batch], peaks),
             *accuracy_cells(t, accuracy)] for t in timings]


def peak_line(peaks: Peaks, timings: list[RuntimeTiming]) -> str:
    """The machine's measured peaks and each model's work per image, the table's reference figures."""
    work = {t.model: t.gflop_per_image for t in timings}
    return (f"peak of a large matrix product: fp32 {peaks.fp32:.0f}, bf16 {peaks.bf16:.1f}, int8 {peaks.int8:.0f} "
            "GFLOP/s; work per image: " + ", ".join(f"{model} {gflop:.2f} GFLOP" for model, gflop in work.items()))


def print_table(timings: list[RuntimeTiming], accuracy: dict | None, peaks: Peaks) -> None:
    print(peak_line(peaks, timings))
    print(aligned(HEADER, PRINT_WIDTHS))
    for cells in table_cells(timings, accuracy, peaks):
        print(aligned(cells, PRINT_WIDTHS))


def target_lines(timings: list[RuntimeTiming]) -> list[str]:
    """Each model's fastest runtime at batch 1 against its target."""
    lines = []
    for model, target in TARGET_MS.items():
        single = [t for t in timings if t.model == model and t.batch == 1 and t.ms_per_image is not None]
        if not single:
            continue
        best = min(single, key=lambda t: t.ms_per_image)
        verdict = "met" if best.ms_per_image <= target else "MISSED"
        lines.append(f"{model}: target <= {target:g} ms at batch 1; fastest {best.runtime} {best.ms_per_image:.1f} ms "
                     f"({verdict})")
    return lines + throughput_lines(timings)


def throughput_lines(timings: list[RuntimeTiming]) -> list[str]:
    """Pre-labeling's rate with int8 against eager fp32, per model, at the largest batch both were timed at
    (a pre-label job runs the network in batches)."""
    lines = []
    for model in MODELS:
        timed = {(t.batch, t.runtime): t.ms_per_image for t in timings if t.model == model and t.ms_per_image}
        batches = [batch for batch, runtime in timed if runtime == ORT_INT8 and (batch, EAGER) in timed]
        if not batches:
            continue
        batch = max(batches)
        int8_rate, eager_rate = 1000 / timed[batch, ORT_INT8], 1000 / timed[batch, EAGER]
        ratio = int8_rate / eager_rate
        verdict = "met" if ratio >= THROUGHPUT_TARGET else "MISSED"
        lines.append(f"{model}: pre-label throughput at batch {batch}, ORT int8 {int8_rate:.1f} against eager fp32 "
                     f"{eager_rate:.1f} images/s: {ratio:.2f}x (target >= {THROUGHPUT_TARGET:g}x, {verdict})")
    return lines
