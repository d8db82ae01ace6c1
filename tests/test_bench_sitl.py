"""bench/bench_sitl.py's arithmetic on a flight log: window, rate, skipped deadlines, percentiles."""

import os

import numpy as np

from bench.bench_sitl import cpu_seconds, cpu_unjudged, window_figures, write_deployment
from hexa_offboard.config import load_deployment


def _log(period=0.004, n=400, skip=(100, 101, 250), late_us=30.0):
    """Ticks on the grid k*period (+ late_us), with the deadlines in `skip` never run."""
    k = np.array([i for i in range(n) if i not in skip], dtype=float)
    t = k * period + late_us * 1e-6
    mode = np.where(k < 50, 3.0, 4.0)  # ARMING, then ACTIVE
    age = np.linspace(1000.0, 3000.0, k.size)
    return {"t_s": t, "mode": mode, "lateness_us": np.full(k.size, late_us), "state_age_us": age,
            "compute_us": np.full(k.size, 100.0), "sent": np.ones(k.size)}  # fmt: skip


def test_window_counts_skipped_deadlines_and_keeps_only_active_ticks():
    period = 0.004
    log = _log(period)
    f = window_figures(log, period, start=0.0, span=2.0)  # ACTIVE from tick 50 on
    assert f["missed"] == 3
    assert f["ticks"] == np.count_nonzero((log["t_s"] <= 2.0) & (log["mode"] == 4))
    t = log["t_s"][(log["t_s"] <= 2.0) & (log["mode"] == 4)]
    assert f["rate_hz"] == (t.size - 1) / (t[-1] - t[0])
    assert f["late_p50"] == 30.0 and f["compute_p50"] == 100.0


def test_a_flight_that_left_active_or_skipped_commands_is_not_judged_on_its_cpu():
    period = 0.004
    log = _log(period, n=1000, skip=())
    f = window_figures(log, period, start=0.2, span=3.0)  # ACTIVE through the whole window
    f["rate_nominal"] = 250
    assert f["active_fraction"] > 0.99 and cpu_unjudged(f) is None
    log["mode"][log["t_s"] > 1.0] = 9.0  # a failsafe 0.8 s into the 3 s window
    f = window_figures(log, period, start=0.2, span=3.0)
    f["rate_nominal"] = 250
    assert abs(f["active_fraction"] - 0.8 / 3.0) < 0.01 and "ACTIVE 27 %" in cpu_unjudged(f)
    log = _log(period, n=1000, skip=())
    log["sent"][::2] = 0.0  # stale states: half the ticks sent nothing
    f = window_figures(log, period, start=0.2, span=3.0)
    f["rate_nominal"] = 250
    assert cpu_unjudged(f) == "commands on 50 % of ticks"
    f["rate_nominal"] = 1000
    assert cpu_unjudged(f) == "rate not held (250 Hz)"


def test_late_but_caught_up_ticks_are_not_missed():
    period = 0.001
    log = _log(period, n=300, skip=())
    # a naive loop: every other tick 0.9 ms late, the next one on time (no deadline is lost)
    log["lateness_us"] = np.where(np.arange(log["t_s"].size) % 2 == 0, 900.0, 1.0)
    log["t_s"] = np.arange(log["t_s"].size) * period + log["lateness_us"] * 1e-6
    f = window_figures(log, period, start=0.06, span=0.2)
    assert f["missed"] == 0
    assert f["late_p99"] == 900.0


def test_bench_deployment_is_a_valid_hover_at_the_requested_rate(tmp_path):
    path = write_deployment(str(tmp_path), 500.0, hover_s=12.0)
    dep = load_deployment(path)
    assert dep.control.rate_hz == 500.0 and dep.telemetry.rate_hz == 500.0
    assert dep.mission.trajectory.type == "hover" and dep.mission.trajectory.duration_s == 12.0
    assert dep.failsafe.on_signal == "stop" and dep.logging.dir == str(tmp_path)


def test_cpu_seconds_of_this_process_grows_with_work():
    run0, _ = cpu_seconds(os.getpid())
    x = 0
    for i in range(200000):
        x += i * i
    run1, wait1 = cpu_seconds(os.getpid())
    assert run1 > run0 and (wait1 >= 0.0 or wait1 != wait1)
