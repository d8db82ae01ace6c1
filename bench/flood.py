"""A flood of other systems' frames from the flight controller's own address, while flying.

Run: python -m bench.flood [--rates 0 5000 20000 ...] [--seconds 4] [--rate-hz 250] [--json]
                           [--baseline-root DIR] [--rx pymavlink]

Once the service has pinned the flight controller (UdpLink.pin connects its socket), the kernel
drops datagrams from any other address; what is left is a flood of valid-looking frames with
foreign system ids arriving from the flight controller's address itself (a router that
multiplexes several vehicles onto one link). Per rate, one real-time flight: `python -m sim`
(its sockets bound with SO_REUSEPORT by a wrapper, the asyncio loop) and `hexa-offboard run`
(RealClock, uvloop if installed) as bench/bench_sitl.py flies them (config/sitl.yaml, a 1 m
take-off into a hover, telemetry at the control rate, heartbeat at 10 Hz), and, once the
service is ACTIVE, a flooder process bound with SO_REUSEPORT to the simulator's companion port
(so its datagrams come from the FC's address: the service's connected socket accepts them) sends
MAVLink 2 HEARTBEAT and ATTITUDE_QUATERNION frames of system ids 2..201 to the service at the
set rate for `--seconds`. The flooder's socket is connect()ed to the discard port so that the
kernel never hands it the service's commands meant for the simulator.

Reported per rate, over the flood window: the flight's outcome (the service's mode at the end,
FC_LOST or not, missed deadlines), the flight controller's heartbeats and telemetry samples the
service accepted against what the simulator sent (its configured stream rates over the window;
the simulator's own tx count is in the note), state age p50/p99, the kernel's receive drops on
the service's socket (/proc/net/udp: the socket filter's and a full buffer's), of which a full
buffer's (/proc/net/snmp RcvbufErrors, the namespace's), frames counted by the service as foreign, the service's
CPU (schedstat) and how long it waited for a core, the simulator's datagrams sent per
simulated second (its status lines: on two cores the flooder competes with both processes, and a
starved simulator sends less), and the flooder's achieved rate. Telemetry "got" is the number of distinct
states (fc_time_s) the ticks in the window flew on, "sent" the simulator's samples in it (the
control rate); heartbeats are the whole flight's since the pin; "commanded" the fraction of the
window's ticks that sent a command (a tick whose state is older than max_state_age_s sends
none). A flight survives a rate when the service is still ACTIVE when the bench stops it (no
FC_LOST, no failsafe) and its ticks flew on at least half as many distinct states as in the
sweep's flight without a flood (rate 0, flown first): the flight controller's telemetry still
gets through. "Highest rate survived" is the highest rate up to which every flight survived.

--baseline-root DIR runs the service from another checkout (e.g. a worktree of main), the same
bench otherwise; --rx pymavlink sets HEXA_OFFBOARD_RX=pymavlink (no fast path, no pre-filter).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import sys
import tempfile
import time

import numpy as np

from bench.bench_sitl import _ACTIVE, _LISTEN_RE, _LOGS_RE, _cpus, _free_udp_port, cpu_seconds, write_deployment
from hexa_offboard.childproc import READY_PREFIX, Child

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_RATES = (0, 5000, 10000, 20000, 40000, 80000, -1)  # -1: as fast as the flooder can
_COMPANION_RE = re.compile(r"companion ([\d.]+):(\d+)")
HEARTBEAT_HZ = 10.0  # bench_sitl's deployment
SURVIVE_FRESH = 0.5


def udp_drops(port: int) -> int | None:
    """The kernel's receive drops of the IPv4 UDP socket bound to local `port` (/proc/net/udp)."""
    try:
        with open("/proc/net/udp", encoding="ascii") as fh:
            next(fh)
            for line in fh:
                f = line.split()
                if int(f[1].rsplit(":", 1)[1], 16) == port:
                    return int(f[-1])
    except (OSError, ValueError, IndexError, StopIteration):
        pass
    return None


def udp_rcvbuf_errors() -> int | None:
    """Datagrams this network namespace dropped for a full receive buffer (/proc/net/snmp Udp
    RcvbufErrors): the socket filter's drops are not among them."""
    try:
        with open("/proc/net/snmp", encoding="ascii") as fh:
            rows = [line.split() for line in fh if line.startswith("Udp:")]
        return int(rows[1][rows[0].index("RcvbufErrors")])
    except (OSError, ValueError, IndexError):
        return None


_SIM_TX_RE = re.compile(r"^sim t=\s*([\d.]+)s .* tx=(\d+) ")


def _sim_status_every(cfg_path: str, seconds: float) -> None:
    import yaml

    with open(cfg_path, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    data["simulator"]["status_interval"] = seconds
    with open(cfg_path, "w", encoding="utf-8") as fh:
        yaml.safe_dump(data, fh, sort_keys=False)


def _sim_tx(sim) -> tuple[float, int] | None:
    """(simulated time, datagrams sent) from the simulator's latest status line."""
    for line in reversed(sim.tail(20)):
        m = _SIM_TX_RE.match(line)
        if m:
            return float(m.group(1)), int(m.group(2))
    return None


def flood_frames(count: int = 400) -> list[bytes]:
    from pymavlink.dialects.v20 import common as mav

    out = []
    for k in range(count):
        m = mav.MAVLink(None, srcSystem=2 + k % 200, srcComponent=1)
        m.seq = k % 256
        if k % 2:
            msg = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_HEXAROTOR, mav.MAV_AUTOPILOT_PX4, 157, 6 << 16, mav.MAV_STATE_ACTIVE, 3)
        else:
            msg = mav.MAVLink_attitude_quaternion_message(1000 + k, 0.7071, 0.0, 0.0, 0.7071, 0.1, 0.2, 0.3, [0.0] * 4)
        out.append(bytes(msg.pack(m)))
    return out


def _flooder(argv: list[str]) -> int:
    """`python -m bench.flood --flooder BIND_PORT DEST_PORT RATE SECONDS`: prints the count sent."""
    bind_port, dest_port, rate, seconds = int(argv[0]), int(argv[1]), float(argv[2]), float(argv[3])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.bind(("127.0.0.1", bind_port))
    sock.connect(("127.0.0.1", 9))  # never chosen for the service's datagrams to the simulator
    frames, dest = flood_frames(), ("127.0.0.1", dest_port)
    n, sent, t0 = len(frames), 0, time.monotonic()
    end = t0 + seconds
    while (now := time.monotonic()) < end:
        due = int((now - t0) * rate) if rate > 0 else sent + 64  # rate < 0: as fast as it can
        while sent < due:
            try:
                sock.sendto(frames[sent % n], dest)
            except (BlockingIOError, ConnectionRefusedError):
                pass
            sent += 1
        if rate > 0:
            time.sleep(0.0005)
    print(f"flooder sent {sent} in {time.monotonic() - t0:.3f} s", flush=True)
    return 0


def _sim_with_reuseport(argv: list[str]) -> int:
    """`python -m bench.flood --sim ARGS`: `python -m sim ARGS` with SO_REUSEPORT on its links'
    sockets (sim.server.REUSE_PORT), so that the flooder can share the port."""
    import sim.server

    sim.server.REUSE_PORT = True
    from sim.cli import main

    return main(argv)


def fly(rate: float, seconds: float, control_hz: float, baseline_root: str | None = None, rx: str | None = None) -> dict:
    from hexa_offboard.flightlog import read_flight_log

    with tempfile.TemporaryDirectory(prefix="hexa-bench-flood-") as folder:
        cfg = write_deployment(folder, control_hz, hover_s=seconds + 30.0)
        _sim_status_every(cfg, 0.25)
        port = _free_udp_port()
        cpus = _cpus()
        sim_cpu, service_cpu = (cpus[0], cpus[1]) if len(cpus) >= 2 else (None, None)
        env = dict(os.environ)
        if rx:
            env["HEXA_OFFBOARD_RX"] = rx
        if baseline_root:
            env["PYTHONPATH"] = baseline_root
            env["PYTHONDONTWRITEBYTECODE"] = "1"
        # cwd first on sys.path (python -m): another checkout's service imports its own package
        service = Child([sys.executable, "-m", "hexa_offboard", "run", "--config", cfg, "--connection", f"udpin:127.0.0.1:{port}"],
                        env=env, cwd=baseline_root or ROOT, cpu=service_cpu)  # fmt: skip
        sim = Child([sys.executable, "-m", "bench.flood", "--sim", "--config", cfg, "--loop", "asyncio",
                     "--send-to", f"companion=127.0.0.1:{port}"], cwd=ROOT, cpu=sim_cpu)  # fmt: skip
        flooder = None
        try:
            m = service.wait_line(_LISTEN_RE, 30.0)
            if m is None:
                raise RuntimeError("the service did not start: " + " / ".join(service.tail(10)))
            run_dir = _LOGS_RE.search(m.string).group(1).strip()
            ready = sim.wait_line(READY_PREFIX, 30.0)
            if not ready:
                raise RuntimeError("the simulator did not start: " + " / ".join(sim.tail(10)))
            sim_port = int(_COMPANION_RE.search(ready).group(2))
            if service.wait_line(lambda s: _ACTIVE in s, 30.0) is None:
                raise RuntimeError("the service did not reach ACTIVE: " + " / ".join(service.tail(10)))
            t_active = time.monotonic()
            time.sleep(0.3)
            d0, o0, c0, w0, x0 = udp_drops(port), udp_rcvbuf_errors(), cpu_seconds(service.popen.pid), time.monotonic(), _sim_tx(sim)
            line = None
            if rate:  # unpinned: on two cores it competes with both; its achieved rate is reported
                flooder = Child([sys.executable, "-m", "bench.flood", "--flooder", str(sim_port), str(port), str(rate), str(seconds)], cwd=ROOT)
                line = flooder.wait_line("flooder sent", seconds + 30.0)
            else:
                time.sleep(seconds)
            d1, o1, c1, w1, x1 = udp_drops(port), udp_rcvbuf_errors(), cpu_seconds(service.popen.pid), time.monotonic(), _sim_tx(sim)
            time.sleep(0.2)
            alive = service.popen.poll() is None
            service.stop(signal.SIGTERM)
        finally:
            for child in (flooder, service, sim):
                if child is not None:
                    child.stop()
        with open(os.path.join(run_dir, "summary.json"), encoding="utf-8") as fh:
            summary = json.load(fh)
        log = read_flight_log(os.path.join(run_dir, "flight.csv"))
        with open(os.path.join(run_dir, "events.log"), encoding="utf-8", errors="replace") as fh:
            pinned = [float(ln.split()[0]) for ln in fh if "pinned" in ln]
    flooded = int(line.split()[2]) if line else 0
    t = log["t_s"]
    span = w1 - w0
    t_first = float(t[np.argmax(log["mode"] == 4)])  # the service's time of its ACTIVE line
    start = t_first + (w0 - t_active)
    sel = (t >= start) & (t <= start + span)
    age = log["state_age_us"][sel]
    age = age[np.isfinite(age)]
    fresh = np.unique(log["fc_time_s"][sel][np.isfinite(log["fc_time_s"][sel])]).size  # distinct states the ticks used
    fc_lost = any(tr["to"] == "FC_LOST" for tr in summary["transitions"])
    after_active = [tr["to"] for tr in summary["transitions"]][[tr["to"] for tr in summary["transitions"]].index("ACTIVE") + 1 :]
    active_at_end = bool(alive) and not fc_lost and after_active in ([], ["INTERRUPTED"], ["STOPPING", "INTERRUPTED"])
    expected_hb = HEARTBEAT_HZ * (summary["duration_s"] - (pinned[0] if pinned else 0.0))
    return {
        "rate": rate,
        "flooded": flooded,
        "flood_rate": flooded / span,
        "final_mode": summary["final_mode"],
        "reason": summary["reason"],
        "fc_lost": fc_lost,
        "active_at_end": active_at_end,
        "missed": summary["missed_deadlines"],
        "heartbeats": summary.get("fc_heartbeats"),
        "heartbeats_sent": expected_hb,
        "telemetry": int(fresh),
        "commanded": float(np.mean(log["sent"][sel] > 0)) if np.any(sel) else 0.0,
        "telemetry_sent": control_hz * span,
        "after_active": after_active,
        "foreign": summary["rx"].get("foreign", 0) + summary["telemetry_rejected"].get("foreign", 0),
        "kernel_drops": None if d0 is None or d1 is None else d1 - d0,  # the socket's: filter and full buffer
        "buffer_overflows": None if o0 is None or o1 is None else o1 - o0,
        "cpu_pct": 100.0 * (c1[0] - c0[0]) / span,
        "runqueue_ms_per_s": 1e3 * (c1[1] - c0[1]) / span,  # the service was ready but had no core
        "sim_tx_per_s": None if x0 is None or x1 is None else (x1[1] - x0[1]) / (x1[0] - x0[0]),
        "age_p50_us": float(np.percentile(age, 50)) if age.size else float("nan"),
        "age_p99_us": float(np.percentile(age, 99)) if age.size else float("nan"),
        "duration_s": summary["duration_s"],
    }


def survived(r: dict, calm: dict | None) -> bool:
    """Still ACTIVE when the bench stopped it (no failsafe), and the ticks flew on at least
    SURVIVE_FRESH of the distinct states they had without a flood (`calm`, the sweep's rate-0
    flight; without one, of the states the simulator sent)."""
    fresh = r["telemetry"] / max(1.0, r["telemetry_sent"])
    ref = calm["telemetry"] / max(1.0, calm["telemetry_sent"]) if calm else 1.0
    return r["active_at_end"] and fresh >= SURVIVE_FRESH * ref


def sweep(rates, seconds: float, control_hz: float, baseline_root=None, rx=None, stop_after_failures: int = 2) -> list[dict]:
    out, failures, calm = [], 0, None
    for rate in rates:
        try:
            r = fly(rate, seconds, control_hz, baseline_root, rx)
        except (RuntimeError, OSError, ValueError, KeyError) as exc:  # a flight that did not happen is a failure, not the end
            r = {"rate": rate, "error": f"{type(exc).__name__}: {exc}"[:200], "survived": False, "flood_rate": 0.0}
            out.append(r)
            print(format_row(r), file=sys.stderr, flush=True)
            failures += 1
            if failures >= stop_after_failures:
                break
            continue
        if rate == 0:
            calm = r
        r["survived"] = survived(r, calm)
        out.append(r)
        print(format_row(r), file=sys.stderr, flush=True)
        failures = 0 if r["survived"] else failures + 1
        if failures >= stop_after_failures:
            break
    return out


HEADER = f"{'set rate/s':>10s} {'achieved':>9s} {'outcome':>20s} {'cmd %':>6s} {'hb got/sent':>12s} {'telemetry got/sent':>19s} {'age p50/p99 ms':>15s} {'kernel drops':>12s} {'overflow':>9s} {'foreign':>9s} {'CPU %':>6s} {'wait ms/s':>9s} {'sim tx/s':>8s}"


def format_row(r: dict) -> str:
    if "error" in r:
        return f"{r['rate']:10.0f} {'':9s} FAILED: {r['error']}"
    outcome = ("survived" if r["survived"] else "FAILED " + ("FC_LOST" if r["fc_lost"] else ">".join(r["after_active"]) or r["final_mode"]))
    hb = f"{r['heartbeats'] if r['heartbeats'] is not None else '?'}/{r['heartbeats_sent']:.0f}"
    return (f"{r['rate']:10.0f} {r['flood_rate']:9.0f} {outcome:>20s} {100 * r['commanded']:6.1f} {hb:>12s} {r['telemetry']:>9d}/{r['telemetry_sent']:<9.0f} "
            f"{r['age_p50_us'] / 1e3:7.2f}/{r['age_p99_us'] / 1e3:<7.2f} {str(r['kernel_drops']):>12s} {str(r['buffer_overflows']):>9s} {r['foreign']:9d} {r['cpu_pct']:6.1f} {r['runqueue_ms_per_s']:9.0f} {r['sim_tx_per_s'] or float('nan'):8.0f}")  # fmt: skip


def highest_survived(rows) -> float:
    best = 0.0
    for r in rows:
        if not r["survived"]:
            break
        best = max(best, r["flood_rate"])
    return best


def run(quick: bool = False) -> dict:
    """For `hexa-offboard bench`: the sweep with the fast path, and with HEXA_OFFBOARD_RX=pymavlink."""
    rates = (0, 5000, 20000, 50000) if quick else DEFAULT_RATES
    seconds = 2.0 if quick else 4.0
    ours = sweep(rates, seconds, 250.0)
    base = sweep(rates, seconds, 250.0, rx="pymavlink")
    note = "; ".join(f"{r['rate']:.0f}/s: " + (r["error"] if "error" in r else f"{'ok' if r['survived'] else 'FAILED'} age p99 {r['age_p99_us'] / 1e3:.1f} ms drops {r['kernel_drops']} CPU {r['cpu_pct']:.0f} %") for r in ours)
    return {"flood_highest_rate_survived": {"median": highest_survived(ours), "p99": None, "unit": "dgram/s", "baseline_median": highest_survived(base),
                                            "higher_is_better": True, "note": "fast path: " + note + " (baseline: HEXA_OFFBOARD_RX=pymavlink)"}}  # fmt: skip


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--flooder"]:
        return _flooder(argv[1:])
    if argv[:1] == ["--sim"]:
        return _sim_with_reuseport(argv[1:])
    p = argparse.ArgumentParser(prog="python -m bench.flood", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rates", type=float, nargs="+", default=list(DEFAULT_RATES), help="flood rates to fly, datagrams/s (0: none)")
    p.add_argument("--seconds", type=float, default=4.0, help="flood window per flight")
    p.add_argument("--rate-hz", type=float, default=250.0, help="control and telemetry rate")
    p.add_argument("--baseline-root", help="run the service from this checkout instead")
    p.add_argument("--rx", choices=["pymavlink"], help="HEXA_OFFBOARD_RX for the service")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    print(f"command: python -m bench.flood {' '.join(argv)}")
    print(HEADER)
    rows = sweep(args.rates, args.seconds, args.rate_hz, args.baseline_root, args.rx, stop_after_failures=len(args.rates))
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            print(format_row(r))
    print(f"highest flood rate survived: {highest_survived(rows):.0f} datagrams/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
