"""`hexa-offboard run`: the offboard service."""

from __future__ import annotations

from hexa_offboard.paths import default_config

HELP = "run the offboard control service against a flight controller (or the simulator)"
DESCRIPTION = """\
Connect to the flight controller named in the deployment YAML, wait for its heartbeat, request
the telemetry rates, stream setpoints and (if the YAML allows: handshake.auto_offboard /
auto_arm, off by default) ask for OFFBOARD and arm; then fly the mission with the geometric
SE(3) controller and the control allocator at control.rate_hz (250 Hz by default), land, and
stop. The pilot can take over at any time by leaving OFFBOARD: the service stops commanding at
once. SIGINT/SIGTERM land first (failsafe.on_signal: land) or stop streaming (stop); a second
signal always stops streaming. With setpoints.enabled, other processes can steer the vehicle
with live MAVLink position + attitude setpoints on a loopback endpoint (docs/api.md); the
Python API (hexa_offboard.api) runs this same service from your own asyncio program.

Writes a flight log (one CSV row per tick), a .tlog of the MAVLink traffic, events.log and
summary.json into a new folder under logging.dir (default ./logs), and prints a status line
every logging.status_interval_s.

Exit codes: 0 mission done, pilot took over, or stopped by a signal; 1 a failsafe ended the run
(stale telemetry, lost flight controller, refused handshake, failsafe descent); 2 bad
configuration. See docs/service.md.

examples:
  hexa-offboard run --config config/sitl.yaml            # against `hexa-offboard sim`
  hexa-offboard run --config config/px4_serial_example.yaml --log-dir /var/log/hexa-offboard
  hexa-offboard run --config config/sitl.yaml --connection udpin:0.0.0.0:14540
"""


def add_arguments(p) -> None:
    p.add_argument("--config", default=default_config("sitl.yaml"), help="deployment YAML (default: %(default)s)")
    p.add_argument("--connection", metavar="STR", help="override link.connection (udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, DEVICE,BAUD)")
    p.add_argument("--log-dir", metavar="DIR", help="override logging.dir")
    p.add_argument("--rate", type=float, metavar="HZ", help="override control.rate_hz")
    p.add_argument("--loop", choices=("auto", "asyncio", "uvloop"), help="event loop: uvloop if installed (auto, the default; or $HEXA_OFFBOARD_LOOP), asyncio, or uvloop")
    p.add_argument("--uvloop", action="store_true", help="the same as --loop uvloop (pip install 'hexa-offboard[fast]')")
    p.add_argument("--lockstep", action="store_true", help="run on the simulator's clock (sim --lockstep with --lockstep-step = 1/rate; tests and demos only)")


def load_with_overrides(args):
    from dataclasses import replace

    from hexa_offboard.config import load_deployment
    from hexa_offboard.errors import ConfigError
    from hexa_offboard.mavlink.endpoint import parse_connection

    dep = load_deployment(args.config)
    if args.connection:
        ep = parse_connection(args.connection, source="command line", key="--connection")
        dep = replace(dep, link=replace(dep.link, endpoint=ep))
    if args.rate is not None:
        if not 10.0 <= args.rate <= 1000.0:
            raise ConfigError(f"must be in [10, 1000] Hz, got {args.rate:g}", source="command line", key="--rate")
        dep = replace(dep, control=replace(dep.control, rate_hz=args.rate))
    return dep


def run(args) -> int:
    from hexa_offboard import eventloop
    from hexa_offboard.offboard import OffboardService

    dep = load_with_overrides(args)
    clock = None
    if args.lockstep:
        from hexa_offboard.offboard import LockstepClock

        clock = LockstepClock(1.0 / dep.control.rate_hz)
    service = OffboardService(dep, log_dir=args.log_dir, clock=clock)
    return eventloop.run(service.run(), "uvloop" if args.uvloop else args.loop)
