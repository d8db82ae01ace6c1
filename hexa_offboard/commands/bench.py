"""`hexa-offboard bench`: every benchmark of bench/, side by side with its baseline."""

from __future__ import annotations

import importlib
import json
import os
import platform
import sys
import time

HELP = "measure controller, allocation, MAVLink, simulation and closed-loop performance"
DESCRIPTION = """\
Run the benchmarks in bench/ and print one table: each figure beside its baseline (a plain numpy
transcription of the same maths, or the naive way of doing the same job) and their ratio.

Figures are medians (and p99 where it applies) on this machine, now; shared machines are noisy,
so compare ratios within one run rather than absolute times across runs.

examples:
  hexa-offboard bench --quick          about 30 s
  hexa-offboard bench --json > bench.json
  hexa-offboard bench --only control allocation
"""

# (short name, module); a module that is absent from this build is reported, not fatal.
SUITES = [
    ("control", "bench.bench_control"),
    ("allocation", "bench.bench_allocation"),
    ("mavlink", "bench.bench_mavlink"),
    ("design", "bench.bench_design"),
    ("sitl", "bench.bench_sitl"),
]


def add_arguments(p) -> None:
    p.add_argument("--quick", action="store_true", help="fewer samples and shorter runs (about 30 s in all)")
    p.add_argument("--json", action="store_true", help="print one JSON object keyed by benchmark name")
    p.add_argument(
        "--only", nargs="+", metavar="SUITE", choices=[s for s, _ in SUITES], help="run only these suites"
    )


def _fmt(v) -> str:
    if v is None:
        return "-"
    if abs(v) >= 100:
        return f"{v:.0f}"
    return f"{v:.3g}"


def run(args) -> int:
    results: dict = {}
    skipped = []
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
        results.update(module.run(quick=args.quick))
        print(f"[bench] {name} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    elapsed = time.perf_counter() - t_start
    if args.json:
        print(json.dumps(results, indent=2, sort_keys=True))
        return 0
    cmd = "hexa-offboard bench" + (" --quick" if args.quick else "") + (f" --only {' '.join(args.only)}" if args.only else "")
    print(f"command: {cmd}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.platform()}")
    print(f"{'benchmark':48s} {'median':>9s} {'p99':>9s} {'unit':>6s} {'baseline':>9s} {'ratio':>7s}")
    for key, r in results.items():
        base = r.get("baseline_median")
        ratio = f"{base / r['median']:.1f}x" if base and r.get("median") else "-"
        print(f"{key:48s} {_fmt(r.get('median')):>9s} {_fmt(r.get('p99')):>9s} {r.get('unit', ''):>6s} {_fmt(base):>9s} {ratio:>7s}")
        if r.get("note"):
            print(f"    {r['note']}")
    if skipped:
        print(f"not in this build: {', '.join(skipped)}")
    print(f"total {elapsed:.1f} s")
    return 0
