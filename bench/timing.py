"""Timing shared by the benchmarks: the median of repeated calls after a warm-up."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def median_ms(fn: Callable[[], object], runs: int, warmup: int = 3) -> float:
    """Median wall time of `fn()` in milliseconds over `runs` calls, after `warmup` untimed ones."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        began = time.perf_counter()
        fn()
        times.append((time.perf_counter() - began) * 1000)
    return statistics.median(times)


def interleaved_median_ms(fns: list[Callable[[], object]], runs: int, warmup: int = 3, block: int = 1) -> list[float]:
    """Median wall time of each of `fns` in milliseconds, the calls taking turns, so that a drift in the
    machine's speed reaches every one of them alike.

    With `block` > 1 each turn is one untimed call and then `block` timed ones in a row (`runs` timed calls in
    all when `block` divides it): each is timed as it runs in a loop of its own, not with the cold caches, and
    any threads still busy, that the previous one leaves behind.
    """
    for _ in range(warmup):
        for fn in fns:
            fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(max(1, runs // block)):
        for fn, own in zip(fns, times, strict=True):
            if block > 1:
                fn()
            for _ in range(block):
                began = time.perf_counter()
                fn()
                own.append((time.perf_counter() - began) * 1000)
    return [statistics.median(own) for own in times]


class StolenTime:
    """The share of the machine's CPU time the hypervisor gave to other guests (Linux's "steal").

    A VM's speed drifts while other guests take its CPU, and a benchmark run that misses a target
    should say whether the machine was the cause: `share()` is steal over all CPU
    time since the meter was made, from /proc/stat's first line; None where there is no /proc/stat.
    """

    def __init__(self):
        self.start = self._ticks()

    @staticmethod
    def _ticks() -> tuple[int, int] | None:
        try:
            with open("/proc/stat") as stat:
                fields = [int(v) for v in stat.readline().split()[1:9]]
        except (OSError, ValueError):
            return None
        return sum(fields), fields[7]  # user nice system idle iowait irq softirq steal

    def share(self) -> float | None:
        end = self._ticks()
        if self.start is None or end is None or end[0] == self.start[0]:
            return None
        return (end[1] - self.start[1]) / (end[0] - self.start[0])


def percent(share: float | None) -> str:
    return "n/a" if share is None else f"{share * 100:.1f} %"
