"""What one physics step of the simulator costs, with the effects of sim/physics off and on,
and one whole step of the simulated flight controller.

Run: python -m bench.bench_physics [--quick] [--json]

The vehicle is config/sitl.yaml's (1.5 kg tilted hexarotor, the A2807 / 7040 hardware data),
in the air, its six motors commanded about hover with a slow rocking pattern (new commands every
4 ms, as the service sends them at 250 Hz), stepped at 1 kHz and put back level every simulated
second. Each sample is one Vehicle.step(0.001) (set_commands included on the steps that get one). Baseline: the same vehicle
with every effect off (PhysicsConfig.ideal(): rigid body, motor map, exact rotor lag). The
simulator's budget at 1 kHz is 1000 us per step for everything (physics, protocol, telemetry).

sim_step_px4_offboard is that everything, in process: the simulator's core (sim.core.SimCore,
config/sitl.yaml: px4-1.14, its default streams) armed in OFFBOARD, fed one SET_ATTITUDE_TARGET
and stepped 1 ms per sample, as under a 1 kHz service. Its baseline is the full-physics step
alone. The simulator's process at 1 kHz (bench_sitl's sim_1khz_* rows) adds the event loop,
the sockets and a wake-up per datagram on top.
"""

from __future__ import annotations

import os

import numpy as np
from pymavlink.dialects.v20 import common as mav

from bench.timing import bench_main, summary_us, time_calls
from hexa_offboard.mavlink.codec import Encoder
from hexa_offboard.motors import MotorMap
from sim.config import load_config
from sim.core import SimCore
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


def _time_sim_steps(cfg, steps):
    """SimCore as the flight controller of a 1 kHz offboard flight: per sample, one
    SET_ATTITUDE_TARGET (level, hover thrust) received and 1 ms stepped, telemetry included."""
    core = SimCore(cfg)
    link, addr = cfg.links[0].name, ("127.0.0.1", 14540)
    enc = Encoder(mav.MAVLink(None, srcSystem=255, srcComponent=190), cfg.system_id, cfg.component_id)
    hover = (0.0, 0.0, -core.params["MPC_THR_HOVER"])

    def one(reset=False):
        if reset:  # back to the hover high up every simulated second: it never lands
            core.vehicle.x = x0
        core.receive(link, enc.attitude_target(int(core.time * 1000), (1.0, 0.0, 0.0, 0.0), hover), addr)
        core.advance(core.time + 0.001)
        core.take_outgoing()

    for _ in range(500):  # the offboard hand-shake: setpoints first, then the mode and arming
        one()
    for frame in (enc.set_mode_offboard(), enc.arm()):
        core.receive(link, frame, addr)
        for _ in range(100):
            one()
    if not core.autopilot.armed or core.autopilot.mode_name != "OFFBOARD":
        raise RuntimeError(f"the simulated PX4 did not arm in OFFBOARD ({core.autopilot.mode_name})")
    x = list(core.vehicle.x)
    x[11] = -1000.0  # high up, level, still (the autopilot's estimate is the truth)
    core.vehicle.x, core.vehicle.landed = tuple(x), False
    x0 = core.vehicle.x
    return time_calls(one, [(k % 1000 == 0,) for k in range(steps)])


def run(quick: bool = False) -> dict:
    cfg = load_config(SITL_YAML)
    steps = 3000 if quick else 20000
    cmds = _commands(cfg, 500)
    ideal = _time_steps(_flying_vehicle(cfg, PhysicsConfig.ideal()), cmds, steps)
    full = _time_steps(_flying_vehicle(cfg, cfg.physics), cmds, steps)
    sim = _time_sim_steps(cfg, steps)
    res = {
        "vehicle_step_ideal": summary_us(ideal),
        "vehicle_step_full_physics": summary_us(full, ideal),
        "sim_step_px4_offboard": summary_us(sim, full),
    }
    res["vehicle_step_ideal"]["note"] = "rigid body (RKMK4), motor map, exact rotor-speed lag; every effect off"
    res["vehicle_step_full_physics"]["note"] = f"{cfg.physics.describe()}; ratio = ideal / full"
    res["sim_step_px4_offboard"]["note"] = (f"SimCore as {cfg.autopilot} in OFFBOARD: one SET_ATTITUDE_TARGET parsed and handled, 1 ms of its controllers, "
                                            "physics and telemetry; baseline: the full-physics step alone; ratio = physics / everything")  # fmt: skip
    return res


def main(argv=None) -> None:
    bench_main("bench.bench_physics", run, __doc__, argv)


if __name__ == "__main__":
    main()
