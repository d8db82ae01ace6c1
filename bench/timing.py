"""Timing helpers shared by the benchmarks: medians and p99 of many short calls."""

from __future__ import annotations

import gc
import time

import numpy as np


def time_calls(fn, args_list, repeats: int = 1, warmup: int = 200) -> np.ndarray:
    """Per-call wall times (seconds) of fn(*args) over args_list (cycled `repeats` times).

    GC is paused while timing so a collection does not land in one sample.
    """
    n = len(args_list)
    for i in range(min(warmup, n * repeats)):
        fn(*args_list[i % n])
    samples = np.empty(n * repeats)
    clock = time.perf_counter_ns
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        for k in range(n * repeats):
            args = args_list[k % n]
            t0 = clock()
            fn(*args)
            samples[k] = clock() - t0
    finally:
        if was_enabled:
            gc.enable()
    return samples * 1e-9


def summary_us(samples_s: np.ndarray, baseline_s: np.ndarray | None = None) -> dict:
    """{"median", "p99", "unit": "us", "baseline_median"} from per-call samples in seconds."""
    out = {
        "median": float(np.median(samples_s) * 1e6),
        "p99": float(np.percentile(samples_s, 99) * 1e6),
        "unit": "us",
        "baseline_median": None,
    }
    if baseline_s is not None:
        out["baseline_median"] = float(np.median(baseline_s) * 1e6)
    return out
