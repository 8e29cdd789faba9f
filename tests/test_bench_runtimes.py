"""bench/model.py's runtime table: its target lines judge each model's fastest batch-1 runtime and
pre-labeling's int8 rate against eager fp32 at the largest batch both ran."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

import runtimes  # noqa: E402  (bench/runtimes.py)
from runtimes import EAGER, ORT_FP32, ORT_INT8, RuntimeTiming  # noqa: E402


def timing(model: str, batch: int, runtime: str, ms: float | None) -> RuntimeTiming:
    return RuntimeTiming(model, "v", batch, runtime, ms)


def test_throughput_is_int8_against_eager_at_the_largest_batch_both_ran():
    timings = [timing("resnet18", 1, EAGER, 400.0), timing("resnet18", 1, ORT_INT8, 200.0),
               timing("resnet18", 8, EAGER, 450.0), timing("resnet18", 8, ORT_INT8, 150.0),
               timing("resnet18", 16, ORT_INT8, 140.0),  # no eager run at 16: not compared
               timing("demo", 8, EAGER, 16.0), timing("demo", 8, ORT_INT8, 8.0), timing("demo", 8, ORT_FP32, 4.0)]
    lines = runtimes.throughput_lines(timings)
    assert lines == [
        "demo: pre-label throughput at batch 8, ORT int8 125.0 against eager fp32 62.5 images/s: 2.00x "
        "(target >= 2.5x, MISSED)",
        "resnet18: pre-label throughput at batch 8, ORT int8 6.7 against eager fp32 2.2 images/s: 3.00x "
        "(target >= 2.5x, met)",
    ]
    assert lines[1] in runtimes.target_lines(timings)


def test_a_model_without_an_int8_run_gets_no_throughput_line():
    assert runtimes.throughput_lines([timing("demo", 8, EAGER, 16.0), timing("demo", 8, ORT_INT8, None)]) == []


def test_each_runtime_is_timed_in_turns_of_runs_in_a_row_after_an_untimed_one():
    """A runtime's timed runs follow its own untimed run, never another runtime's, so what one leaves behind
    (cold caches, threads still busy) is not charged to the next; the turns still alternate against drift."""
    from timing import interleaved_median_ms

    calls: list[str] = []
    medians = interleaved_median_ms([lambda: calls.append("a"), lambda: calls.append("b")], runs=4, warmup=1,
                                    block=2)
    assert calls == ["a", "b"] + ["a"] * 3 + ["b"] * 3 + ["a"] * 3 + ["b"] * 3
    assert len(medians) == 2
