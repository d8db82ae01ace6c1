"""Fly a figure eight with a changing attitude through the Python API (hexa_offboard.api).

    hexa-offboard sim                                    # terminal 1: the loopback simulator
    python examples/api_figure.py --config config/sitl.yaml

Take-off, a goto to a tilted, yawed pose, a figure eight (a lemniscate) while the vehicle rolls
and yaws with it (a fully-actuated vehicle holds any attitude within its limits while it moves),
then land. Prints summary.json's verdict as JSON at the end; exit code 0 when the flight was ok.
`--lockstep` runs on the simulator's clock (`sim --lockstep`; the tests use it).
"""

import argparse
import asyncio
import json
import math
import sys

from hexa_offboard.api import Attitude, FlightEnded, PositionNed, Vehicle


def figure_eight(t: float, size_m: float = 0.6, period_s: float = 8.0, height_m: float = 1.2):
    """The pose at t: a lemniscate of Gerono in the north-east plane, rolling and yawing with it."""
    w = 2.0 * math.pi / period_s
    pos = PositionNed(size_m * math.sin(w * t), 0.5 * size_m * math.sin(2.0 * w * t), -height_m)
    att = Attitude(roll_deg=8.0 * math.sin(w * t), pitch_deg=0.0, yaw_deg=30.0 * math.sin(w * t))
    return pos, att


async def fly(args) -> int:
    clock = None
    if args.lockstep:
        from hexa_offboard.config import load_deployment
        from hexa_offboard.offboard import LockstepClock

        clock = LockstepClock(1.0 / load_deployment(args.config).control.rate_hz)
    async with await Vehicle.connect(args.config, log_dir=args.log_dir, clock=clock) as vehicle:
        try:
            await vehicle.takeoff(height_m=1.2)
            await vehicle.goto(PositionNed(0.0, 0.0, -1.2), Attitude(roll_deg=10.0, yaw_deg=20.0), tolerance_m=0.05, tolerance_deg=3.0)
            await vehicle.follow(figure_eight, duration_s=args.duration)
            await vehicle.land()
        except FlightEnded as exc:
            print(f"api_figure: {exc}", file=sys.stderr)
    s = vehicle.summary
    print(json.dumps({"exit_code": s["exit_code"], "final_mode": s["final_mode"], "verdict": s["verdict"], "run_dir": s["run_dir"]}))
    return s["exit_code"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="config/sitl.yaml", help="deployment YAML (default: %(default)s)")
    p.add_argument("--log-dir", help="override logging.dir")
    p.add_argument("--duration", type=float, default=12.0, help="figure time in s, with both 2 s ramps (default: %(default)s)")
    p.add_argument("--lockstep", action="store_true", help="run on the simulator's clock (sim --lockstep)")
    return asyncio.run(fly(p.parse_args()))


if __name__ == "__main__":
    sys.exit(main())
