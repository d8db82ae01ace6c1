"""Shared helpers of the SITL tests (tests/test_sitl.py, tests/test_faults.py): the service in
this process on a LockstepClock against the loopback simulator, real UDP on 127.0.0.1.

In lockstep the simulator advances one step per datagram the service sends and the service runs
on that clock (offboard.LockstepClock), so a flight is the same on any machine at any load;
every time is simulated time.
"""

import asyncio
import os

import numpy as np
import yaml
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from hexa_offboard.config import load_deployment
from hexa_offboard.flightlog import read_flight_log
from hexa_offboard.offboard import LockstepClock, OffboardService
from hexa_offboard.service import FLYING, Mode

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
AIRFRAME = os.path.join(ROOT, "config", "airframes", "tilted_hex_1p5kg.yaml")
STEP = 0.004  # simulator lockstep step = control period at 250 Hz
PX4_AUTO, PX4_AUTO_LOITER = 4, 3


def deployment_dict(connection, **sections):
    d = {
        "airframe": AIRFRAME,
        "link": {"connection": connection, "fc_timeout_s": 5.0},
        "telemetry": {"rate_hz": 250},
        "control": {"rate_hz": 250, "gains": {"kp1": [2.0, 2.0, 2.0], "kp2": 40.0, "kd": [0.4, 0.4, 0.55, 15.0, 15.0, 15.0]}},
        "handshake": {"auto_offboard": True, "auto_arm": True},
        "mission": {
            "takeoff": {"height_m": 1.0, "duration_s": 2.0},
            "trajectory": {"type": "paper", "duration_s": 8.0, "ramp_s": 2.0, "radius_m": 0.5, "omega_rad_s": 0.8},
            "land": {"speed_m_s": 0.6, "level_s": 1.0, "settle_s": 0.5},
        },
        "failsafe": {"telemetry_timeout_s": 0.5},
        # the missions here land at up to 1 m/s to keep the tests short: judge touchdowns above that
        "verdict": {"max_touchdown_speed_m_s": 1.5},
        "logging": {"status_interval_s": 3600},
    }
    for name, value in sections.items():
        d.setdefault(name, {}).update(value)
    return d


def write_deployment(tmp_path, data, name="deploy.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return str(path)


class PacedClock(LockstepClock):
    """A LockstepClock that lets a test act at the service's own simulated times.

    `await clock.when(predicate)` / `await clock.until(t)` return at the first tick of the
    service where the predicate holds / its clock has reached t, and the woken test code runs
    before that tick does. A wall-clock poll instead (asyncio.sleep between checks) lets a
    busy machine stretch a 0.3 s outage into a failsafe: time here is what the service ticks.
    """

    def __init__(self, step):
        super().__init__(step)
        self._waiters = []

    def when(self, predicate):
        fut = asyncio.get_running_loop().create_future()
        self._waiters.append((predicate, fut))
        return fut

    def until(self, t):
        return self.when(lambda: self.now() >= t - 1e-9)

    async def wait_until(self, deadline):
        await super().wait_until(deadline)
        woke = False
        for item in list(self._waiters):
            predicate, fut = item
            if fut.done() or predicate():
                self._waiters.remove(item)
                if not fut.done():
                    fut.set_result(self.now())
                    woke = True
        if woke:
            await asyncio.sleep(0)  # the woken test code acts before this tick
            await asyncio.sleep(0)


def active(service):
    """A predicate for PacedClock.when: the service is flying its mission."""
    return lambda: service.machine is not None and service.machine.mode == Mode.ACTIVE


def make_service(tmp_path, data, clock=None, out=None):
    dep = load_deployment(write_deployment(tmp_path, data))
    return OffboardService(dep, log_dir=str(tmp_path / "logs"), out=out or (lambda s: None), clock=clock or PacedClock(STEP), install_signals=False)


def fly(tmp_path, data, scenario=None, clock=None):
    """Run the service to its end in this process; `scenario(service)` runs beside it."""
    lines = []
    service = make_service(tmp_path, data, clock, lines.append)

    async def main():
        task = asyncio.create_task(service.run())
        if scenario is not None:
            helper = asyncio.create_task(scenario(service))
        code = await asyncio.wait_for(task, 300)
        if scenario is not None:
            helper.cancel()
        return code

    code = asyncio.run(main())
    return service, code, lines


async def wait_for(predicate, poll=0.002):
    while not predicate():
        await asyncio.sleep(poll)


def read_tlog(path):
    log = mavutil.mavlink_connection(path)
    out = []
    while (m := log.recv_match()) is not None:
        out.append(m)
    return out


def ours(msgs):
    return [m for m in msgs if m.get_srcComponent() == 191]


def new_parser():
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    return mav


def flight_log_of(service):
    return read_flight_log(os.path.join(service.run_dir, "flight.csv"))


def never_stale(log, max_age_s):
    """True if every command sent while flying came from a state no older than max_age_s."""
    sent = (log["sent"] > 0) & np.isin(log["mode"], [int(x) for x in FLYING])
    return bool(np.all(log["state_age_us"][sent] <= max_age_s * 1e6))


def is_step_marker(data) -> bool:
    """A lockstep simulator's step marker (sim/server.py: SYSTEM_TIME, time_unix_usec 0, alone in
    its datagram)."""
    msgs = new_parser().parse_buffer(data) or []
    return len(msgs) == 1 and msgs[0].get_type() == "SYSTEM_TIME" and msgs[0].time_unix_usec == 0


class DropoutProxy(asyncio.DatagramProtocol):
    """Service <-> proxy <-> simulator; `blocked` drops what the simulator sends the service,
    except its lockstep step markers (no flight controller sends them: they are the simulated
    clock's, and with them a LockstepClock keeps exact time through a cut instead of ticking on
    its wall-clock reply timeout, 10 ms a tick). `delivered` counts the datagrams handed to the
    service (forwarded or `inject`ed); `on_service_datagram(data)`, if set, sees each datagram
    the service sends."""

    def __init__(self, sim_addr):
        self.sim_addr = sim_addr
        self.client = None
        self.blocked = False
        self.dropped = 0
        self.delivered = 0
        self.on_service_datagram = None
        self.transport = None
        self.upstream = None

    async def start(self):
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", 0))
        outer = self

        class Up(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):
                if outer.blocked and not is_step_marker(data):
                    outer.dropped += 1
                elif outer.client is not None:
                    outer.transport.sendto(data, outer.client)
                    outer.delivered += 1

        self.upstream, _ = await loop.create_datagram_endpoint(Up, remote_addr=self.sim_addr)
        return self.transport.get_extra_info("sockname")[1]

    def datagram_received(self, data, addr):
        self.client = addr
        if self.on_service_datagram is not None:
            self.on_service_datagram(data)
        self.upstream.sendto(data)

    def inject(self, data):
        """A datagram to the service from the simulator's side of the path."""
        self.transport.sendto(data, self.client)
        self.delivered += 1
