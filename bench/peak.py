"""How far a runtime is from the machine: the network's GFLOP per image against the cores' measured peak.

The peak is what a large matrix product reaches on this machine at the benchmark's thread count, in each
precision the runtimes use: fp32 the faster of torch's product and ONNX Runtime's (torch's MKL takes a
slower path on AMD CPUs than ONNX Runtime's own kernels, which the fp32 runtimes reach), bf16 through
torch, int8 through ONNX Runtime's integer matrix product (the kernels its quantized convolutions share).
A network's work is counted by torch's own `FlopCounterMode` (convolutions and matrix products: the
sampling steps of deformable attention and of the PolySampler add memory traffic, not FLOPs), so
`achieved GFLOP/s / peak` says how much of the machine a runtime uses and what is left to win.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

from timing import median_ms

PEAK_SIZE = 2048  # a square product this large keeps every core's vector units busy
PROBE_SIZE = 256  # tried first: where a precision is emulated, not native, PEAK_SIZE would take minutes
EMULATED = 8.0  # a precision this many times slower than fp32 at PROBE_SIZE is emulated: timed at PROBE_SIZE


@dataclass
class Peaks:
    """Measured GFLOP/s (int8: giga multiply-adds × 2 per second) of a large matrix product, per precision."""
    fp32: float
    bf16: float
    int8: float

    def for_runtime(self, runtime: str) -> float:
        if "int8" in runtime:
            return self.int8
        if "bf16" in runtime:
            return self.bf16
        return self.fp32


def network_gflop(network, images) -> float:
    """GFLOP of one forward pass over `images` (a float batch), per image, as torch counts them."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        network(images)
    return counter.get_total_flops() / 1e9 / images.shape[0]


def torch_product_ms(dtype, size: int, runs: int, warmup: int = 3) -> float:
    import torch

    a, b = torch.randn(size, size).to(dtype), torch.randn(size, size).to(dtype)
    return median_ms(lambda: torch.mm(a, b), runs, warmup)


def bf16_is_native(threads: int, runs: int = 3) -> bool:
    """Whether torch's bf16 matrix product runs on the CPU's own instructions rather than emulation."""
    import torch

    torch.set_num_threads(threads)
    return (torch_product_ms(torch.bfloat16, PROBE_SIZE, runs)
            <= EMULATED * torch_product_ms(torch.float32, PROBE_SIZE, runs))


def torch_peak(dtype, threads: int, runs: int) -> float:
    """GFLOP/s of a PEAK_SIZE product in `dtype`, or of a PROBE_SIZE one where `dtype` is emulated."""
    import torch

    torch.set_num_threads(threads)
    probe_ms = torch_product_ms(dtype, PROBE_SIZE, runs)
    if probe_ms > EMULATED * torch_product_ms(torch.float32, PROBE_SIZE, runs):
        return 2 * PROBE_SIZE**3 / (probe_ms / 1000) / 1e9
    return 2 * PEAK_SIZE**3 / (torch_product_ms(dtype, PEAK_SIZE, runs) / 1000) / 1e9


def ort_peak(precision: str, threads: int, runs: int) -> float:
    """ONNX Runtime's matrix product in "fp32" (MatMul) or "int8" (uint8 × int8 MatMulInteger, the product its
    QDQ convolutions run on)."""
    import numpy as np
    import onnx
    from onnx import TensorProto, helper

    from rowdetr.onnx_predictor import cpu_session

    rng = np.random.default_rng(0)
    if precision == "int8":
        op, a_type, b_type, out_type = "MatMulInteger", TensorProto.UINT8, TensorProto.INT8, TensorProto.INT32
        feeds = {"a": rng.integers(0, 255, (PEAK_SIZE, PEAK_SIZE), dtype=np.uint8),
                 "b": rng.integers(-127, 127, (PEAK_SIZE, PEAK_SIZE), dtype=np.int8)}
    else:
        op, a_type, b_type, out_type = "MatMul", TensorProto.FLOAT, TensorProto.FLOAT, TensorProto.FLOAT
        feeds = {name: rng.standard_normal((PEAK_SIZE, PEAK_SIZE), dtype=np.float32) for name in ("a", "b")}
    graph = helper.make_graph(
        [helper.make_node(op, ["a", "b"], ["c"])], "peak",
        [helper.make_tensor_value_info("a", a_type, [PEAK_SIZE, PEAK_SIZE]),
         helper.make_tensor_value_info("b", b_type, [PEAK_SIZE, PEAK_SIZE])],
        [helper.make_tensor_value_info("c", out_type, [PEAK_SIZE, PEAK_SIZE])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    with tempfile.TemporaryDirectory(prefix="bench-peak-") as scratch:
        path = Path(scratch) / "matmul.onnx"
        onnx.save(model, path)
        session = cpu_session(path, threads)
    ms = median_ms(lambda: session.run(None, feeds), runs)
    return 2 * PEAK_SIZE**3 / (ms / 1000) / 1e9


def measure_peaks(threads: int, runs: int = 10) -> Peaks:
    import torch

    fp32 = max(torch_peak(torch.float32, threads, runs), ort_peak("fp32", threads, runs))
    return Peaks(fp32=fp32, bf16=torch_peak(torch.bfloat16, threads, runs), int8=ort_peak("int8", threads, runs))

