"""`hexa-offboard demo`: the whole loop on one machine, two processes on loopback."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import sys
import time

from hexa_offboard.childproc import Child
from hexa_offboard.paths import default_config, new_run_folder, sitl_config_for

HELP = "fly the default mission against the loopback simulator and report how well it tracked"
DESCRIPTION = """\
Start the MAVLink loopback simulator (`python -m sim`) and the offboard service (`hexa-offboard
run`) as two processes talking MAVLink 2 over UDP on 127.0.0.1, and let the service do what it
does on a vehicle: wait for the flight controller, request telemetry rates, stream setpoints,
switch to OFFBOARD, arm, take off, fly the mission of the deployment (config/sitl.yaml: the
paper's Section V reference on the 1.5 kg tilted hexarotor, its tumbling scaled to 0.05, as much
as stock PX4's allocator flies on this airframe's weaker reverse thrust), land and disarm. A live
status line shows the phase, tracking error, loop rate and timing while it flies.

Then it prints a summary: tracking errors measured after the take-off (RMS and maximum), the
commands sent, the control rate, tick lateness and state age (median, p99), the fraction of ticks
with a rotor at its thrust limit, and where the log and the plots are (plots need the `plot`
extra). --json prints {"ok", "interrupted", "final_mode", "reason", "verdict" (the limits the flight
broke, in words: docs/service.md `verdict`), "crash", "touchdown_speed_m_s", "position_rms_m",
"attitude_rms_deg", "max_position_error_m", "commands_sent", "control_rate_hz",
"tick_lateness_p50_us", "tick_lateness_p99_us", "state_age_p50_us", "saturated_fraction", "log"}
instead (the live status goes to stderr). "ok" is true only for a mission flown, landed and within
every verdict limit, and never after a crash. "crash" is the simulator's account of one
(simulator.physics.crash_limits: docs/simulator.md "Physics"), or null: the service cannot know
that the vehicle broke, its verdict may be clean.

--duration S sets how long the trajectory is flown (default: the YAML's
mission.trajectory.duration_s, 16 s; take-off and landing add about 15 s). --lockstep runs both
processes on the simulator's clock (deterministic, as fast as the machine allows).

Ctrl-C lands: the service lands the vehicle and the demo shows it doing so, then prints the
summary and where the log is; a second Ctrl-C makes the service stop streaming at once.

--mission contact flies config/contact_sitl.yaml instead (or --config, a contact mission): the
vehicle pushes a tool on a wall tilted 30 deg from vertical with a 2 N normal force. It runs in
lockstep with the simulator in this process (over UDP on 127.0.0.1), so that the simulator's
truth can be read at every tick, and prints the force tracking against the true contact force
(RMS and peak over the hold), the contact time, the attitude error in contact and the wrench
estimate's error; truth.csv goes beside the flight log, and the plots include contact.png
(docs/interaction.md).

Exit codes: 0 the mission was flown and landed, 1 it was not, 2 bad configuration, 130 Ctrl-C.

examples:
  hexa-offboard demo
  hexa-offboard demo --duration 30 --json
  hexa-offboard demo --rate 500
  hexa-offboard demo --lockstep --log-dir /tmp/demo
  hexa-offboard demo --mission contact
"""

_LISTEN_RE = re.compile(r"listening on UDP ([\d.]+):(\d+)")
_LOGS_RE = re.compile(r"logs in (.+)$")


def add_arguments(p) -> None:
    p.add_argument("--config", default=default_config("sitl.yaml"), help="deployment with a simulator section (default: %(default)s)")
    p.add_argument("--duration", type=float, metavar="S", help="seconds of trajectory (overrides mission.trajectory.duration_s)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (status to stderr)")
    p.add_argument("--log-dir", metavar="DIR", help="where the demo folder goes (default: the YAML's logging.dir)")
    p.add_argument("--rate", type=float, metavar="HZ", help="control rate (overrides control.rate_hz; the service must hold 500)")
    p.add_argument("--lockstep", action="store_true", help="run on the simulator's clock instead of real time")
    p.add_argument("--no-plots", action="store_true", help="do not draw the figures")
    p.add_argument("--mission", choices=("default", "contact"), default="default",
                   help="default: the deployment's mission; contact: push on a wall with a controlled force (config/contact_sitl.yaml unless --config)")
    p.add_argument(
        "--fc", choices=tuple(FC_OUTPUTS), default=None,
        help="the flight controller the simulator behaves like, and the output the service flies it with: "
        "px4-1.14 (attitude + 3-D thrust, from the parameter file fc-setup writes for the airframe; the default), "
        "px4-1.13 (per-motor #139 through a pass-through mixer: no safe fallback), ardupilot (per-motor #139 through the "
        "Lua bridge fc-setup writes, on config/ardupilot_sitl.yaml unless --config is given); default: the YAML's simulator.autopilot",
    )


# --fc -> the output that flies it (docs/flight-controllers.md)
FC_OUTPUTS = {"px4-1.14": "attitude_thrust", "px4-1.13": "motors", "ardupilot": "motors"}


def _prepare(args):
    """Validate the deployment and write the demo's copy (airframe path absolute, overrides;
    with --fc the simulator's profile, the matching output, and for px4-1.14 the parameter file
    fc-setup writes for the airframe, which the simulated PX4 loads)."""
    import yaml

    from hexa_offboard.config import load_deployment
    from hexa_offboard.errors import ConfigError
    from hexa_offboard.yamlcheck import load_yaml_file

    args.config = sitl_config_for(getattr(args, "fc", None), args.config)  # --fc ardupilot: config/ardupilot_sitl.yaml
    dep = load_deployment(args.config)
    data = load_yaml_file(args.config)
    if "simulator" not in data:
        raise ConfigError("the demo needs a `simulator:` section (see config/sitl.yaml)", source=args.config, key="simulator")
    from sim.config import load_config

    load_config(args.config)  # the simulator's section, read now: its errors name this file, not the demo's copy
    if isinstance(data.get("airframe"), str) and not os.path.isabs(data["airframe"]):
        data["airframe"] = os.path.join(os.path.dirname(os.path.abspath(args.config)), data["airframe"])
    if args.duration is not None:
        traj = data.setdefault("mission", {}).setdefault("trajectory", {})
        traj["duration_s"] = args.duration
    if args.rate is not None:
        data.setdefault("control", {})["rate_hz"] = args.rate
    fc = getattr(args, "fc", None) or data.get("simulator", {}).get("autopilot", "px4-1.14")
    if getattr(args, "fc", None):
        data["simulator"]["autopilot"] = fc
        data.setdefault("control", {})["output"] = FC_OUTPUTS[fc]
    folder = new_run_folder(args.log_dir or dep.logging.dir, "demo")
    if fc == "px4-1.14" and not data["simulator"].get("params_file"):
        # the simulated PX4 flies from the very file a user loads into QGroundControl
        from hexa_offboard.fc_setup import px4 as px4_setup

        px4_setup.write_files(dep, os.path.join(folder, "fc"))
        data["simulator"]["params_file"] = os.path.abspath(os.path.join(folder, "fc", "px4.params"))
    if fc == "ardupilot" and not data["simulator"].get("params_file"):
        # the simulated ArduPilot boots from its defaults, loads the parameter file and runs the
        # scripts from the folder fc-setup writes (the SD card's APM/scripts)
        from hexa_offboard.fc_setup import ardupilot as ardupilot_setup

        ardupilot_setup.write_files(dep, os.path.join(folder, "fc"))
        data["simulator"].update(params_file=os.path.abspath(os.path.join(folder, "fc", "hexa_offboard.param")),
                                 ardupilot_scripts=os.path.abspath(os.path.join(folder, "fc", "scripts")), airframe_params=False)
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

    if getattr(args, "mission", "default") == "contact":
        from hexa_offboard.commands.contact import run_demo

        if args.config == default_config("sitl.yaml"):
            args.config = default_config("contact_sitl.yaml")
        for flag, value in (("--duration", args.duration), ("--rate", args.rate), ("--fc", args.fc)):
            if value is not None:
                raise ConfigError("not with --mission contact (its deployment sets it)", source="command line", key=flag)
        say = (lambda s: print(s, file=sys.stderr, flush=True)) if args.json else (lambda s: print(s, flush=True))
        return run_demo(args, say)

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
    code, run_dir = 130, None
    ctrl_c = _CtrlC()
    previous = signal.signal(signal.SIGINT, ctrl_c)
    try:
        if args.lockstep:
            sim = ctrl_c.add(Child(sim_cmd + ["--lockstep", "--lockstep-step", repr(1.0 / rate), "--bind", "companion=127.0.0.1:0"], new_session=True))
            links = sim.wait_ready(30.0)
            if not links or "companion" not in links:
                raise HexaError("the simulator did not start: " + " / ".join(sim.tail(3)))
            host, port = links["companion"]
            service = ctrl_c.add(Child(service_cmd + ["--lockstep", "--connection", f"udpout:{host}:{port}"], new_session=True), service=True)
            first = None
        else:
            service = ctrl_c.add(Child(service_cmd + ["--connection", "udpin:127.0.0.1:0"], new_session=True), service=True)
            m = service.wait_line(_LISTEN_RE, 30.0)
            if m is None:
                raise HexaError("the service did not start: " + " / ".join(service.tail(3)))
            sim = ctrl_c.add(Child(sim_cmd + ["--bind", "companion=127.0.0.1:0", "--send-to", f"companion={m.group(1)}:{m.group(2)}"], new_session=True))
            first = _LOGS_RE.search(m.string)
            run_dir = first.group(1).strip() if first else None
        say(f"hexa-offboard demo: simulator and service running on 127.0.0.1 ({'lockstep' if args.lockstep else 'real time'}); flying {dep.mission.trajectory.type} on {dep.airframe.name}; Ctrl-C lands")
        code, run_dir = _follow(service, say, live, tty, 3.0 * _expected_duration(dep) + 30.0, run_dir, ctrl_c)
    except KeyboardInterrupt:  # Ctrl-C before the service was running: nothing is flying
        say("hexa-offboard demo: interrupted before the flight; stopping")
    finally:
        ctrl_c.stopping = True  # from here a Ctrl-C only hurries the shutdown along
        for child in (service, sim):
            if child is not None:
                child.stop()
        signal.signal(signal.SIGINT, previous)
    # The simulator's closing line says whether the vehicle crashed (the service cannot know).
    line = sim.wait_line(lambda text: text if "crashed at" in text else None, 5.0) if sim is not None else None  # None at its end of output
    crash = line.split("; ")[-1] if line else None
    return _report(args, code, run_dir, say, folder, interrupted=ctrl_c.count > 0, crash=crash)


class _CtrlC:
    """SIGINT during the demo. The first Ctrl-C is passed to the service, which lands the vehicle
    (failsafe.on_signal: land) while the demo keeps relaying what it does; the second is passed
    on too, and the service stops streaming at once; a third kills both processes. The handler
    only signals the children: the relay loop prints what happened (`news`)."""

    MESSAGES = (
        "hexa-offboard demo: Ctrl-C: the service is landing the vehicle (Ctrl-C again to stop streaming at once)",
        "hexa-offboard demo: Ctrl-C again: the service stops streaming now",
        "hexa-offboard demo: Ctrl-C a third time: killing the service and the simulator",
    )

    def __init__(self):
        self.count = 0
        self.told = 0
        self.children: list = []
        self.service = None
        self.stopping = False

    def add(self, child, service: bool = False):
        self.children.append(child)
        if service:
            self.service = child
        return child

    def __call__(self, signum, frame) -> None:
        self.count += 1
        if self.service is None and not self.stopping:
            raise KeyboardInterrupt  # nothing is flying yet
        if self.count <= 2 and self.service is not None:
            self.service.signal(signal.SIGINT)
        else:
            for child in self.children:
                if child.popen.poll() is None:
                    child.popen.kill()

    def news(self) -> list[str]:
        out = list(self.MESSAGES[self.told : min(self.count, len(self.MESSAGES))])
        self.told = max(self.told, min(self.count, len(self.MESSAGES)))
        return out


def _follow(service, say, live, tty, timeout, run_dir=None, ctrl_c=None):
    """Relay the service's output until it exits; returns (exit code, its run folder)."""
    end = time.monotonic() + timeout
    last_status = 0.0
    signalled = False
    while True:
        line = service.next_line(0.5)
        for news in ctrl_c.news() if ctrl_c is not None else ():
            if tty:
                live.write("\r\033[K")
            say(news)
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


def _report(args, code, run_dir, say, folder, interrupted=False, crash=None) -> int:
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
    verdict = summary.get("verdict") or {}
    ok = code == 0 and summary.get("final_mode") == "DONE" and bool(summary.get("ok")) and not interrupted and crash is None
    result = {
        "ok": ok,
        "interrupted": interrupted,
        "final_mode": summary.get("final_mode"),
        "reason": summary.get("reason"),
        "verdict": verdict.get("reasons", []),
        "crash": crash,
        "touchdown_speed_m_s": verdict.get("touchdown_speed_m_s"),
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

        from hexa_offboard.commands.plot import NothingToPlot, make_plots

        try:
            plots = make_plots(log_path, os.path.join(run_dir, "plots"))
        except (MissingExtraError, NothingToPlot) as exc:
            say(f"hexa-offboard demo: no plots: {exc}")
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print_summary(result, summary, metrics, plots, folder, say)
    return 130 if interrupted else 0 if ok else 1


def _fmt(v, scale=1.0, digits=3):
    return "n/a" if v is None else f"{v * scale:.{digits}f}"


def _print_summary(r, summary, metrics, plots, folder, say):
    say("")
    outcome = "mission flown and landed" if r["ok"] else f"mission NOT completed ({summary.get('final_mode', 'no summary')}: {summary.get('reason', '')})"
    if summary.get("final_mode") == "DONE" and r["verdict"]:
        outcome = "landed, but the flight was not ok: " + "; ".join(r["verdict"])
    if r["interrupted"]:
        outcome = f"interrupted by Ctrl-C; the service ended in {summary.get('final_mode', 'no summary')}: {summary.get('reason', '')}"
    if r["crash"]:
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
    say(f"  rotors at a thrust limit on {_fmt(r['saturated_fraction'], 100, 1)} % of commanded ticks; touchdown {_fmt(r['touchdown_speed_m_s'], 1, 2)} m/s")
    say(f"  log: {r['log'] or 'none (the service wrote no flight log)'}")
    if plots:
        say(f"  plots: {os.path.dirname(plots[0])} ({', '.join(os.path.basename(p) for p in plots)})")
    say(f"  demo folder: {folder}")
