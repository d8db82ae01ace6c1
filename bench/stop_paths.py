"""How the vehicle ends on each way the service can stop (issue 13; the table in docs/safety.md).

    python -m bench.stop_paths [--fc px4-1.14 px4-1.13] [--config config/sitl.yaml] [--at 4]

Each stop path is flown in lockstep SITL over real UDP on 127.0.0.1 (the service in this
process, the simulator in a thread, a proxy between them that can cut the telemetry): the
deployment's own mission, stopped `--at` seconds into the trajectory (mid-figure, moving) in
each way. Once the service has ended, a client that sends no setpoints keeps stepping the
simulator until the vehicle has landed and disarmed, or 40 s more. The table gives what the
simulator saw: the height and speed at the stop, the hardest touch-down (vertical speed), who
landed it, and how long after the stop it was on the ground and disarmed. Every figure is simulated time: the same on any machine.

This is a measurement, not a test: its figures go into docs/safety.md with the command.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import tempfile
import time

import numpy as np
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from hexa_offboard.config import load_deployment  # noqa: E402
from hexa_offboard.offboard import LockstepClock, OffboardService  # noqa: E402
from hexa_offboard.service import Mode  # noqa: E402
from sim import SimulatorThread  # noqa: E402
from sim.client import MavClient  # noqa: E402
from sim.config import config_from_data  # noqa: E402

FC_OUTPUTS = {"px4-1.14": "attitude_thrust", "px4-1.13": "motors"}  # as `hexa-offboard demo --fc`
AFTER_S = 40.0  # simulated seconds after the service ended to let the flight controller finish

# path name -> (what the service is told, what it is expected to do)
PATHS = {
    "mission flown": "the mission ends: the service lands, then disarms (LAND if the disarm does not take)",
    "SIGINT": "one SIGINT: the service lands first, then disarms",
    "second SIGINT": "two SIGINTs: INTERRUPTED, hand-over to AUTO.LAND until the heartbeat shows it",
    "internal fault": "an exception in the service: FAULT, hand-over to AUTO.LAND",
    "telemetry lost": "the FC -> service direction cut: STALE_TELEMETRY after 0.5 s, hand-over asked (unconfirmable)",
    "killed": "the service stops dead (SIGKILL, power loss): nothing more is sent; the FC's offboard-loss failsafe",
}


class _Proxy(asyncio.DatagramProtocol):
    """service <-> proxy <-> simulator; `cut` drops the simulator -> service direction."""

    def __init__(self, sim_addr):
        self.sim_addr, self.client, self.cut = sim_addr, None, False
        self.transport = self.upstream = None

    async def start(self) -> int:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", 0))
        outer = self

        class Up(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):
                if outer.client is not None and (not outer.cut or _is_step_marker(data)):
                    outer.transport.sendto(data, outer.client)

        self.upstream, _ = await loop.create_datagram_endpoint(Up, remote_addr=self.sim_addr)
        return self.transport.get_extra_info("sockname")[1]

    def datagram_received(self, data, addr):
        self.client = addr
        self.upstream.sendto(data)


def _is_step_marker(data: bytes) -> bool:
    # SYSTEM_TIME (id 2) alone in a MAVLink 2 datagram: the lockstep pacing, not telemetry
    return len(data) >= 10 and data[0] == 0xFD and data[7] == 2 and data[8] == 0 and data[9] == 0


class _ActingClock(LockstepClock):
    """Calls act(now) before each tick: the stop is injected at the service's own simulated time."""

    def __init__(self, step, act):
        super().__init__(step)
        self.act = act

    async def wait_until(self, deadline):
        await super().wait_until(deadline)
        self.act(self.now())


def _deployment(config: str, fc: str, port: int, folder: str) -> dict:
    with open(config, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    if isinstance(data.get("airframe"), str) and not os.path.isabs(data["airframe"]):
        data["airframe"] = os.path.join(os.path.dirname(os.path.abspath(config)), data["airframe"])
    data.setdefault("link", {})["connection"] = f"udpout:127.0.0.1:{port}"
    data.setdefault("control", {})["output"] = FC_OUTPUTS[fc]
    data.setdefault("logging", {}).update(dir=os.path.join(folder, "logs"), status_interval_s=3600)
    data.setdefault("handshake", {}).update(auto_offboard=True, auto_arm=True)
    return data


def _simulator(data: dict, fc: str, folder: str, step: float) -> SimulatorThread:
    sim = dict(data.get("simulator", {}))
    sim["autopilot"] = fc
    sim["links"] = {"companion": {"bind": "127.0.0.1:0"}, "gcs": {"bind": "127.0.0.1:0"}}
    sim["pacing"] = {"mode": "lockstep", "lockstep_step": step}
    if fc == "px4-1.14" and not sim.get("params_file"):
        from hexa_offboard.fc_setup import px4 as px4_setup

        dep = load_deployment(_write(folder, "deployment-for-fc-setup.yaml", {k: v for k, v in data.items() if k != "simulator"}))
        px4_setup.write_files(dep, os.path.join(folder, "fc"))  # the file a user loads into QGroundControl
        sim["params_file"] = os.path.join(folder, "fc", "px4.params")
    if fc != "px4-1.14":
        sim["params"] = {k: v for k, v in sim.get("params", {}).items() if k != "COM_OBL_RC_ACT"}  # v1.13 has COM_OBL_ACT
    return SimulatorThread(config_from_data({"airframe": data["airframe"], "simulator": sim}, source="<stop_paths>"))


def _write(folder, name, data) -> str:
    path = os.path.join(folder, name)
    with open(path, "w", encoding="utf-8") as fh:
        yaml.safe_dump(data, fh, sort_keys=False)
    return path


def fly_stop_path(path: str, fc: str, config: str, at_s: float) -> dict:
    folder = tempfile.mkdtemp(prefix=f"stop-{fc}-")
    dep0 = load_deployment(config)
    step = 1.0 / dep0.control.rate_hz
    data = _deployment(config, fc, 9, folder)
    with _simulator(data, fc, folder, step) as sim:

        async def main():
            proxy = _Proxy(sim.addresses["companion"])
            port = await proxy.start()
            data["link"]["connection"] = f"udpout:127.0.0.1:{port}"
            dep = load_deployment(_write(folder, "deployment.yaml", data))
            state = {"t_active": None, "done": False}
            service = None
            task = None

            def act(now):
                m = service.machine
                if m is None or state["done"] or path == "mission flown":
                    return
                if state["t_active"] is None and m.mode == Mode.ACTIVE:
                    state["t_active"] = now
                if state["t_active"] is None or now < state["t_active"] + dep.mission.takeoff_duration_s + at_s:
                    return
                state["done"] = True
                state["stop"] = sim.snapshot()
                if path == "SIGINT":
                    m.signal(now, "SIGINT")
                elif path == "second SIGINT":
                    m.signal(now, "SIGINT")
                    m.signal(now, "SIGINT")
                elif path == "internal fault":
                    m.fault(now, "injected by bench/stop_paths.py")
                elif path == "telemetry lost":
                    proxy.cut = True
                elif path == "killed":
                    task.cancel()

            clock = _ActingClock(step, act)
            service = OffboardService(dep, log_dir=dep.logging.dir, out=lambda line: None, clock=clock, install_signals=False)
            task = asyncio.create_task(service.run())
            try:
                await asyncio.wait_for(task, 600)
            except asyncio.CancelledError:
                pass
            proxy.transport.close()
            proxy.upstream.close()
            return service, state.get("stop")

        service, stop = asyncio.run(main())
        ended_service = sim.snapshot()
        stop = stop or ended_service  # the mission flown: the service's own end
        # keep the simulator stepping (TIMESYNC requests only) until the FC has landed and disarmed
        client = MavClient()
        client.connect(sim.addresses["companion"])
        end = ended_service.time + AFTER_S
        steps = 0
        while True:
            snap = sim.snapshot()
            if (snap.landed and not snap.armed) or (snap.crash is not None and not snap.armed) or snap.time >= end:
                break
            target = snap.time + 9.5 * step
            for _ in range(10):
                client.send(client.timesync_request())
            deadline = time.monotonic() + 10.0
            while sim.snapshot().time < target and time.monotonic() < deadline:
                client.poll(0.002)
            steps += 10
        client.close()
        final = sim.snapshot()
    m = service.machine
    return {
        "path": path,
        "fc": fc,
        "output": FC_OUTPUTS[fc],
        "service_final_mode": "killed" if path == "killed" else (m.mode.name if m else "?"),
        "service_exit_code": None if path == "killed" else service.exit_code(),
        "fc_mode_after": final.mode,
        "failsafe": bool(final.failsafe),
        "landed": bool(final.landed),
        "armed": bool(final.armed),
        "touchdown_speed_m_s": float(final.max_touchdown_speed),
        "crashed": final.crash is not None,  # the simulator's crash limits (docs/simulator.md)
        "ground_after_s": final.time - stop.time,
        "height_at_stop_m": max(0.0, -float(stop.position[2])),
        "speed_at_stop_m_s": float(np.linalg.norm(stop.velocity)),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.stop_paths", description=__doc__.split("\n\n")[0])
    p.add_argument("--fc", nargs="+", default=list(FC_OUTPUTS), choices=list(FC_OUTPUTS), help="simulator profiles (each flown with its output)")
    p.add_argument("--config", default=os.path.join(ROOT, "config", "sitl.yaml"), help="deployment with a simulator section (default: %(default)s)")
    p.add_argument("--at", type=float, default=4.0, help="seconds into the trajectory to stop (default: %(default)s)")
    p.add_argument("--paths", nargs="+", default=list(PATHS), choices=list(PATHS), metavar="PATH", help=f"which stop paths (default: all: {', '.join(PATHS)})")
    args = p.parse_args(argv)
    rows = []
    for fc in args.fc:
        for path in args.paths:
            t0 = time.perf_counter()
            r = fly_stop_path(path, fc, args.config, args.at)
            rows.append(r)
            print(f"{fc:9s} {path:15s} service {r['service_final_mode']:16s} FC {r['fc_mode_after']:12s} landed {r['landed']!s:5s} armed {r['armed']!s:5s} "
                  f"touchdown {r['touchdown_speed_m_s']:.2f} m/s  ({time.perf_counter() - t0:.0f} s wall)", file=sys.stderr, flush=True)
    print("| stop path | FC (output) | service ends | at the stop: height (m), speed (m/s) | the FC ends in | touch-down, worst (m/s) | on the ground and disarmed |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        ok = "yes" if r["landed"] and not r["armed"] else ("landed, still armed" if r["landed"] else f"**no** ({AFTER_S:g} s later)")
        if r["crashed"]:
            ok = "**crashed**" + ("" if r["armed"] else ", disarmed")
        after = f", {r['ground_after_s']:.1f} s after the stop" if ok == "yes" else ""
        at_stop = "its own landing" if r["path"] == "mission flown" else f"{r['height_at_stop_m']:.2f}, {r['speed_at_stop_m_s']:.2f}"
        ended = r["service_final_mode"] + ("" if r["service_exit_code"] is None else f" (exit {r['service_exit_code']})")
        print(f"| {r['path']} | {r['fc']} ({r['output']}) | {ended} | {at_stop} | {r['fc_mode_after']}{' (failsafe)' if r['failsafe'] else ''} "
              f"| {r['touchdown_speed_m_s']:.2f} | {ok}{after} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
