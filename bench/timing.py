"""Timing helpers shared by the benchmarks: medians and p99 of many short calls."""

from __future__ import annotations

import time

import numpy as np

from hexa_offboard.gcpause import gc_paused


def time_calls(fn, args_list, repeats: int = 1, warmup: int = 200) -> np.ndarray:
    """Per-call wall times (seconds) of fn(*args) over args_list (cycled `repeats` times).

    GC is paused while timing so a collection does not land in one sample.
    """
    n = len(args_list)
    for i in range(min(warmup, n * repeats)):
        fn(*args_list[i % n])
    samples = np.empty(n * repeats)
    clock = time.perf_counter_ns
    with gc_paused():
        for k in range(n * repeats):
            args = args_list[k % n]
            t0 = clock()
            fn(*args)
            samples[k] = clock() - t0
    return samples * 1e-9


def time_after_sleep(fns, args_list, n: int, period: float) -> list[np.ndarray]:
    """Per-call wall times (seconds) of each fn in `fns`, every call right after its own sleep
    of `period` (as the service's tick runs after its wait), the fns alternating so that all
    see the machine at the same moments. Timer slack is set as the service sets it."""
    from hexa_offboard.offboard import _set_timer_slack

    _set_timer_slack()
    clock = time.perf_counter_ns
    samples = [np.empty(n) for _ in fns]
    with gc_paused():
        for k in range(n):
            args = args_list[k % len(args_list)]
            for fn, out in zip(fns, samples):
                time.sleep(period)
                t0 = clock()
                fn(*args)
                out[k] = clock() - t0
    return [s * 1e-9 for s in samples]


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


def _fmt(v) -> str:
    if v is None:
        return "-"
    if abs(v) >= 100:
        return f"{v:.0f}"
    return f"{v:.3g}"


def verdict(r: dict) -> str:
    """"met" / "missed" for a result with a "target" (the median must be <= it, or >= it when
    higher is better), "" without one."""
    target, value = r.get("target"), r.get("median")
    if target is None:
        return ""
    if r.get("unjudged"):  # the figure exists but does not measure what the target is about
        return r["unjudged"]
    if value is None or value != value:
        return "no figure"
    ok = value >= target if r.get("higher_is_better") else value <= target
    return "met" if ok else "missed"


def format_table(results: dict) -> str:
    """One row per benchmark: median, p99, unit, baseline median, the speed-up ratio, and for a
    figure with a target (issue 17's), the target and the verdict."""
    lines = [f"{'benchmark':48s} {'median':>9s} {'p99':>9s} {'unit':>6s} {'baseline':>9s} {'ratio':>7s} {'target':>8s} verdict"]
    for key, r in results.items():
        base = r.get("baseline_median")
        ratio = "-"
        if base and r.get("median"):
            ratio = f"{(r['median'] / base) if r.get('higher_is_better') else (base / r['median']):.1f}x"
        target = "-" if r.get("target") is None else ((">=" if r.get("higher_is_better") else "<=") + _fmt(r["target"]))
        lines.append(
            f"{key:48s} {_fmt(r.get('median')):>9s} {_fmt(r.get('p99')):>9s} {r.get('unit', ''):>6s} {_fmt(base):>9s} {ratio:>7s} {target:>8s} {verdict(r)}".rstrip()
        )
        if r.get("note"):
            lines.append(f"    {r['note']}")
    return "\n".join(lines)


def bench_main(module: str, run, doc: str | None, argv=None) -> None:
    """The `python -m bench.X [--quick] [--json]` entry point shared by every benchmark module."""
    import argparse
    import json

    p = argparse.ArgumentParser(prog=f"python -m {module}", description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer samples and shorter runs")
    p.add_argument("--json", action="store_true", help="print one JSON object keyed by benchmark name")
    args = p.parse_args(argv)
    res = run(args.quick)
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(f"command: python -m {module}" + (" --quick" if args.quick else ""))
    print(format_table(res))
