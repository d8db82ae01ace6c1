"""`hexa-offboard bench`: every benchmark of bench/, side by side with its baseline."""

from __future__ import annotations

import importlib
import json
import os
import platform
import sys
import time

from bench.timing import format_table

HELP = "measure controller, allocation, MAVLink, simulation and closed-loop performance"
DESCRIPTION = """\
Run the benchmarks in bench/ and print one table: each figure beside its baseline (a plain numpy
transcription of the same maths, or the naive way of doing the same job) and their ratio.

Figures are medians (and p99 where it applies) on this machine, now; shared machines are noisy,
so compare ratios within one run rather than absolute times across runs. The ratio column is
baseline / ours for times (how many times faster) and ours / baseline where higher is better.

The sitl suite flies `python -m sim` and `hexa-offboard run` as two processes in real time at
250, 500 and 1000 Hz, on asyncio and on uvloop (--quick: 250 and 500 Hz, the default loop), beside
the same service waiting with a naive `await asyncio.sleep()`; see docs/performance.md.

examples:
  hexa-offboard bench --quick          about 30 s (the full run: about 2.5 min)
  hexa-offboard bench --json > bench.json
  hexa-offboard bench --only control allocation
"""

# (short name, module); a module that is absent from this build is reported, not fatal.
SUITES = [
    ("control", "bench.bench_control"),
    ("tick", "bench.bench_tick"),
    ("allocation", "bench.bench_allocation"),
    ("mavlink", "bench.bench_mavlink"),
    ("rx", "bench.bench_rx"),
    ("design", "bench.bench_design"),
    ("loop", "bench.bench_loop"),
    ("physics", "bench.bench_physics"),
    ("sitl", "bench.bench_sitl"),
    ("flood", "bench.flood"),
]


def add_arguments(p) -> None:
    p.add_argument("--quick", action="store_true", help="fewer samples and shorter runs (about 30 s in all)")
    p.add_argument("--json", action="store_true", help="print one JSON object keyed by benchmark name")
    p.add_argument(
        "--only", nargs="+", metavar="SUITE", choices=[s for s, _ in SUITES], help="run only these suites"
    )


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _numpy_version() -> str:
    import numpy

    return numpy.__version__


def _loadavg() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def run(args) -> int:
    results: dict = {}
    load0 = _loadavg()
    skipped, failed = [], []
    t_start = time.perf_counter()
    for name, modname in SUITES:
        if args.only and name not in args.only:
            continue
        try:
            module = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name == modname:
                skipped.append(name)
                continue
            raise
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            results.update(module.run(quick=args.quick))
        except Exception as exc:  # one suite's failure (a starved flight, a missing tool) must not lose the others' figures
            results[f"{name}_suite"] = {"median": None, "p99": None, "unit": "", "baseline_median": None, "note": f"suite failed: {type(exc).__name__}: {exc}"}
            failed.append(name)
            print(f"[bench] {name} FAILED after {time.perf_counter() - t0:.1f} s: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            continue
        print(f"[bench] {name} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    elapsed = time.perf_counter() - t_start
    if args.json:
        print(json.dumps(results, indent=2, sort_keys=True))
        return 1 if failed else 0
    cmd = "hexa-offboard bench" + (" --quick" if args.quick else "") + (f" --only {' '.join(args.only)}" if args.only else "")
    print(f"command: {cmd}")
    print(f"machine: {_cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {_numpy_version()}, {platform.platform()}")
    print(f"load average at the start: {load0}; at the end: {_loadavg()}")
    print(format_table(results))
    if skipped:
        print(f"not in this build: {', '.join(skipped)}")
    if failed:
        print(f"failed suites (their rows say why): {', '.join(failed)}")
    print(f"total {elapsed:.1f} s")
    return 1 if failed else 0
