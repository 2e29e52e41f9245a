"""Timing helpers of the benchmark suite: repeated, interleaved measurements and their median / min / max.

Every figure of the suite is a list of repeated measurements summarised as median, min and max. Cases that
are compared with each other are measured interleaved (``measure_interleaved``): round r runs every case
once, in an order rotated by r, so that a slow spell of a shared machine hits all of them alike.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def summarize(values) -> dict:
    """{"median", "min", "max", "n"} of a non-empty sequence of numbers (units are the caller's)."""
    arr = np.asarray(list(values), dtype=np.float64)
    if arr.size == 0:
        raise ValueError("summarize: no measurements (repeats must be >= 1)")
    return {
        "median": float(np.median(arr)),
        "min": float(arr.min()),
        "max": float(arr.max()),
        "n": int(arr.size),
    }


def scaled(stats: dict, factor: float) -> dict:
    """A summary with median, min and max multiplied by ``factor`` (e.g. per batch -> per crop)."""
    out = dict(stats)
    for key in ("median", "min", "max"):
        out[key] = stats[key] * factor
    return out


def inverted(stats: dict, numerator: float) -> dict:
    """numerator / x of a summary (e.g. ms per item -> items per s); min and max swap places."""
    return {
        "median": numerator / stats["median"],
        "min": numerator / stats["max"],
        "max": numerator / stats["min"],
        "n": stats["n"],
    }


def time_ms(fn: Callable[[], object]) -> float:
    """Wall-clock milliseconds of one call of ``fn``."""
    start = time.perf_counter()
    fn()
    return (time.perf_counter() - start) * 1e3


def measure_interleaved(
    cases: dict[str, Callable[[], object]], repeats: int, warmup: int = 1
) -> dict[str, list[float]]:
    """Milliseconds per call of every case, ``repeats`` rounds after ``warmup`` untimed rounds.

    Round r runs the cases in the order rotated by r (case i first in round i), so that no case always runs
    right after the same other one.
    """
    if repeats < 1 or warmup < 0:
        raise ValueError(f"measure_interleaved: need repeats >= 1 and warmup >= 0, got {repeats}, {warmup}")
    names = list(cases)
    for _ in range(warmup):
        for name in names:
            cases[name]()
    times: dict[str, list[float]] = {name: [] for name in names}
    for r in range(repeats):
        shift = r % len(names)
        for name in names[shift:] + names[:shift]:
            times[name].append(time_ms(cases[name]))
    return times


def ratio(numerator: dict, denominator: dict) -> float:
    """Ratio of two summaries' medians."""
    return float(numerator["median"] / denominator["median"])
