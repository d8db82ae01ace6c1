"""The closed loop in SITL, in real time: `python -m sim` and `hexa-offboard run` as two processes.

Run: python -m bench.bench_sitl [--quick] [--json]

For each control rate (250, 500, 1000 Hz; quick: 250 and 1000) and event loop (asyncio, uvloop;
quick: the default one), a temporary deployment derived from config/sitl.yaml is flown: free
127.0.0.1 ports, telemetry requested at the control rate (the simulator's PX4 profiles, like PX4,
send only new estimates: attitude at most 200 Hz, position 100 Hz), a 1 m take-off into a hover, SIGTERM
stops streaming; only to shorten the hand-shake, the simulator's heartbeat runs at 10 Hz and
setpoints stream 0.5 s before OFFBOARD. Once the service reports ACTIVE the bench waits WARMUP_S,
then measures over 6 s of flight (quick: 2.5 s):

- achieved rate and missed deadlines: from the flight log's tick times in that window;
- tick lateness (how late each tick ran after its deadline) and state age (time since the state
  a command was computed from was received): p50 and p99 of the flight log's per-tick columns;
- with two or more CPUs, the simulator runs pinned to the first and the service to the second
  (a flight controller has its own processor; unpinned, the scheduler now and then queues the
  service behind the simulator on one core, and alternate ticks run a millisecond late);
- CPU of the service process: its /proc/PID/task/*/schedstat run time over the window, as a
  percentage of one core (the simulator's is in the note: both share the machine's cores), and
  the time it was ready to run but waited for a core (schedstat's run-queue time): late ticks
  on a busy machine show up there, not in the service's own timing.

Baselines: for lateness, rate and state age, the same service with its precise wait replaced by
`await asyncio.sleep(deadline - now)` (NaiveSleepClock, standard asyncio loop) -- the naive
loop, whose selector rounds every timeout up to whole milliseconds; flown at every rate (quick:
at 250 Hz only). For CPU and missed deadlines, the same service with HEXA_OFFBOARD_RX=pymavlink
(pymavlink parses every frame, no pre-filter or socket filter), on the same loop; the CPU note
gives the CPU per tick in microseconds (all the service's work: receiving, the tick, the wait),
which scales to a slower board better than a percentage.

sitl_<rate>hz_<loop>_cpu_wake_latency_0 (the last loop): the same flight with
control.cpu_wake_latency_us: 0, so no CPU sleeps in an idle state slower to leave than polling
while the service runs; its baseline is the default flight above. It is not the default set-up
(it costs power), so the CPU targets stay judged on the default rows; the difference is what
the machine's idle states cost each tick. Where /dev/cpu_dma_latency is not writable the row
says so.
"""

from __future__ import annotations

import argparse
import glob
import os
import re
import signal
import socket
import sys
import tempfile
import time

import numpy as np
from bench.timing import bench_main
from hexa_offboard.childproc import Child

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SITL_YAML = os.path.join(ROOT, "config", "sitl.yaml")
WARMUP_S = 0.3
_LISTEN_RE = re.compile(r"listening on UDP ([\d.]+):(\d+)")
_LOGS_RE = re.compile(r"logs in (.+)$")
_ACTIVE = "-> ACTIVE"


def write_deployment(folder: str, rate: float, hover_s: float, telemetry_hz: float | None = None, fc: str | None = None, wake_latency_us: int | None = None) -> str:
    """A deployment YAML in `folder`: config/sitl.yaml with the bench's rate, mission and ports."""
    import yaml

    from hexa_offboard.yamlcheck import load_yaml_file

    data = load_yaml_file(SITL_YAML)
    if isinstance(data.get("airframe"), str) and not os.path.isabs(data["airframe"]):
        data["airframe"] = os.path.join(os.path.dirname(SITL_YAML), data["airframe"])
    data["control"]["rate_hz"] = rate
    data["telemetry"]["rate_hz"] = telemetry_hz or rate  # by default a fresh state for every tick, if the link keeps up
    if fc is not None:  # the simulator as this firmware, and the service's output for it
        data["simulator"]["autopilot"] = fc
        data["control"]["output"] = "motors" if fc == "px4-1.13" else "attitude_thrust"
    if wake_latency_us is not None:
        data["control"]["cpu_wake_latency_us"] = wake_latency_us
    data["mission"] = {"takeoff": {"height_m": 1.0, "duration_s": 1.0}, "trajectory": {"type": "hover", "duration_s": hover_s}}
    data["failsafe"]["on_signal"] = "stop"  # the bench ends the flight with SIGTERM: no landing
    # a shorter hand-shake: OFFBOARD and arming are confirmed by the next heartbeat
    data["handshake"]["stream_before_offboard_s"] = 0.5
    data["logging"] = {"dir": folder}
    sim = data["simulator"]
    sim["status_interval"] = 3600.0
    sim.setdefault("streams", {})["HEARTBEAT"] = 10  # over the profile's own rates
    sim["links"] = {"companion": {"bind": "127.0.0.1:0"}}  # no GCS link; send_to on the command line
    path = os.path.join(folder, "deployment.yaml")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"# hexa-offboard bench sitl: {SITL_YAML} at {rate:g} Hz\n")
        yaml.safe_dump(data, fh, sort_keys=False)
    return path


def _cpus() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return []


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def cpu_seconds(pid: int) -> tuple[float, float]:
    """(run time, time runnable but waiting for a CPU) of every thread of `pid`, in seconds.

    From schedstat (ns resolution); without it, utime+stime and an unknown (NaN) wait.
    """
    run = wait = 0.0
    found = False
    for path in glob.glob(f"/proc/{pid}/task/*/schedstat"):
        try:
            with open(path) as fh:
                fields = fh.read().split()
            run += int(fields[0]) * 1e-9
            wait += int(fields[1]) * 1e-9
            found = True
        except (OSError, ValueError, IndexError):
            pass
    if found:
        return run, wait
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK"), float("nan")


def window_figures(log: dict, period: float, start: float, span: float) -> dict:
    """Rate, missed deadlines, lateness, state age and compute over [start, start + span] of t_s."""
    t = log["t_s"]
    sel = (t >= start) & (t <= start + span) & (log["mode"] == 4)  # Mode.ACTIVE
    if np.count_nonzero(sel) < 10:
        raise RuntimeError(f"only {np.count_nonzero(sel)} ticks in the measured window")
    tw = t[sel]
    deadlines = tw - log["lateness_us"][sel] * 1e-6  # on the grid t_0 + k period
    age = log["state_age_us"][sel]
    age = age[np.isfinite(age)]
    comp = log["compute_us"][sel]
    comp = comp[np.isfinite(comp)]
    late = log["lateness_us"][sel]
    return {
        "rate_hz": (tw.size - 1) / (tw[-1] - tw[0]),
        "missed": int(round((deadlines[-1] - deadlines[0]) / period)) + 1 - tw.size,  # skipped, never run
        "ticks": int(tw.size),
        "late_p50": float(np.percentile(late, 50)),
        "late_p99": float(np.percentile(late, 99)),
        "age_p50": float(np.percentile(age, 50)) if age.size else float("nan"),
        "age_p99": float(np.percentile(age, 99)) if age.size else float("nan"),
        "compute_p50": float(np.percentile(comp, 50)) if comp.size else float("nan"),
        "sent_fraction": float(np.mean(log["sent"][sel])),
        "active_fraction": min(1.0, (tw[-1] - tw[0] + period) / span),  # of the window flown in ACTIVE
    }


def fly(rate: float, flight_s: float, loop: str, naive: bool = False, rx: str | None = None, telemetry_hz: float | None = None, fc: str | None = None,
        wake_latency_us: int | None = None) -> dict:  # fmt: skip
    """One real-time SITL flight; figures over flight_s seconds of hover (see the module doc)."""
    from hexa_offboard.flightlog import read_flight_log

    with tempfile.TemporaryDirectory(prefix="hexa-bench-sitl-") as folder:
        cfg = write_deployment(folder, rate, hover_s=flight_s + 30.0, telemetry_hz=telemetry_hz, fc=fc, wake_latency_us=wake_latency_us)
        if naive:
            service_cmd = [sys.executable, "-m", "bench.bench_sitl", "--naive-service", cfg]
        else:
            service_cmd = [sys.executable, "-m", "hexa_offboard", "run", "--config", cfg, "--loop", loop]
        port = _free_udp_port()  # both processes start at once: each takes most of a second to import
        # The simulator stands in for a flight controller, which has a processor of its own: with
        # two or more CPUs each process gets one, so a figure is the service's, not the
        # scheduler's choice to queue it behind the simulator on a shared core.
        cpus = _cpus()
        sim_cpu, service_cpu = (cpus[0], cpus[1]) if len(cpus) >= 2 else (None, None)
        service = Child(service_cmd + ["--connection", f"udpin:127.0.0.1:{port}"], cwd=ROOT, cpu=service_cpu, env={**os.environ, "HEXA_OFFBOARD_RX": rx} if rx else None)
        sim = Child([sys.executable, "-m", "sim", "--config", cfg, "--quiet", "--loop", "auto", "--send-to", f"companion=127.0.0.1:{port}"], cwd=ROOT, cpu=sim_cpu)
        try:
            m = service.wait_line(_LISTEN_RE, 30.0)
            if m is None:
                raise RuntimeError("the service did not start: " + " / ".join(service.tail(10)))
            run_dir = _LOGS_RE.search(m.string).group(1).strip()
            if sim.wait_ready(30.0) is None:
                raise RuntimeError("the simulator did not start: " + " / ".join(sim.tail(10)))
            if service.wait_line(lambda s: _ACTIVE in s, 30.0) is None:
                raise RuntimeError("the service did not reach ACTIVE: " + " / ".join(service.tail(10)))
            t_active = time.monotonic()
            time.sleep(WARMUP_S)
            c0, s0, w0 = cpu_seconds(service.popen.pid), cpu_seconds(sim.popen.pid), time.monotonic()
            time.sleep(flight_s)
            c1, s1, w1 = cpu_seconds(service.popen.pid), cpu_seconds(sim.popen.pid), time.monotonic()
            service.stop(signal.SIGTERM)
        finally:
            for child in (service, sim):
                child.stop()
        if wake_latency_us is not None:  # a figure with the request is only one if it was held
            held = _summary(run_dir).get("cpu_wake_latency") or {}
            if not held.get("held"):
                raise RuntimeError(f"the CPU wake-up latency request was not held ({held.get('why_not', 'no summary')})")
        log = read_flight_log(os.path.join(run_dir, "flight.csv"))
        t_first = float(log["t_s"][np.argmax(log["mode"] == 4)])  # service time of the ACTIVE line
        try:
            fig = window_figures(log, 1.0 / rate, t_first + (w0 - t_active), w1 - w0)
        except RuntimeError as exc:  # e.g. the service left ACTIVE (a failsafe on a starved core): say why
            last = [line for line in service.tail(40) if "->" in line or "error" in line.lower()][-3:]
            raise RuntimeError(f"{exc} ({rate:g} Hz, {loop}{', rx=' + rx if rx else ''}{', naive' if naive else ''}): " + " / ".join(last) + _receive_counts(run_dir)) from None
    fig["cpu_pct"] = 100.0 * (c1[0] - c0[0]) / (w1 - w0)
    fig["runqueue_ms_per_s"] = 1e3 * (c1[1] - c0[1]) / (w1 - w0)  # contention: ready, no free core
    fig["sim_cpu_pct"] = 100.0 * (s1[0] - s0[0]) / (w1 - w0)
    return fig


def _summary(run_dir: str) -> dict:
    import json

    try:
        with open(os.path.join(run_dir, "summary.json")) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return {}


def _receive_counts(run_dir: str) -> str:
    """What the service's summary says it received: tells a starved link from a receive-path fault."""
    s = _summary(run_dir)
    if not s:
        return ""
    rx, link = s.get("rx", {}), s.get("link", {})
    bad = {k: v for k, v in rx.items() if k != "frames" and v}
    rejected = {k: v for k, v in (s.get("telemetry_rejected") or {}).items() if v}
    return (f"; received {rx.get('frames')} frames in {link.get('rx_chunks')} datagrams, kernel drops {link.get('kernel_drops')}, "
            f"receive counters {bad or 'clean'}, telemetry rejected {rejected or 'none'}")  # fmt: skip


def _naive_service(argv: list[str]) -> int:
    """`python -m bench.bench_sitl --naive-service CONFIG --connection STR`: the baseline service."""
    import asyncio

    from hexa_offboard import eventloop
    from hexa_offboard.commands.run import load_with_overrides
    from hexa_offboard.offboard import OffboardService, RealClock

    class NaiveSleepClock(RealClock):
        def attach(self, link) -> None:  # the event loop keeps reading the link, as in a plain asyncio service
            self._link = link

        async def wait_until(self, deadline: float) -> None:
            await asyncio.sleep(max(0.0, deadline - time.monotonic()))

    p = argparse.ArgumentParser(prog="python -m bench.bench_sitl --naive-service")
    p.add_argument("config")
    p.add_argument("--connection")
    args = p.parse_args(argv)
    dep = load_with_overrides(argparse.Namespace(config=args.config, connection=args.connection, rate=None))
    return eventloop.run(OffboardService(dep, clock=NaiveSleepClock()).run(), "asyncio")


CPU_TARGETS = {250: 4.0, 1000: 15.0}  # % of a core (issue 17)
QUIET_RUNQUEUE_MS_PER_S = 20.0  # "no deadline missed on a quiet core": waited at most this for one


def _entry(figs: dict, base: dict | None, metric: str, rx_base: dict | None = None) -> dict:
    b = base or {}
    if metric == "rate":
        return {"median": figs["rate_hz"], "p99": None, "unit": "Hz", "baseline_median": b.get("rate_hz"),
                "higher_is_better": True,
                "note": f"missed deadlines {figs['missed']} of {figs['ticks']} ticks (baseline {b.get('missed', '-')}); "
                        f"commands sent on {100 * figs['sent_fraction']:.1f} % of ticks"}  # fmt: skip
    if metric == "lateness":
        return {"median": figs["late_p50"], "p99": figs["late_p99"], "unit": "us", "baseline_median": b.get("late_p50")}
    if metric == "state_age":
        return {"median": figs["age_p50"], "p99": figs["age_p99"], "unit": "us", "baseline_median": b.get("age_p50")}
    if metric == "missed":
        quiet = figs["runqueue_ms_per_s"] <= QUIET_RUNQUEUE_MS_PER_S  # the target is for a quiet core
        return {"median": figs["missed"], "p99": None, "unit": "ticks", "baseline_median": (rx_base or {}).get("missed"), "target": 0,
                "unjudged": None if quiet else f"no quiet core ({figs['runqueue_ms_per_s']:.0f} ms/s)",
                "note": f"deadlines skipped in {figs['ticks']} ticks; waited {figs['runqueue_ms_per_s']:.0f} ms/s for a core (quiet core: ~0)"}  # fmt: skip
    r = rx_base or {}
    per_tick = 1e4 * figs["cpu_pct"] / figs["rate_hz"]  # us of CPU per tick, all the service's work included
    return {"median": figs["cpu_pct"], "p99": None, "unit": "%core", "baseline_median": r.get("cpu_pct"), "target": CPU_TARGETS.get(int(figs["rate_nominal"])),
            "unjudged": cpu_unjudged(figs),
            "note": f"{per_tick:.0f} us of CPU per tick (baseline {1e4 * r['cpu_pct'] / r['rate_hz'] if r else float('nan'):.0f}: HEXA_OFFBOARD_RX=pymavlink, "
                    f"naive sleep {b.get('cpu_pct', float('nan')):.1f} %); tick work p50 {figs['compute_p50']:.0f} us; simulator process "
                    f"{figs['sim_cpu_pct']:.0f} % of a core; service waited {figs['runqueue_ms_per_s']:.0f} ms/s for a free core"}  # fmt: skip


def _wake_latency_entry(held: dict, default: dict, rate: int) -> dict:
    """The service's CPU with control.cpu_wake_latency_us: 0, beside the same flight without it.

    Not the deployment the targets are about (config/sitl.yaml holds no request): the difference
    is what this machine's idle states cost the service a tick (docs/performance.md "Idle states")."""
    row = {"unit": "%core", "p99": None, "baseline_median": None if "failed" in default else default["cpu_pct"]}  # no target: not the judged set-up
    if "failed" in held:
        return {**row, "median": None, "note": "not measured: " + held["failed"]}
    held["rate_nominal"] = rate
    base = "" if "failed" in default else f" (without it, this run: {1e4 * default['cpu_pct'] / default['rate_hz']:.0f} us, missed {default['missed']})"
    said = [f"issue 17's target for the default set-up: {CPU_TARGETS[rate]:g} %"] if rate in CPU_TARGETS else []
    said += [unjudged] if (unjudged := cpu_unjudged(held)) else []
    return {**row, "median": held["cpu_pct"],
            "note": f"control.cpu_wake_latency_us: 0 held (idle CPUs poll: more power): {1e4 * held['cpu_pct'] / held['rate_hz']:.0f} us of CPU per tick{base}; "
                    + "".join(s + "; " for s in said) +
                    f"missed deadlines {held['missed']} of {held['ticks']}; lateness p50 {held['late_p50']:.0f} us; simulator {held['sim_cpu_pct']:.0f} % of a core"}  # fmt: skip


def cpu_unjudged(figs: dict) -> str | None:
    """Why a flight's service CPU says nothing about the target, or None: a service that did not
    keep its rate, left ACTIVE in the window (a failsafe), or skipped its commands (stale states)
    did less work than the target is about."""
    if figs["rate_hz"] < 0.98 * figs["rate_nominal"]:
        return f"rate not held ({figs['rate_hz']:.0f} Hz)"
    if figs.get("active_fraction", 1.0) < 0.95:
        return f"ACTIVE {100 * figs['active_fraction']:.0f} % of the window"
    if figs["sent_fraction"] < 0.95:
        return f"commands on {100 * figs['sent_fraction']:.0f} % of ticks"
    return None


def run(quick: bool = False) -> dict:
    from hexa_offboard import eventloop

    rates = (250, 1000) if quick else (250, 500, 1000)
    flight_s = 2.5 if quick else 6.0
    loops = (eventloop.resolve(None),) if quick else ("asyncio", "uvloop")
    if "uvloop" in loops and eventloop.resolve("auto") != "uvloop":
        loops = ("asyncio",)  # uvloop (extra `fast`) not installed
    out = {}
    sim_all_streams = None  # the simulator's CPU at 1 kHz with every stream at 1 kHz: the sim rows' baseline
    for rate in rates:
        base = _attempt(fly, rate, flight_s, "asyncio", naive=True) if (not quick or rate == rates[0]) else None
        for loop in loops:
            rx_base = _attempt(fly, rate, flight_s, loop, rx="pymavlink")
            figs = _attempt(fly, rate, flight_s, loop)
            for metric in ("rate", "missed", "lateness", "state_age", "cpu"):
                name = f"sitl_{rate}hz_{loop}_{metric}"
                if "failed" in figs:  # a row that says so, and the run goes on
                    out[name] = {"median": None, "p99": None, "unit": "", "baseline_median": None, "target": CPU_TARGETS.get(rate) if metric == "cpu" else None,
                                 "note": "flight failed: " + figs["failed"]}  # fmt: skip
                    continue
                figs["rate_nominal"] = rate
                if "failed" not in rx_base:
                    rx_base["rate_nominal"] = rate
                out[name] = _entry(figs, None if base is None or "failed" in base else base, metric, None if "failed" in rx_base else rx_base)
            if rate == 1000 and "failed" not in figs:
                sim_all_streams = figs
        out[f"sitl_{rate}hz_{loops[-1]}_cpu_wake_latency_0"] = _wake_latency_entry(_attempt(fly, rate, flight_s, loops[-1], wake_latency_us=0), figs, rate)
    # The simulator as a flight controller with PX4's default onboard streams (attitude 50 Hz;
    # position asked for at 50 Hz too, PX4 sends 30) under a 1 kHz command stream, 1 kHz physics.
    for fc in ("px4-1.13", "px4-1.14"):
        px4 = _attempt(fly, 1000, flight_s, loops[-1], telemetry_hz=PX4_DEFAULT_TELEMETRY_HZ, fc=fc)
        name = f"sim_1khz_physics_{fc.replace('-', '_').replace('.', '')}_cpu"
        if "failed" in px4:
            out[name] = {"median": None, "p99": None, "unit": "%core", "baseline_median": None, "target": 40.0, "note": "flight failed: " + px4["failed"]}
            continue
        out[name] = {
            "median": px4["sim_cpu_pct"], "p99": None, "unit": "%core", "target": 40.0,
            "baseline_median": None if sim_all_streams is None else sim_all_streams["sim_cpu_pct"],
            "note": f"python -m sim as {fc} (config/sitl.yaml's streams, attitude/position at {PX4_DEFAULT_TELEMETRY_HZ:g} Hz) while the "
                    f"service commands at 1 kHz ({px4['rate_hz']:.0f} Hz achieved); {1e4 * px4['sim_cpu_pct'] / 1000:.0f} us of simulator CPU per 1 ms physics step; "
                    f"baseline: the same simulator in this run's sitl_1000hz_{loops[-1]} flight (config/sitl.yaml's autopilot), attitude and position asked for at 1 kHz (the issue-8 set-up; PX4 sends only new estimates, 200 / 100 Hz), "
                    f"{sim_all_streams['rate_hz'] if sim_all_streams else float('nan'):.0f} Hz commanded achieved)",
        }  # fmt: skip
    return out


PX4_DEFAULT_TELEMETRY_HZ = 50.0


def _attempt(fn, *args, **kw) -> dict:
    """fn's figures, or {"failed": why} when a flight could not be measured (printed to stderr)."""
    try:
        return fn(*args, **kw)
    except RuntimeError as exc:
        print(f"[bench] sitl flight failed: {exc}", file=sys.stderr, flush=True)
        return {"failed": str(exc)}


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--naive-service"]:
        sys.exit(_naive_service(argv[1:]))
    bench_main("bench.bench_sitl", run, __doc__, argv)


if __name__ == "__main__":
    main()
