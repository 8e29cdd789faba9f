"""bench/scale.py's arithmetic, on samples shaped like a Ray pipeline's (its images come back a block at a time),
and its argument checks. The benchmark itself is run by hand: it takes minutes of both cores."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

import scale  # noqa: E402  (bench/scale.py)
from scale import PipelineRun, Sample, Throughput, bracketed, middle_rate, parse_args, quarter_growth  # noqa: E402


def blocks(landings: list[tuple[float, int]], mb: list[float] | None = None) -> list[Sample]:
    """Samples at the given (seconds, images written so far), with the given resident MB (driver only)."""
    mb = mb or [100.0] * len(landings)
    return [Sample(seconds, done, driver, 0.0) for (seconds, done), driver in zip(landings, mb, strict=True)]


def test_the_rate_is_timed_between_blocks_leaving_the_start_up_out():
    # 10 s of start-up, then a block of 32 every second, the last 4 images at 14.5 s.
    samples = blocks([(0.0, 0), (5.0, 0), (10.0, 32), (11.0, 64), (12.0, 96), (13.0, 128), (14.0, 160),
                      (14.5, 164)])
    # A quarter of 164 is first reached at 11 s (64 written), three quarters at 13 s (128).
    assert middle_rate(samples) == pytest.approx(32.0)
    assert middle_rate(samples) > 164 / 14.5 * 2, "far above the end-to-end rate, which counts the start-up"


def test_a_run_that_came_back_in_one_block_is_refused_rather_than_timed():
    with pytest.raises(ValueError, match="too few blocks"):
        middle_rate(blocks([(0.0, 0), (3.0, 0), (4.0, 32)]))


def test_memory_growth_compares_the_last_quarter_of_writing_with_the_first():
    writing = [(2.0 + t, 8 * t) for t in range(1, 9)]
    flat = blocks([(0.0, 0), (1.0, 0), *writing], [50.0, 300.0, *[1000.0] * 8])
    assert quarter_growth(flat, lambda s: s.driver_mb) == pytest.approx(0.0), \
        "the actors loading (before the first image) is no growth"
    leaking = blocks([(0.0, 0), *writing], [50.0, *[1000.0 + 50 * k for k in range(8)]])
    growth = quarter_growth(leaking, lambda s: s.driver_mb)
    assert growth > scale.MEMORY_GROWTH_TARGET, growth  # 1000 -> 1350 MB over the writing time


def run_at(rate: float) -> PipelineRun:
    """A pipeline run whose middle half went at `rate` images/s."""
    return PipelineRun(2, 100, 10.0, blocks([(0.0, 0), (1.0, 25), (1.0 + 50 / rate, 75), (10.0, 100)]))


def test_each_run_is_divided_by_the_bare_rates_around_it_and_two_actors_by_twice_that():
    # The machine slows from 40 to 30 images/s over the round: each run is judged against its own moment.
    bare = [40.0, 38.0, 36.0, 32.0, 30.0]
    assert bracketed(bare) == pytest.approx([39.0, 37.0, 34.0, 31.0])
    throughput = Throughput(bare, [70.2], [run_at(33.3)], [run_at(61.2)], [run_at(31.0)], [bracketed(bare)], None)
    ratios = throughput.ratios()
    assert ratios["parallel"] == pytest.approx(70.2 / 78.0)
    assert ratios["one"] == pytest.approx(33.3 / 37.0)
    assert ratios["two"] == pytest.approx(0.9)  # 61.2 / (2 x 34): the same run against the round's first rate: 0.78
    assert ratios["two_tasks"] == pytest.approx(0.5)


@pytest.mark.parametrize(("args", "named"), [
    (["--images", "0"], "--images"),
    (["--clients", "-2"], "--clients"),
    (["--seconds", "0"], "--seconds"),
    (["--rate-images", "many"], "--rate-images"),
])
def test_bad_arguments_are_refused_naming_the_option(args, named, capsys):
    with pytest.raises(SystemExit) as exited:
        parse_args(args)
    assert exited.value.code == 2
    assert named in capsys.readouterr().err
