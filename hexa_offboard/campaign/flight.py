"""One campaign flight: the offboard service against the simulator, in lockstep, real MAVLink.

Two runners, the same flight (docs/campaign.md measures both):

* ``core``: the service and sim.core.SimCore in this process, no sockets carrying anything.
  The service's clock (CoreWire) is also its wire: each datagram the service sends goes to
  SimCore.receive, the simulator advances one lockstep step, and every datagram it answers with
  is fed to the service's receive path before its next tick. Real encoded MAVLink both ways,
  parsed by the same pymavlink code; no wall clock anywhere, so a flight is a pure function
  of its sample.
* ``udp``: sim.SimulatorThread (the simulator's own asyncio shell, as `hexa-offboard sim
  --lockstep` runs it) on 127.0.0.1 and the service on its UDP link. Its clock (UdpLockstep)
  ticks only once the simulator's step marker for every datagram sent has arrived (the marker
  follows all that the step sent, on the same path: sim/server.py), so no reply is ever missed
  or early whatever the machine's load: the same datagrams reach the same code in the same order
  as in ``core``. offboard.LockstepClock waits for the same markers.

Both record the simulator's truth once per tick (TruthProbe): touch-down speeds, tilt, where the
vehicle ended. When the service has finished, the simulator handles the service's last datagrams
(its disarm request) and then runs on alone (coast()) until the vehicle is disarmed on the ground
or COAST_LIMIT_S have passed: a vehicle the service disarmed a few centimetres up, or left in
the air with a failsafe, comes down in the truth (the autopilot's offboard-loss failsafe lands
it), and that touch-down is measured too. In lockstep nothing else would move the simulator's
time once the service is gone.

Metrics are computed from the service's own flight log (flight_metrics), so a replay with logs
and a campaign row come from the same numbers.
"""

from __future__ import annotations

import asyncio
import copy
import math
import os
import shutil
import tempfile
import time

SERVICE_ADDR = ("127.0.0.1", 14540)  # where the core runner says the service's datagrams come from
UDP_POLL_S = 0.002  # udp runner: re-read the simulator's progress this often while no datagram comes
UDP_GIVE_UP_S = 5.0  # ... and tick anyway after this long (counted: the flight is then not exact)
TIME_LIMIT_S = 300.0  # simulated seconds before a run is stopped (a signal: land, then stop)
COAST_LIMIT_S = 15.0  # simulated seconds the simulator runs on after the service has finished


class TruthProbe:
    """The simulated truth, once per tick, read straight from the SimCore (never from telemetry)."""

    def __init__(self):
        self.home = None
        self.seen_touchdowns = 0
        self.touchdown_speed = 0.0
        self.max_tilt_deg = 0.0
        self.coast_s = 0.0

    def observe(self, core) -> None:
        v = core.vehicle
        x = v.x
        if self.home is None:
            self.home = (x[9], x[10])
        if v.touchdowns > self.seen_touchdowns:
            self.seen_touchdowns = v.touchdowns
            self.touchdown_speed = max(self.touchdown_speed, float(v.last_touchdown_speed))
        if not v.landed:
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, x[8]))))  # R[2, 2]: body z against NED z
            if tilt > self.max_tilt_deg:
                self.max_tilt_deg = tilt

    def result(self, core) -> dict:
        v = core.vehicle
        x = v.x
        home = self.home or (0.0, 0.0)
        return {
            "touchdown_speed_m_s": self.touchdown_speed,
            "touchdowns": int(v.touchdowns),
            "max_tilt_deg": self.max_tilt_deg,
            "landed_offset_m": float(math.hypot(x[9] - home[0], x[10] - home[1])),
            "landed": int(bool(v.landed)),
            "disarmed": int(not core.autopilot.armed),
            "coast_s": float(self.coast_s),
            "sim_mode": str(core.autopilot.mode_name),
        }


class _StepClock:
    """What both runners' clocks share: now() = step x (datagrams sent + ticks that sent none),
    as offboard.LockstepClock counts, and a heartbeat on a silent tick (`pulse`)."""

    pulse = True

    def __init__(self, step: float, probe: TruthProbe, time_limit_s: float = TIME_LIMIT_S):
        self.step = step
        self.probe = probe
        self.link = None
        self.service = None
        self.time_limit_s = time_limit_s
        self._n = 0
        self._n_at_wait = -1
        self._signalled = 0

    def now(self) -> float:
        return self._n * self.step

    def attach(self, link) -> None:
        self.link = link

    def on_send(self) -> None:
        self._n += 1

    def on_receive(self) -> None:
        pass

    def _begin_wait(self) -> None:
        if self._n == self._n_at_wait:  # a tick that could send nothing: time still passes
            self._n += 1
        self._n_at_wait = self._n

    def _guard(self) -> None:
        """A flight that will not end (a stuck landing) is asked to land, then to stop."""
        if self.service is None or self.service.machine is None:
            return
        limit = self.time_limit_s * (1 + self._signalled * 0.1)
        if self.now() > limit and self._signalled < 2:
            self._signalled += 1
            self.service.machine.signal(self.now(), "SIGTERM")


class CoreWire(_StepClock):
    """The core runner's clock and wire (see the module docstring)."""

    def __init__(self, core, step: float, probe: TruthProbe, **kw):
        super().__init__(step, probe, **kw)
        self.core = core
        self._pending: list = []

    def attach(self, link) -> None:
        super().attach(link)
        link.send = self._send  # the opened socket stays idle: bytes go to the SimCore

    def _send(self, data) -> bool:
        c = self.link.counters
        c.tx_packets += 1
        c.tx_bytes += len(data)
        self._pending.append(bytes(data))
        return True

    async def wait_until(self, deadline: float) -> None:
        self._begin_wait()
        core, link, step = self.core, self.link, self.step
        while self._pending:  # what the service sent this tick, one lockstep step per datagram
            batch, self._pending = self._pending, []
            for data in batch:
                core.receive("companion", data, SERVICE_ADDR)
                core.advance(core.time + step)
                for name, addr, reply in core.take_outgoing():
                    if name == "companion":
                        link._deliver(reply, addr)
        self.probe.observe(core)
        self._guard()

    def finish(self) -> None:
        """The service has returned: the simulator handles what its last tick sent (the disarm),
        as the UDP simulator does with the datagrams already in its socket."""
        core, step = self.core, self.step
        for data in self._pending:
            core.receive("companion", data, SERVICE_ADDR)
            core.advance(core.time + step)
            core.take_outgoing()  # nobody listens any more
        self._pending = []


class UdpLockstep(_StepClock):
    """The udp runner's clock: tick when the SimulatorThread has handled all we sent and we have
    read all it sent (see the module docstring)."""

    def __init__(self, simulator, step: float, probe: TruthProbe, **kw):
        super().__init__(step, probe, **kw)
        self.simulator = simulator  # sim.server.Simulator (in its thread)
        self.sent = 0
        self.markers = 0  # the simulator's step markers (sim/server.py): one per datagram stepped on
        self.gave_up = 0
        self._event = None

    def on_step_marker(self, t: float) -> None:
        self.markers += 1  # nothing is lost or late on this path: a count is exact
        if self._event is not None:
            self._event.set()

    def on_send(self) -> None:
        super().on_send()
        self.sent += 1

    def on_receive(self) -> None:
        if self._event is not None:
            self._event.set()

    def _settled(self) -> bool:
        # the marker of our last datagram comes after everything its step sent, on the same path
        return self.markers >= self.sent

    async def wait_until(self, deadline: float) -> None:
        self._begin_wait()
        if self._event is None:
            self._event = asyncio.Event()
        start = None
        while not self._settled():
            if start is None:
                start = time.monotonic()
            elif time.monotonic() - start > UDP_GIVE_UP_S:
                self.gave_up += 1
                break
            self._event.clear()
            try:
                await asyncio.wait_for(self._event.wait(), UDP_POLL_S)
            except asyncio.TimeoutError:
                pass
        self.probe.observe(self.simulator.core)  # the simulator is idle until we send again
        self._guard()

    def finish(self, handle) -> None:
        """The service has returned: wait until the simulator thread has handled every datagram
        sent (its last tick's are in the socket), then stop the thread; the core is ours then."""
        start = time.monotonic()
        while round(self.simulator.snapshot().time / self.step) < self.sent:
            if time.monotonic() - start > UDP_GIVE_UP_S:
                self.gave_up += 1
                break
            time.sleep(0.0005)  # after the flight: waits for the thread, paces nothing
        handle.stop()


def coast(core, probe: TruthProbe, step: float, limit_s: float = COAST_LIMIT_S) -> None:
    """Run the simulator alone (no companion) until the vehicle is disarmed on the ground."""
    start = core.time
    end = start + limit_s
    while core.time < end - 1e-9:
        if core.vehicle.landed and not core.autopilot.armed:
            break
        core.advance(core.time + step)
        core.take_outgoing()
        probe.observe(core)
    probe.coast_s = core.time - start


def _service_metrics(service, code: int) -> dict:
    from hexa_offboard.flightlog import flight_metrics, read_flight_log

    s = service.summary_data
    out = {"exit_code": int(code), "final_mode": s["final_mode"], "reason": s["reason"]}
    log = read_flight_log(os.path.join(service.run_dir, "flight.csv"))
    out.update(flight_metrics(log))
    out["flight_time_s"] = float(s["duration_s"])
    return out


def _write_deployment(folder: str, sample: dict, dep: dict) -> str:
    import yaml

    path = os.path.join(folder, "deployment.yaml")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"# campaign sample {sample['id']} (seed {sample['seed']}): the service's deployment\n")
        yaml.safe_dump(dep, fh, sort_keys=False)
    with open(os.path.join(folder, "simulator.yaml"), "w", encoding="utf-8") as fh:
        fh.write(f"# campaign sample {sample['id']} (seed {sample['seed']}): the simulator (sampled truth)\n")
        yaml.safe_dump(sample["simulator"], fh, sort_keys=False)
    return path


def fly_sample(sample: dict, runner: str = "core", folder: str | None = None, tlog: bool = False, time_limit_s: float = TIME_LIMIT_S) -> dict:
    """Fly one sample; its metrics (METRICS in spec.py) plus wall_s, cpu_s, runner and, when `folder` is
    given, run_dir (the service's log folder, kept). Without `folder` the logs go to a temporary
    folder that is removed. Any exception (a bad configuration, a bug) gives final_mode ERROR."""
    from hexa_offboard.config import load_deployment
    from hexa_offboard.errors import HexaError
    from hexa_offboard.offboard import OffboardService
    from sim.config import config_from_data

    t0, c0 = time.perf_counter(), time.process_time()
    keep = folder is not None
    folder = folder if keep else tempfile.mkdtemp(prefix=f"campaign-{sample['id']}-")
    os.makedirs(folder, exist_ok=True)
    dep = copy.deepcopy(sample["deployment"])
    dep["logging"] = dict(dep.get("logging") or {}, dir=os.path.join(folder, "logs"), tlog=bool(tlog))
    handle = None
    try:
        cfg = config_from_data(copy.deepcopy(sample["simulator"]), source=f"sample {sample['id']} simulator")
        probe = TruthProbe()
        if runner == "core":
            from sim.core import SimCore

            core = SimCore(cfg, unix_time=0.0)  # the wall clock matters only to signing
            clock = CoreWire(core, cfg.lockstep_step, probe, time_limit_s=time_limit_s)
        elif runner == "udp":
            from sim.runner import SimulatorThread

            handle = SimulatorThread(cfg).start()
            host, port = handle.addresses["companion"]
            dep["link"] = dict(dep["link"], connection=f"udpout:{host}:{port}")
            core = handle.simulator.core
            clock = UdpLockstep(handle.simulator, cfg.lockstep_step, probe, time_limit_s=time_limit_s)
        else:
            raise ValueError(f"unknown runner {runner!r}")
        service = OffboardService(load_deployment(_write_deployment(folder, sample, dep)), log_dir=dep["logging"]["dir"], out=lambda line: None, clock=clock, install_signals=False)
        clock.service = service
        code = asyncio.run(service.run())
        metrics = _service_metrics(service, code)
        if runner == "udp":
            clock.finish(handle)
            handle = None
        else:
            clock.finish()
        coast(core, probe, cfg.lockstep_step)
        metrics.update(probe.result(core))
        if runner == "udp":
            metrics["lockstep_gave_up"] = clock.gave_up
        if keep:
            metrics["run_dir"] = service.run_dir
    except Exception as exc:  # a campaign records a crashing sample as a failed run and goes on
        code = exc.exit_code if isinstance(exc, HexaError) else 1
        metrics = {"exit_code": code, "final_mode": "ERROR", "reason": f"{type(exc).__name__}: {exc}"}
    finally:
        if handle is not None:
            handle.stop()
        if not keep:
            shutil.rmtree(folder, ignore_errors=True)
    metrics["runner"] = runner
    metrics["wall_s"] = time.perf_counter() - t0
    metrics["cpu_s"] = time.process_time() - c0  # this process's: the flight's (and, in udp, its simulator thread's)
    return metrics
