"""bench/gpu.py on a machine without CUDA: it says so and exits 2; its arguments are checked by name; its
table's speed-ups are against eager fp32 of the same batch."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "bench" / "gpu.py"
sys.path.insert(0, str(ROOT / "bench"))

import gpu  # noqa: E402  (bench/gpu.py)


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=120)


def test_without_cuda_it_says_so_and_exits_2():
    import torch

    assert not torch.cuda.is_available(), "this test is for the CPU-only machines the tests run on"
    done = run("--batches", "1,8")
    assert done.returncode == gpu.NO_CUDA_STATUS
    assert "needs a CUDA GPU" in done.stderr and torch.__version__ in done.stderr
    assert done.stdout == ""


@pytest.mark.parametrize(("args", "named"), [
    (["--batches", "0"], "--batches"),
    (["--batches", "1,x"], "--batches"),
    (["--modes", "fp8"], "--modes"),
    (["--model", "huge"], "--model"),
    (["--runs", "0"], "--runs"),
])
def test_bad_arguments_are_refused_naming_the_option(args, named):
    done = run(*args)
    assert done.returncode == 2
    assert named in done.stderr
    assert "needs a CUDA GPU" not in done.stderr, "arguments are checked before anything else"


def test_the_table_compares_every_mode_with_eager_fp32_of_its_batch():
    timings = [gpu.Timing("fp32", 1, 6.0), gpu.Timing("fp16", 1, 3.0), gpu.Timing("graphs", 1, 1.5),
               gpu.Timing("fp32", 64, 128.0), gpu.Timing("fp16", 64, 32.0)]
    rows = gpu.table(timings)
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in rows[2:]]
    body = {(mode, batch): rest for mode, batch, *rest in cells}  # ms, images/s, speed-up, paper
    assert body[("fp16", "1")][2] == "2.00x"
    assert body[("graphs", "1")][2] == "4.00x"
    assert body[("fp16", "64")][1] == "2000"
    assert body[("fp16", "64")][2] == "4.00x"
    assert body[("fp32", "1")][3] == str(gpu.PAPER_MS)
    lines = gpu.target_lines(timings)
    assert lines == ["batch 1, fp16 paths: 1.50 ms (target <= 2.0 ms on an H100): met",
                     "batched: 2000 images/s (target >= 2000): met"]
