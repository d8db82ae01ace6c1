"""`hexa-offboard demo`: the whole loop on one machine, two processes on loopback."""

from __future__ import annotations

import json
import math
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

from hexa_offboard.paths import default_config

HELP = "fly the default mission against the loopback simulator and report how well it tracked"
DESCRIPTION = """\
Start the MAVLink loopback simulator (`python -m sim`) and the offboard service (`hexa-offboard
run`) as two processes talking MAVLink 2 over UDP on 127.0.0.1, and let the service do what it
does on a vehicle: wait for the flight controller, request telemetry rates, stream setpoints,
switch to OFFBOARD, arm, take off, fly the mission of the deployment (config/sitl.yaml: the
paper's Section V reference on the 1.5 kg tilted hexarotor), land and disarm. A live status line
shows the phase, tracking error, loop rate and timing while it flies.

Then it prints a summary: tracking errors measured after the take-off (RMS and maximum), the
commands sent, the control rate, tick lateness and state age (median, p99), the fraction of ticks
with a rotor at its thrust limit, and where the log and the plots are (plots need the `plot`
extra). --json prints {"ok", "position_rms_m", "attitude_rms_deg", "max_position_error_m",
"commands_sent", "control_rate_hz", "tick_lateness_p50_us", "tick_lateness_p99_us",
"state_age_p50_us", "saturated_fraction", "log", "crash"} instead (the live status goes to stderr);
"crash" is the simulator's account of a crash (sim/physics crash limits), or null, and a crash
is never "ok".

--duration S sets how long the trajectory is flown (default: the YAML's
mission.trajectory.duration_s, 16 s; take-off and landing add about 15 s). --lockstep runs both
processes on the simulator's clock (deterministic, as fast as the machine allows).

Exit codes: 0 the mission was flown and landed, 1 it was not, 2 bad configuration.

examples:
  hexa-offboard demo
  hexa-offboard demo --duration 30 --json
  hexa-offboard demo --rate 500
  hexa-offboard demo --lockstep --log-dir /tmp/demo
"""

READY_PREFIX = "hexa-offboard sim: ready"
_LISTEN_RE = re.compile(r"listening on UDP ([\d.]+):(\d+)")
_LOGS_RE = re.compile(r"logs in (.+)$")
_SIM_LINK_RE = re.compile(r"companion ([\d.]+):(\d+) ->")


def add_arguments(p) -> None:
    p.add_argument("--config", default=default_config("sitl.yaml"), help="deployment with a simulator section (default: %(default)s)")
    p.add_argument("--duration", type=float, metavar="S", help="seconds of trajectory (overrides mission.trajectory.duration_s)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (status to stderr)")
    p.add_argument("--log-dir", metavar="DIR", help="where the demo folder goes (default: the YAML's logging.dir)")
    p.add_argument("--rate", type=float, metavar="HZ", help="control rate (overrides control.rate_hz; the service must hold 500)")
    p.add_argument("--lockstep", action="store_true", help="run on the simulator's clock instead of real time")
    p.add_argument("--no-plots", action="store_true", help="do not draw the figures")


def _child_env() -> dict:
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


class _Child:
    """A child process whose stdout lines are read into a queue by a thread."""

    def __init__(self, cmd, name):
        self.name = name
        self.popen = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_child_env(), start_new_session=True)
        self.lines: queue.Queue = queue.Queue()
        self.tail: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.popen.stdout:
            line = line.rstrip("\n")
            self.tail = (self.tail + [line])[-20:]
            self.lines.put(line)
        self.lines.put(None)

    def wait_line(self, pattern, timeout):
        end = time.monotonic() + timeout
        while True:
            try:
                line = self.lines.get(timeout=max(0.0, end - time.monotonic()))
            except queue.Empty:
                return None
            if line is None:
                return None
            m = pattern.search(line) if hasattr(pattern, "search") else (line if line.startswith(pattern) else None)
            if m:
                return m

    def signal(self, sig):
        if self.popen.poll() is None:
            self.popen.send_signal(sig)

    def stop(self, timeout=15.0) -> int:
        self.signal(signal.SIGINT)
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            return self.popen.wait(5)


def _prepare(args):
    """Validate the deployment and write the demo's copy (airframe path absolute, overrides)."""
    import yaml

    from hexa_offboard.config import load_deployment
    from hexa_offboard.errors import ConfigError
    from hexa_offboard.yamlcheck import load_yaml_file

    dep = load_deployment(args.config)
    data = load_yaml_file(args.config)
    if "simulator" not in data:
        raise ConfigError("the demo needs a `simulator:` section (see config/sitl.yaml)", source=args.config, key="simulator")
    if isinstance(data.get("airframe"), str) and not os.path.isabs(data["airframe"]):
        data["airframe"] = os.path.join(os.path.dirname(os.path.abspath(args.config)), data["airframe"])
    if args.duration is not None:
        traj = data.setdefault("mission", {}).setdefault("trajectory", {})
        traj["duration_s"] = args.duration
    if args.rate is not None:
        data.setdefault("control", {})["rate_hz"] = args.rate
    base = args.log_dir or dep.logging.dir
    folder = os.path.join(base, time.strftime("demo-%Y%m%d-%H%M%S"))
    k = 1
    while os.path.exists(folder):
        k += 1
        folder = os.path.join(base, time.strftime("demo-%Y%m%d-%H%M%S") + f"-{k}")
    os.makedirs(folder)
    path = os.path.join(folder, "deployment.yaml")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"# written by hexa-offboard demo from {os.path.abspath(args.config)}\n")
        yaml.safe_dump(data, fh, sort_keys=False)
    try:
        dep = load_deployment(path)  # the overrides must be valid too (e.g. --duration vs ramp_s)
    except ConfigError as exc:
        shutil.rmtree(folder, ignore_errors=True)
        raise ConfigError(f"{exc.reason} (with --duration/--rate applied to {args.config})", source="command line", key=exc.key) from None
    return dep, path, folder


def _expected_duration(dep) -> float:
    m = dep.mission
    traj = m.trajectory
    flight = traj.duration_s if traj.type != "waypoints" else sum(w.transit_s + w.hold_s for w in traj.waypoints)
    return 5.0 + m.takeoff_duration_s + flight + m.stop_s + m.level_s + 2.0 * m.takeoff_height_m / m.land_speed_m_s + m.settle_s


def run(args) -> int:
    from hexa_offboard.errors import ConfigError, HexaError

    if args.duration is not None and not args.duration > 0:
        raise ConfigError("must be > 0", source="command line", key="--duration")
    dep, yaml_path, folder = _prepare(args)
    say = (lambda s: print(s, file=sys.stderr, flush=True)) if args.json else (lambda s: print(s, flush=True))
    live = sys.stderr if args.json else sys.stdout
    tty = live.isatty()
    rate = dep.control.rate_hz
    service_cmd = [sys.executable, "-m", "hexa_offboard", "run", "--config", yaml_path, "--log-dir", folder]
    sim_cmd = [sys.executable, "-m", "sim", "--config", yaml_path, "--bind", "gcs=127.0.0.1:0", "--status-interval", "3600"]
    sim = service = None
    try:
        if args.lockstep:
            sim = _Child(sim_cmd + ["--lockstep", "--lockstep-step", repr(1.0 / rate), "--bind", "companion=127.0.0.1:0"], "simulator")
            m = sim.wait_line(_SIM_LINK_RE, 30.0)
            if m is None:
                raise HexaError("the simulator did not start: " + " / ".join(sim.tail[-3:]))
            service = _Child(service_cmd + ["--lockstep", "--connection", f"udpout:{m.group(1)}:{m.group(2)}"], "service")
        else:
            service = _Child(service_cmd + ["--connection", "udpin:127.0.0.1:0"], "service")
            m = service.wait_line(_LISTEN_RE, 30.0)
            if m is None:
                raise HexaError("the service did not start: " + " / ".join(service.tail[-3:]))
            sim = _Child(sim_cmd + ["--bind", "companion=127.0.0.1:0", "--send-to", f"companion={m.group(1)}:{m.group(2)}"], "simulator")
        first = _LOGS_RE.search(m.string) if not args.lockstep else None
        say(f"hexa-offboard demo: simulator and service running on 127.0.0.1 ({'lockstep' if args.lockstep else 'real time'}); flying {dep.mission.trajectory.type} on {dep.airframe.name}")
        code, run_dir = _follow(service, say, live, tty, 3.0 * _expected_duration(dep) + 30.0, first.group(1).strip() if first else None)
    except KeyboardInterrupt:
        if service is not None:
            service.signal(signal.SIGINT)  # it lands first
            try:
                service.popen.wait(60)
            except (subprocess.TimeoutExpired, KeyboardInterrupt):
                service.popen.kill()
        raise
    finally:
        for child in (service, sim):
            if child is not None:
                child.stop()
    # The simulator's closing line says whether the vehicle crashed (the service cannot know).
    crash = next((line.split("; ")[-1] for line in (sim.tail if sim is not None else ()) if "crashed at" in line), None)
    return _report(args, code, run_dir, say, folder, crash)


def _follow(service, say, live, tty, timeout, run_dir=None):
    """Relay the service's output until it exits; returns (exit code, its run folder)."""
    end = time.monotonic() + timeout
    last_status = 0.0
    signalled = False
    while True:
        try:
            line = service.lines.get(timeout=0.5)
        except queue.Empty:
            line = ""
        if line is None:
            break
        if time.monotonic() > end and not signalled:
            say("hexa-offboard demo: the mission is taking too long; asking the service to land")
            service.signal(signal.SIGTERM)
            signalled = True
            end = time.monotonic() + 60.0
        elif time.monotonic() > end:
            service.popen.kill()
        if not line:
            continue
        m = _LOGS_RE.search(line)
        if m and run_dir is None:
            run_dir = m.group(1).strip()
        text = line.removeprefix("hexa-offboard run: ")
        if text.startswith("t ") and " | " in text:
            if tty:
                live.write("\r\033[K" + text[:150])
                live.flush()
            elif time.monotonic() - last_status > 5.0:
                say("  " + text)
                last_status = time.monotonic()
        else:
            if tty:
                live.write("\r\033[K")
            say("  " + text)
    if tty:
        live.write("\r\033[K")
        live.flush()
    return service.popen.wait(), run_dir


def _report(args, code, run_dir, say, folder, crash=None) -> int:
    from hexa_offboard.flightlog import flight_metrics, read_flight_log

    summary = {}
    log_path = None
    if run_dir and os.path.isdir(run_dir):
        log_path = os.path.join(run_dir, "flight.csv")
        try:
            with open(os.path.join(run_dir, "summary.json"), encoding="utf-8") as fh:
                summary = json.load(fh)
        except (OSError, ValueError):
            summary = {}
    metrics = {}
    if log_path and os.path.exists(log_path):
        metrics = flight_metrics(read_flight_log(log_path))
    ok = code == 0 and summary.get("final_mode") == "DONE" and crash is None
    result = {
        "ok": ok,
        "crash": crash,
        "position_rms_m": metrics.get("position_rms_m"),
        "attitude_rms_deg": metrics.get("attitude_rms_deg"),
        "max_position_error_m": metrics.get("max_position_error_m"),
        "commands_sent": summary.get("commands_sent"),
        "control_rate_hz": summary.get("control_rate_hz"),
        "tick_lateness_p50_us": summary.get("tick_lateness_p50_us"),
        "tick_lateness_p99_us": summary.get("tick_lateness_p99_us"),
        "state_age_p50_us": summary.get("state_age_p50_us"),
        "saturated_fraction": metrics.get("saturated_fraction"),
        "log": log_path,
    }
    result = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in result.items()}
    plots = []
    if log_path and os.path.exists(log_path) and not args.no_plots:
        from hexa_offboard.errors import MissingExtraError

        try:
            from hexa_offboard.commands.plot import make_plots

            plots = make_plots(log_path, os.path.join(run_dir, "plots"))
        except MissingExtraError as exc:
            say(f"hexa-offboard demo: no plots: {exc}")
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print_summary(result, summary, metrics, plots, folder, say)
    return 0 if ok else 1


def _fmt(v, scale=1.0, digits=3):
    return "n/a" if v is None else f"{v * scale:.{digits}f}"


def _print_summary(r, summary, metrics, plots, folder, say):
    say("")
    outcome = "mission flown and landed" if r["ok"] else f"mission NOT completed ({summary.get('final_mode', 'no summary')}: {summary.get('reason', '')})"
    if r.get("crash"):
        outcome = f"the vehicle CRASHED ({r['crash']}); the service saw {summary.get('final_mode', 'no summary')}"
    say(f"hexa-offboard demo: {outcome}")
    say(
        f"  tracking after take-off: position RMS {_fmt(r['position_rms_m'], 100, 1)} cm (max {_fmt(r['max_position_error_m'], 100, 1)} cm), "
        f"attitude RMS {_fmt(r['attitude_rms_deg'], 1, 2)} deg (max {_fmt(metrics.get('max_attitude_error_deg'), 1, 2)} deg)"
    )
    say(
        f"  control loop: {_fmt(r['control_rate_hz'], 1, 1)} Hz, {r['commands_sent']} commands; tick lateness p50 {_fmt(r['tick_lateness_p50_us'], 1, 0)} us, "
        f"p99 {_fmt(r['tick_lateness_p99_us'], 1, 0)} us; state age p50 {_fmt(r['state_age_p50_us'], 1e-3, 2)} ms"
    )
    say(f"  rotors at a thrust limit on {_fmt(r['saturated_fraction'], 100, 1)} % of commanded ticks")
    say(f"  log: {r['log']}")
    if plots:
        say(f"  plots: {os.path.dirname(plots[0])} ({', '.join(os.path.basename(p) for p in plots)})")
    say(f"  demo folder: {folder}")
