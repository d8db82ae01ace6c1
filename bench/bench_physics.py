"""What one physics step of the simulator costs, with the effects of sim/physics off and on.

Run: python -m bench.bench_physics [--quick] [--json]

The vehicle is config/sitl.yaml's (1.5 kg tilted hexarotor, the A2807 / 7040 hardware data),
in the air, its six motors commanded about hover with a slow rocking pattern (new commands every
4 ms, as the service sends them at 250 Hz), stepped at 1 kHz and put back level every simulated
second. Each sample is one Vehicle.step(0.001) (set_commands included on the steps that get one). Baseline: the same vehicle
with every effect off (PhysicsConfig.ideal(): rigid body, motor map, exact rotor lag). The
simulator's budget at 1 kHz is 1000 us per step for everything (physics, protocol, telemetry).
"""

from __future__ import annotations

import os

import numpy as np

from bench.timing import bench_main, summary_us, time_calls
from hexa_offboard.motors import MotorMap
from sim.config import load_config
from sim.physics import PhysicsConfig
from sim.vehicle import Vehicle

SITL_YAML = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "config", "sitl.yaml")
H = 0.001


def _flying_vehicle(cfg, physics):
    v = Vehicle(cfg.airframe, cfg.motor_time_constant, cfg.ground_friction, (), physics)
    v.x = tuple([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0, 0.0, 0.0, -1000.0] + [0.0] * 6)
    v.landed = False
    return v


def _commands(cfg, n):
    af = cfg.airframe
    hover = af.mass * 9.81 / (-af.effectiveness[5]).sum()
    mm = MotorMap.from_airframe(af)
    t = np.arange(n) * 0.004
    return [mm.thrust_to_command(hover * (1.0 + 0.2 * np.sin(2 * np.pi * (0.5 * tk + np.arange(6) / 6.0)))) for tk in t]


def _time_steps(v, cmds, steps):
    calls = [((cmds[(k // 4) % len(cmds)] if k % 4 == 0 else None), k % 1000 == 0) for k in range(steps)]
    x0 = v.x

    def one(cmd, reset):
        if reset:  # back to a level hover high up every second: it never reaches the ground
            v.x = x0
        if cmd is not None:
            v.set_commands(cmd)
        v.step(H)

    return time_calls(one, calls)


def run(quick: bool = False) -> dict:
    cfg = load_config(SITL_YAML)
    steps = 3000 if quick else 20000
    cmds = _commands(cfg, 500)
    ideal = _time_steps(_flying_vehicle(cfg, PhysicsConfig.ideal()), cmds, steps)
    full = _time_steps(_flying_vehicle(cfg, cfg.physics), cmds, steps)
    res = {
        "vehicle_step_ideal": summary_us(ideal),
        "vehicle_step_full_physics": summary_us(full, ideal),
    }
    res["vehicle_step_ideal"]["note"] = "rigid body (RKMK4), motor map, exact rotor-speed lag; every effect off"
    res["vehicle_step_full_physics"]["note"] = f"{cfg.physics.describe()}; ratio = ideal / full"
    return res


def main(argv=None) -> None:
    bench_main("bench.bench_physics", run, __doc__, argv)


if __name__ == "__main__":
    main()
