"""The command line of the simulator: `hexa-offboard sim` and `python -m sim` (the same options)."""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import sys
import time
from dataclasses import replace

from hexa_offboard.errors import ConfigError, HexaError
from hexa_offboard.paths import default_config

HELP = "run the MAVLink loopback simulator (a PX4 flight-controller stand-in, per firmware profile)"
DESCRIPTION = """\
Simulate the airframe and its flight controller, speaking MAVLink 2 over UDP like PX4 SITL:
system 1, component 1, HEARTBEAT with MAV_TYPE_HEXAROTOR / MAV_AUTOPILOT_PX4 and PX4's custom
modes, telemetry streams, the parameter protocol. --fc picks the firmware it behaves like:
px4-1.14 (default: SET_ATTITUDE_TARGET with thrust_body, PX4's attitude/rate loops, control
allocator and failsafe; #139 ignored), px4-1.13 (#139 through a group-0 pass-through mixer) or
ardupilot (ArduCopter 4.5 with the 6-DoF scripting frame, running fc-setup's frame script and
per-motor Lua bridge in a real Lua 5.4; without --config it flies config/ardupilot_sitl.yaml).

Defaults (config/sitl.yaml): the companion link binds 127.0.0.1:14580 and sends to
127.0.0.1:14540 (run the service with udpin:127.0.0.1:14540); the GCS link binds 127.0.0.1:18570
and sends to 127.0.0.1:14550 (QGroundControl, MAVProxy). Each link answers whoever talks to it.
Real-time pacing; --speed runs faster, --lockstep steps time per companion datagram.

Runs until Ctrl-C or SIGTERM and prints a one-line status every few seconds. See
docs/simulator.md for every configuration key and the compatibility notes.

examples:
  hexa-offboard sim
  hexa-offboard sim --config config/sitl.yaml --speed 2
  hexa-offboard sim --event 'type=impulse at=10 force=0,3,0 duration=0.1' --event 'type=rotor_failure at=20 rotor=4'
  python -m sim --lockstep --lockstep-step 0.004
  hexa-offboard sim --fc px4-1.14 --params fc/px4.params
  hexa-offboard sim --fc ardupilot
"""

DEFAULT_CONFIG = default_config("sitl.yaml")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from sim.autopilots import PROFILES

    p.add_argument("--config", default=DEFAULT_CONFIG, help="deployment or simulator YAML (default: %(default)s)")
    p.add_argument("--fc", choices=tuple(PROFILES), help="autopilot profile (overrides simulator.autopilot; default px4-1.14)")
    p.add_argument("--params", metavar="FILE", help="QGC .params or MAVProxy parameter file to load (overrides simulator.params_file)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, help="real-time pacing at this many simulated seconds per second")
    pace.add_argument("--lockstep", action="store_true", help="advance time only per datagram from the companion link")
    p.add_argument("--lockstep-step", type=float, metavar="S", help="simulated seconds per lockstep datagram")
    p.add_argument("--event", action="append", default=[], metavar="SPEC",
                   help="scripted event as key=value tokens (repeatable), e.g. 'type=wind at=0 velocity=3,0,0 drag=0.4'")
    p.add_argument("--seed", type=int, help="seed of the fault and noise models")
    p.add_argument("--bind", action="append", default=[], metavar="LINK=HOST:PORT", help="override a link's local address")
    p.add_argument("--send-to", action="append", default=[], metavar="LINK=HOST:PORT", help="override a link's destination")
    p.add_argument("--status-interval", type=float, metavar="S", help="seconds between status lines")
    p.add_argument("--duration", type=float, metavar="S", help="stop after this many wall-clock seconds")
    p.add_argument("--quiet", action="store_true", help="no status lines (the ready line is still printed)")
    p.add_argument("--loop", choices=("auto", "asyncio", "uvloop"), help="event loop: uvloop if installed (auto, the default; or $HEXA_OFFBOARD_LOOP), asyncio, or uvloop")


def build_config(args):
    from hexa_offboard.yamlcheck import Section
    from sim.config import load_config, parse_address, parse_event_spec

    from hexa_offboard.paths import sitl_config_for

    args.config = sitl_config_for(args.fc, args.config)  # --fc ardupilot: config/ardupilot_sitl.yaml
    cfg = load_config(args.config)
    changes: dict = {}
    if args.fc is not None or args.params is not None:
        from sim.config import params_file_values

        fc = args.fc or cfg.autopilot
        params_file = os.path.abspath(args.params) if args.params else cfg.params_file
        if params_file:
            params_file_values(params_file, fc)
        try:
            from sim.autopilots import profile_class

            known = {d.name for d in profile_class(fc).PARAM_DEFS}
        except ValueError as exc:
            raise ConfigError(str(exc), source="command line") from None
        from sim.params import SIM_DEFS

        bad = sorted(set(cfg.params) - known - {d.name for d in SIM_DEFS})
        if bad:
            raise ConfigError(f"--fc {fc}: the configuration sets parameters {fc} does not have: {', '.join(bad)}", source=args.config)
        changes.update(autopilot=fc, params_file=params_file)
    if args.speed is not None:
        if not 0.0 < args.speed <= 1000.0:
            raise ConfigError("--speed must be in (0, 1000]", source="command line")
        changes.update(pacing="realtime", speed=args.speed)
    if args.lockstep:
        changes["pacing"] = "lockstep"
    if args.lockstep_step is not None:
        if not 0.0 < args.lockstep_step <= 1.0:
            raise ConfigError("--lockstep-step must be in (0, 1] s", source="command line")
        changes["lockstep_step"] = args.lockstep_step
    if args.event:
        changes["events"] = cfg.events + tuple(parse_event_spec(e, cfg.airframe.n_rotors) for e in args.event)
        from sim.config import check_surface_events

        check_surface_events(cfg.surfaces, changes["events"], "command line")
    if args.seed is not None:
        if args.seed < 0:
            raise ConfigError("--seed must be >= 0", source="command line")
        changes["faults"] = replace(cfg.faults, seed=args.seed)
    if args.status_interval is not None:
        if not args.status_interval > 0:
            raise ConfigError("--status-interval must be > 0", source="command line")
        changes["status_interval"] = args.status_interval
    links = {l.name: l for l in cfg.links}
    cli = Section({}, "command line")
    for option, field in (("--bind", "bind"), ("--send-to", "send_to")):
        for spec in getattr(args, field):
            name, sep, addr = spec.partition("=")
            if not sep or name not in links:
                raise ConfigError(f"{option} {spec!r}: expected LINK=HOST:PORT with LINK one of {', '.join(links)}",
                                  source="command line")
            links[name] = replace(links[name], **{field: parse_address(cli, option, addr, allow_zero=field == "bind")})
    changes["links"] = tuple(links.values())
    if changes.get("pacing", cfg.pacing) == "lockstep" and cfg.lockstep_link not in links:
        raise ConfigError(f"lockstep needs a link named {cfg.lockstep_link!r}", source="command line")
    return cfg.with_changes(**changes)


def run(args) -> int:
    cfg = build_config(args)
    from hexa_offboard import eventloop
    from sim.server import Simulator, format_links
    from hexa_offboard.childproc import READY_PREFIX

    if args.duration is not None and not args.duration > 0:
        raise ConfigError("--duration must be > 0", source="command line")

    sim = Simulator(cfg)

    async def main() -> None:
        await sim.start()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, sim.stop)
            except (NotImplementedError, RuntimeError):  # not the main thread / platform
                pass
        pacing = f"lockstep {cfg.lockstep_step:g}s/datagram" if cfg.pacing == "lockstep" else f"realtime x{cfg.speed:g}"
        print(f"{READY_PREFIX}; autopilot {cfg.autopilot}; airframe {cfg.airframe.name}; pacing {pacing}; {cfg.signing.describe()}; "
              f"{cfg.physics.describe()}; "
              f"links {format_links(sim)}", flush=True)
        if args.duration is not None:
            loop.call_later(args.duration, sim.stop)
        status = None if args.quiet else (lambda line: print(f"sim {line}", flush=True))
        await sim.run(on_status=status)

    started = time.perf_counter()
    try:
        eventloop.run(main(), args.loop)
    except KeyboardInterrupt:  # a second Ctrl-C while shutting down
        pass
    s = sim.snapshot()
    c = s.counters
    print(
        f"hexa-offboard sim: stopped after {time.perf_counter() - started:.1f} s wall, {s.time:.1f} s simulated; "
        f"rx {c['rx_datagrams']} tx {c['tx_datagrams']} datagrams"
        + (f"; {sim.core.vehicle.crash.describe()}" if s.crash else ""),
        flush=True,
    )
    return 0


def main(argv=None) -> int:
    """`python -m sim`: the same options and exit codes as `hexa-offboard sim`."""
    parser = argparse.ArgumentParser(prog="python -m sim", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except HexaError as exc:
        print(f"python -m sim: error: {exc}", file=sys.stderr)
        return exc.exit_code
