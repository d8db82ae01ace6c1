"""The thin asyncio shell around SimCore: UDP links, pacing, snapshots for observers.

Pacing (config `pacing.mode`):

* realtime: simulated time follows the wall clock times `speed` (SIM_SPEED, changeable at run
  time). The simulator wakes when telemetry or a delayed datagram is due, and at least every
  MAX_SLEEP; it does not wake for each datagram that arrives. At each wake-up it reads every
  link's socket (_PolledLink) and hands the core what came, oldest first across links, each
  after bringing the core up to the moment it arrived (the kernel's receive stamp,
  SO_TIMESTAMPNS). So a datagram acts on the same physics steps as when the simulator woke for
  each one, and its simulated stamp is the same to within one physics step (it used to be the
  moment the event loop got to the datagram, now it is the kernel's: earlier by that wake-up's
  latency). Only replies wait: they leave at that wake-up, one pacing sleep later at most
  (MAX_SLEEP, longer when the machine wakes the simulator late). A real PX4 does not reply at
  once either: its MAVLink main loop sleeps between passes, 1.5 ms at the least
  (MAVLINK_MIN_INTERVAL in src/modules/mavlink/mavlink_main.h). TIMESYNC is the exception
  there (answered at once from its receiver thread: handle_message_timesync in
  src/modules/mavlink/mavlink_receiver.cpp, read in older PX4 source); here its answer waits for the wake-up too,
  which adds to a round trip measured with it. A 1 kHz command stream now costs no wake-ups of
  its own: as px4-1.14 with 1 kHz physics and PX4's default streams the simulator took 30 % of
  a core against 38-40 % when it read on arrival (docs/performance.md, "The simulator reads its
  links at its wake-ups"). If the computer cannot keep up (more than MAX_LAG simulated seconds
  behind), the simulation slows down instead of jumping: `overruns` counts those moments, and
  datagrams that arrived during the backlog are taken at the core's time.
* lockstep: simulated time advances only when a datagram arrives on `lockstep_link` (the
  companion link by default): every such datagram advances it by exactly `lockstep_step`, after
  the datagram has been handed to the core. Nothing else moves time, so a given sequence of
  datagrams always gives the same simulation, however fast or slow the machines are. After the
  step, once everything due in it has been sent, the simulator sends the sender one step marker:
  SYSTEM_TIME with time_unix_usec 0 and time_boot_ms the simulated time at the step's end,
  outside the link's fault model (never lost, never delayed). A client that waits for one
  marker per datagram it sent knows it has seen all the step produced: no wall-clock timeout
  decides what a lockstep flight sees (offboard.LockstepClock).
"""

from __future__ import annotations

import asyncio
import socket
import time
from dataclasses import dataclass, field
from operator import itemgetter

import numpy as np

from hexa_offboard.errors import HexaError
from hexa_offboard.mavlink.connection import SO_TIMESTAMPNS, TIMESTAMP_SPACE, kernel_stamp
from sim.config import SimConfig
from sim.core import SimCore

MAX_LAG = 0.2  # s of simulated time the realtime pacer may fall behind before it slows down
MAX_SLEEP = 0.005  # s; the pacer wakes at least this often (realtime: how long a datagram may wait)
REUSE_PORT = False  # SO_REUSEPORT on the links' sockets (bench/flood.py shares the port)
READ_PER_WAKE = 256  # datagrams read per link per wake-up: a flood cannot hold the pacer
MAX_DATAGRAM = 65535


@dataclass(frozen=True)
class Snapshot:
    """The simulated truth at one moment, safe to read from any thread."""

    time: float
    position: np.ndarray  # NED, m
    R: np.ndarray  # body FRD -> NED
    velocity: np.ndarray  # NED, m/s
    omega: np.ndarray  # body FRD, rad/s
    armed: bool
    mode: str
    custom_mode: int
    failsafe: bool
    landed: bool
    touchdowns: int
    max_touchdown_speed: float  # m/s, vertical, of the hardest touch-down so far
    commands: np.ndarray  # applied normalised motor commands (NaN = stopped)
    thrusts: np.ndarray  # N
    counters: dict
    overruns: int
    autopilot: dict = field(default_factory=dict)  # the profile's own (ardupilot: the Lua bridge's counts)
    crash: dict | None = None  # sim.vehicle.Crash.as_dict() once the vehicle has crashed
    battery: dict | None = None  # voltage (V), current (A), remaining (%), consumed_mah; NaN: not simulated
    contact_wrench: np.ndarray = None  # body FRD [tau; f] (N m, N) the surfaces apply (zeros: none)
    in_contact: bool = False
    external_wrench: np.ndarray = None  # body FRD [tau; f]: contact + scripted wrenches + wind
    surfaces: tuple = ()  # the surfaces present now (sim.config.Surface)


class _PolledLink:
    """Realtime pacing: a link's own non-blocking UDP socket, read by the pacer at its wake-ups
    (`read`) instead of by an event-loop callback that wakes the simulator for every datagram.
    Sends like a transport (`sendto`; an OSError is the caller's to count)."""

    def __init__(self, sock: socket.socket):
        self.sock = sock
        try:  # the kernel stamps each datagram's arrival; read() may come up to MAX_SLEEP later
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.stamped = True
        except OSError:
            self.stamped = False

    @classmethod
    async def bind(cls, loop, address) -> "_PolledLink":
        host, port = address
        family, _, proto, _, addr = (await loop.getaddrinfo(host, port, type=socket.SOCK_DGRAM))[0]
        sock = socket.socket(family, socket.SOCK_DGRAM, proto)
        try:
            sock.setblocking(False)
            if REUSE_PORT:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.bind(addr)
        except OSError:
            sock.close()
            raise
        return cls(sock)

    def read(self, name: str, limit: int, now: float, realtime_to_now: float, out: list) -> int:
        """Append (arrival, name, data, addr) for up to `limit` waiting datagrams to `out`:
        arrival in the clock of `now`, from the kernel's stamp (CLOCK_REALTIME) shifted by
        `realtime_to_now`, never later than `now`. Returns how many reads failed with an OSError
        (0 or 1: the reading stops at the first, and the next wake-up tries again)."""
        recvmsg, stamped, errors = self.sock.recvmsg, self.stamped, 0
        for _ in range(limit):
            try:
                data, anc, _, addr = recvmsg(MAX_DATAGRAM, TIMESTAMP_SPACE if stamped else 0)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # counted as asyncio's error_received did; read again next wake-up
                errors += 1
                break
            arrival = min(kernel_stamp(anc[0][2]) + realtime_to_now, now) if anc else now
            out.append((arrival, name, data, addr))
        return errors

    def sendto(self, data, addr) -> None:
        self.sock.sendto(data, addr)

    def get_extra_info(self, name: str):
        return self.sock.getsockname() if name == "sockname" else None

    def close(self) -> None:
        self.sock.close()


class _LinkProtocol(asyncio.DatagramProtocol):
    """Lockstep pacing: the event loop hands over each datagram as it arrives."""

    def __init__(self, sim: "Simulator", name: str):
        self.sim = sim
        self.name = name

    def datagram_received(self, data, addr):
        self.sim._on_datagram(self.name, data, addr)

    def error_received(self, exc):  # e.g. ICMP port unreachable when nobody listens yet
        self.sim.send_errors += 1


class Simulator:
    """Run the simulator: `await Simulator(cfg).run()` until `stop()`; see also sim.runner."""

    def __init__(self, config: SimConfig, publish: bool = False):
        """`publish`: another thread reads snapshot() (sim.runner.SimulatorThread), so a
        snapshot is made after every step for it; otherwise snapshot() makes one when asked
        (a snapshot copies the state: 12 us warm, and it was made twice per received datagram in
        real time)."""
        self.config = config
        self.core = SimCore(config, unix_time=time.time())
        self.addresses: dict[str, tuple[str, int]] = {}
        self.send_errors = 0
        self.overruns = 0
        self.publish = publish
        self.latest: Snapshot = self._snapshot()
        self._transports: dict = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._nap_future: asyncio.Future | None = None  # run()'s sleep, which stop() cuts short
        self._anchor_wall = 0.0
        self._anchor_sim = 0.0
        self._speed = self.core.params["SIM_SPEED"]
        self._busy = 0.0
        self._busy_since = time.perf_counter()

    @property
    def lockstep(self) -> bool:
        return self.config.pacing == "lockstep"

    # -- lifecycle ------------------------------------------------------------------------
    async def start(self) -> None:
        """Bind every link's socket (raises HexaError if an address is taken)."""
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        for link in self.config.links:
            try:
                if self.lockstep:  # every datagram on the lockstep link moves time: read each at once
                    transport, _ = await self._loop.create_datagram_endpoint(
                        lambda name=link.name: _LinkProtocol(self, name), local_addr=link.bind, reuse_port=REUSE_PORT or None
                    )
                else:
                    transport = await _PolledLink.bind(self._loop, link.bind)
            except OSError as exc:
                self._close()
                raise HexaError(f"link '{link.name}': cannot bind {link.bind[0]}:{link.bind[1]}: {exc.strerror or exc}") from None
            self._transports[link.name] = transport
            self.addresses[link.name] = transport.get_extra_info("sockname")[:2]
        self._anchor_wall = self._loop.time()
        self._anchor_sim = self.core.time

    async def run(self, on_status=None, status_interval: float | None = None) -> None:
        """Run until stop(); `on_status(line)` is called every `status_interval` wall seconds."""
        if self._loop is None:
            await self.start()
        interval = self.config.status_interval if status_interval is None else status_interval
        next_status = self._loop.time() + interval
        try:
            # Announce ourselves at once (the first heartbeat is due at t = 0).
            self._flush()
            while not self._stop.is_set():
                if not self.lockstep:
                    self._realtime_step()
                    wake = self.core.next_wakeup()
                    delay = min(MAX_SLEEP, max(0.0, (wake - self.core.time) / self._speed))
                else:
                    delay = 0.1
                if on_status is not None and self._loop.time() >= next_status:
                    next_status += interval
                    on_status(self.status_line())
                await self._nap(delay)
        finally:
            self._close()

    async def _nap(self, delay: float) -> None:
        """Sleep `delay` s, or less if stop() comes: one future and one timer. (asyncio.wait_for
        made a task, a second future and a cancellation on every wake-up, hundreds a second.)"""
        if self._stop.is_set():  # stop() came while no nap was pending (e.g. from on_status)
            return
        nap = self._nap_future = self._loop.create_future()
        timer = self._loop.call_later(delay, _resolve, nap)
        try:
            await nap
        finally:
            timer.cancel()
            self._nap_future = None

    def _request_stop(self) -> None:
        self._stop.set()
        if self._nap_future is not None:
            _resolve(self._nap_future)

    def stop(self) -> None:
        """Ask run() to return; safe to call from any thread or a signal handler."""
        if self._loop is None or self._stop is None:
            return
        if self._loop.is_closed():
            return
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._loop:
            self._request_stop()
        else:
            self._loop.call_soon_threadsafe(self._request_stop)

    def _close(self) -> None:
        for t in self._transports.values():
            t.close()
        self._transports.clear()

    # -- observers ------------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        return self.latest if self.publish else self._snapshot()

    def status_line(self) -> str:
        s = self.snapshot()
        c = s.counters
        p = s.position
        return (
            f"t={s.time:8.2f}s mode={s.mode:<11} {'ARMED   ' if s.armed else 'disarmed'} "
            f"{'CRASHED' if s.crash else 'landed' if s.landed else 'flying'} pos=({p[0]:+.2f},{p[1]:+.2f},{p[2]:+.2f}) "
            f"rx={c['rx_datagrams']} tx={c['tx_datagrams']} lost rx/tx={c['rx_lost']}/{c['tx_lost']} "
            f"bad={c['rx_malformed']} unknown={c['rx_unknown']} foreign={c['rx_foreign']} rejected={c['rx_rejected']}"
            + (
                f" unsigned={c['rx_unsigned_rejected']} badsig={c['rx_bad_signature']} replayed={c['rx_replayed']}"
                if self.config.signing.enabled
                else ""
            )
        )

    def _snapshot(self) -> Snapshot:
        core = self.core
        v, ap = core.vehicle, core.autopilot
        st = v.state
        return Snapshot(
            time=core.time,
            position=st.p.copy(),
            R=st.R.copy(),
            velocity=st.R @ st.v,
            omega=st.omega.copy(),
            armed=ap.armed,
            mode=ap.mode_name,
            custom_mode=ap.custom_mode,
            failsafe=ap.failsafe,
            landed=v.landed,
            touchdowns=v.touchdowns,
            max_touchdown_speed=core.max_touchdown_speed,
            commands=v.commands.copy(),
            thrusts=v.thrusts.copy(),
            counters=core.counters.as_dict(),
            overruns=self.overruns,
            autopilot=ap.snapshot_extra() if hasattr(ap, "snapshot_extra") else {},
            crash=None if v.crash is None else v.crash.as_dict(),
            battery={"voltage": v.battery_voltage, "current": v.battery_current, "remaining": v.battery_remaining,
                     "consumed_mah": v.battery_consumed_mah},
            contact_wrench=v.contact_wrench.copy(),
            in_contact=v.in_contact,
            external_wrench=v.external_wrench.copy(),
            surfaces=tuple(v.surfaces.values()),
        )

    # -- pacing ---------------------------------------------------------------------------
    def _pace_target(self, now: float) -> float:
        """The simulated time the wall clock `now` asks for: re-anchored when SIM_SPEED has
        changed, and never more than MAX_LAG ahead of the core (a simulator that fell behind
        slows down instead of jumping; `overruns` counts it)."""
        speed = self.core.params["SIM_SPEED"]
        if speed != self._speed:  # re-anchor so a new speed applies from now on
            self._anchor_wall, self._anchor_sim, self._speed = now, self.core.time, speed
        target = self._anchor_sim + (now - self._anchor_wall) * self._speed
        if target - self.core.time > MAX_LAG:
            self.overruns += 1
            self._anchor_wall, self._anchor_sim = now, self.core.time + MAX_LAG
            target = self._anchor_sim
        return target

    def _realtime_step(self) -> None:
        """One realtime wake-up: what arrived since the last one, each datagram at the simulated
        time it arrived, then the core up to the present, then everything due is sent."""
        now = self._loop.time()
        target = self._pace_target(now)
        arrived: list = []
        realtime_to_now = now - time.time()
        for name, link in self._transports.items():
            self.send_errors += link.read(name, READ_PER_WAKE, now, realtime_to_now, arrived)
        if arrived:
            target = self._receive_arrived(arrived, now, target)
        self._advance(target)

    def _receive_arrived(self, arrived: list, now: float, target: float) -> float:
        """Hand the core `arrived` ((arrival, link, data, addr), arrival in the loop's clock),
        oldest first across links, each after advancing the core to the simulated time it
        arrived, never past `target`. A datagram arriving before the anchor (the pacer has just
        given up on a backlog) is taken at the core's time. Returns the target to advance to
        afterwards: `target`, or a new one if a datagram changed SIM_SPEED."""
        t0 = time.perf_counter()
        arrived.sort(key=itemgetter(0))  # stable: one link's datagrams keep their order
        core = self.core
        for arrival, name, data, addr in arrived:
            at = min(self._anchor_sim + (arrival - self._anchor_wall) * self._speed, target)
            if at > core.time:
                core.advance(at)
            core.receive(name, data, addr)
            if core.params["SIM_SPEED"] != self._speed:  # from this datagram on, the new speed
                self._anchor_wall, self._anchor_sim, self._speed = arrival, core.time, core.params["SIM_SPEED"]
                target = self._pace_target(now)
        self._busy += time.perf_counter() - t0
        return target

    def _advance(self, until: float) -> None:
        t0 = time.perf_counter()
        if self.config.signing.enabled:
            self.core.signing.advance_clock(time.time())
        self.core.advance(until)
        # Snapshot before sending: whoever reads a reply must find the state that produced it.
        if self.publish:
            self.latest = self._snapshot()
        self._flush()
        t1 = time.perf_counter()
        self._busy += t1 - t0
        if t1 - self._busy_since >= 1.0:
            self.core.load = self._busy / (t1 - self._busy_since)
            self._busy, self._busy_since = 0.0, t1

    def _on_datagram(self, link: str, data: bytes, addr) -> None:
        """Lockstep: a datagram, handed over as it arrives (realtime reads at its wake-ups)."""
        self.core.receive(link, data, addr)
        if link == self.config.lockstep_link:
            self._advance(self.core.time + self.config.lockstep_step)
            self._send_step_marker(link, addr)
        else:
            if self.publish:
                self.latest = self._snapshot()
            self._flush()

    def _send_step_marker(self, link: str, addr) -> None:
        transport = self._transports.get(link)
        if transport is None:
            return
        enc = self.core.links[link].marker_encoder
        marker = enc.system_time_encode(0, int(round(self.core.time * 1000.0)) & 0xFFFFFFFF).pack(enc)
        enc.seq = (enc.seq + 1) % 256
        try:
            transport.sendto(marker, addr)
        except OSError:
            self.send_errors += 1

    def _flush(self) -> None:
        for link, addr, data in self.core.take_outgoing():
            transport = self._transports.get(link)
            if transport is None:
                continue
            try:
                transport.sendto(data, addr)
            except OSError:
                self.send_errors += 1


def _resolve(future: asyncio.Future) -> None:
    if not future.done():
        future.set_result(None)


def format_links(sim: Simulator) -> str:
    parts = []
    for link in sim.config.links:
        host, port = sim.addresses.get(link.name, link.bind)
        dest = f"{link.send_to[0]}:{link.send_to[1]}" if link.send_to else "first sender"
        parts.append(f"{link.name} {host}:{port} -> {dest}")
    return "; ".join(parts)

