"""The service's loop with nothing to do, and the wake-up latency its spin has to cover.

Run: python -m bench.bench_loop [--quick] [--json]

- loop_alone_250hz_cpu: `hexa-offboard run` at 250 Hz with nothing on its link (WAIT_FC: the
  wait, the spin, the tick with no state, the log row), its CPU from /proc/PID/task/*/schedstat
  over 4 s (quick: 2 s), pinned to the second CPU when there are two: the floor under every
  SITL figure (the note gives it per tick, and the run-queue wait: a busy machine inflates it).
- sleep_overshoot: how late time.sleep() wakes after a 3 ms sleep (a 250 Hz tick's wait; 1500
  waits, quick 400, timer slack 1 us as the service sets it), and the margin hexa_offboard.spin's
  SpinMargin learns from those overshoots (the wait spins that long before each deadline; it
  was a fixed 80 us). In the service the margin also covers reading what came during the sleep.
  The note gives the CPU a sleep and its wake-up cost (process time over the waits), the floor
  under every tick.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

import numpy as np

from bench.bench_sitl import _LISTEN_RE, _cpus, _free_udp_port, cpu_seconds, write_deployment
from bench.timing import bench_main
from hexa_offboard.childproc import Child

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def loop_alone(rate: float, seconds: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="hexa-bench-loop-") as folder:
        cfg = write_deployment(folder, rate, hover_s=60.0)
        cpus = _cpus()
        svc = Child([sys.executable, "-m", "hexa_offboard", "run", "--config", cfg, "--connection", f"udpin:127.0.0.1:{_free_udp_port()}"],
                    cwd=ROOT, cpu=cpus[1] if len(cpus) >= 2 else None)  # fmt: skip
        try:
            if svc.wait_line(_LISTEN_RE, 30.0) is None:
                raise RuntimeError("the service did not start: " + " / ".join(svc.tail(10)))
            time.sleep(1.0)
            c0, w0 = cpu_seconds(svc.popen.pid), time.monotonic()
            time.sleep(seconds)
            c1, w1 = cpu_seconds(svc.popen.pid), time.monotonic()
        finally:
            svc.stop()
    cpu = 100.0 * (c1[0] - c0[0]) / (w1 - w0)
    return {"median": cpu, "p99": None, "unit": "%core", "baseline_median": None,
            "note": f"{1e4 * cpu / rate:.0f} us of CPU per tick with nothing to do; waited {1e3 * (c1[1] - c0[1]) / (w1 - w0):.0f} ms/s for a core"}  # fmt: skip


def sleep_overshoot(n: int) -> dict:
    from hexa_offboard.offboard import _set_timer_slack
    from hexa_offboard.spin import SpinMargin

    _set_timer_slack()
    margin = SpinMargin()
    over, margins = [], []
    cpu0 = time.process_time()
    for _ in range(n):
        wake = time.monotonic() + 0.003
        time.sleep(wake - time.monotonic())
        o = time.monotonic() - wake
        over.append(o)
        margin.observe(o)
        margins.append(margin.value)
        time.sleep(0.001)
    cpu_per_wake = (time.process_time() - cpu0) / (2 * n)  # two sleeps a round: what a wake-up costs before any work
    o = np.array(over) * 1e6
    return {"median": float(np.median(o)), "p99": float(np.percentile(o, 99)), "unit": "us", "baseline_median": None,
            "note": f"p90 {np.percentile(o, 90):.1f} us; SpinMargin's margin median {np.median(margins) * 1e6:.1f} us (fixed before: 80 us); "
                    f"{cpu_per_wake * 1e6:.0f} us of CPU per sleep and wake-up"}  # fmt: skip


def run(quick: bool = False) -> dict:
    return {"loop_alone_250hz_cpu": loop_alone(250.0, 2.0 if quick else 4.0), "sleep_overshoot": sleep_overshoot(400 if quick else 1500)}


def main() -> None:
    bench_main("bench.bench_loop", run, __doc__)


if __name__ == "__main__":
    main()
