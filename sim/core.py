"""The simulator's pure core: vehicle + autopilot + MAVLink protocol, driven by explicit time.

    core = SimCore(config)
    core.receive("companion", datagram, ("127.0.0.1", 14540))   # at core.time
    core.advance(core.time + 0.01)                               # physics, timers, telemetry
    for link, addr, data in core.take_outgoing(): ...            # datagrams due now

No sockets and no clock here: the asyncio shell (sim/server.py) owns both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mav

from sim import telemetry
from sim.autoflight import AutoFlight
from sim.autopilot import MAIN_AUTO, SUB_AUTO_LAND, SUB_AUTO_LOITER, Autopilot
from sim.config import DirectionFaults, SimConfig
from sim.faults import DelayLine, SensorNoiseModel, make_rngs
from sim.params import ParamTable
from sim.protocol import handle_message
from sim.vehicle import Vehicle


@dataclass
class Counters:
    rx_datagrams: int = 0
    rx_messages: int = 0  # parsed messages accepted for handling
    rx_malformed: int = 0  # bad CRC, truncated, unknown id, garbage
    rx_foreign: int = 0  # addressed to another system or component
    rx_rejected: int = 0  # well-formed but absurd (out-of-range or non-finite values)
    rx_lost: int = 0  # dropped by the configured receive loss
    tx_datagrams: int = 0
    tx_lost: int = 0  # dropped by the configured transmit loss
    tx_no_peer: int = 0  # nobody to send to on that link yet
    per_link: dict = field(default_factory=dict)  # link -> {"rx": n, "tx": n}

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "per_link"}
        d["per_link"] = {k: dict(v) for k, v in self.per_link.items()}
        return d


class Link:
    """One MAVLink link's protocol state: encoder (own sequence numbers), parser, streams, peer."""

    def __init__(self, cfg, sysid: int, compid: int):
        self.name = cfg.name
        self.cfg = cfg
        self.encoder = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser.robust_parsing = True
        self.peer = cfg.send_to
        self.default_interval = {n: (1.0 / hz if hz > 0 else math.inf) for n, hz in cfg.streams_hz.items()}
        self.interval = dict(self.default_interval)
        self.next_due = {n: 0.0 for n in self.interval}

    def set_interval(self, name: str, interval: float, now: float) -> None:
        self.interval[name] = interval
        self.next_due[name] = now  # a new rate starts at once, as PX4 does

    def interval_us(self, name: str) -> int:
        iv = self.interval[name]
        return -1 if math.isinf(iv) else int(round(iv * 1e6))


class SimCore:
    def __init__(self, cfg: SimConfig):
        self.cfg = cfg
        self.params = ParamTable(_initial_params(cfg))
        af = cfg.airframe
        self.vehicle = Vehicle(af, cfg.motor_time_constant, cfg.ground_friction, cfg.events)
        self.autopilot = Autopilot(self.params, af.n_rotors)
        self.autoflight = AutoFlight(af, cfg.failsafe)
        rngs = make_rngs(cfg.faults.seed)
        self.noise = SensorNoiseModel(cfg.faults.noise, rngs["noise"])
        self.rx_line = DelayLine(cfg.faults.rx, rngs["rx"])
        self.tx_line = DelayLine(cfg.faults.tx, rngs["tx"])
        self.links = {lc.name: Link(lc, cfg.system_id, cfg.component_id) for lc in cfg.links}
        self.counters = Counters(per_link={n: {"rx": 0, "tx": 0} for n in self.links})
        self.time = 0.0
        self.dt = 1.0 / cfg.physics_rate
        self.load = 0.0  # fraction of wall time spent computing, set by the shell
        self.odometry_resets = 0
        self._flight_mode = None
        self._next_control = 0.0
        self._failed_seen = np.zeros(af.n_rotors, dtype=bool)
        self._ready: list = []  # (link, addr, bytes) due for sending

    # -- inputs ---------------------------------------------------------------------------
    def receive(self, link: str, data: bytes, addr) -> None:
        """A datagram arrived on `link` from `addr` (at the current simulated time)."""
        c = self.counters
        c.rx_datagrams += 1
        c.per_link[link]["rx"] += 1
        if not self.rx_line.push(self.time, (link, bytes(data), addr)):
            c.rx_lost += 1
        self._deliver_due()

    # -- time -----------------------------------------------------------------------------
    def advance(self, until: float) -> None:
        """Step physics (fixed dt) until `until`; run timers and telemetry along the way."""
        dt = self.dt
        v = self.vehicle
        while self.time + 0.5 * dt <= until:
            self._deliver_due()
            self._update_autopilot()
            self._telemetry()  # the state at self.time, before the step leaves it
            self._flush_tx()
            v.step(dt)
            self.time = v.time
        self._deliver_due()
        self._flush_tx()

    def take_outgoing(self) -> list:
        out, self._ready = self._ready, []
        return out

    def next_wakeup(self) -> float:
        """Simulated time of the next scheduled telemetry or delayed datagram."""
        t = min((min(l.next_due.values()) for l in self.links.values()), default=math.inf)
        for line in (self.rx_line, self.tx_line):
            due = line.next_due()
            if due is not None:
                t = min(t, due)
        return t

    # -- sending --------------------------------------------------------------------------
    def send(self, link: str, msg) -> None:
        """Queue a message on one link (through the transmit loss/latency model)."""
        lk = self.links[link]
        enc = lk.encoder
        data = msg.pack(enc)
        enc.seq = (enc.seq + 1) % 256  # pack() leaves the sequence to MAVLink.send(), unused here
        if lk.peer is None:
            self.counters.tx_no_peer += 1
            return
        if not self.tx_line.push(self.time, (link, lk.peer, data)):
            self.counters.tx_lost += 1

    def broadcast(self, build) -> None:
        for name, lk in self.links.items():
            self.send(name, build(lk.encoder))

    def statustext(self, severity: int, text: str) -> None:
        raw = text.encode("ascii", "replace")[:50]
        self.broadcast(lambda m: m.statustext_encode(severity, raw))

    def apply_fault_params(self) -> None:
        p = self.params
        self.rx_line.set_faults(DirectionFaults(p["SIM_LOSS_RX"], p["SIM_LAT_RX"], p["SIM_JIT_RX"]))
        self.tx_line.set_faults(DirectionFaults(p["SIM_LOSS_TX"], p["SIM_LAT_TX"], p["SIM_JIT_TX"]))

    # -- internals ------------------------------------------------------------------------
    def _deliver_due(self) -> None:
        for link, data, addr in self.rx_line.pop_due(self.time):
            lk = self.links[link]
            try:
                msgs = lk.parser.parse_buffer(data) or []
            except Exception:  # pymavlink raises on some garbage even in robust mode
                self.counters.rx_malformed += 1
                lk.parser = _fresh_parser(self.cfg)
                continue
            if lk.parser.buf_len() > 0:
                # A datagram is a unit: a truncated packet at its end must not swallow the next one.
                self.counters.rx_malformed += 1
                _discard_partial(lk.parser)
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.counters.rx_malformed += 1
                    continue
                lk.peer = addr  # answer whoever talks to us
                try:
                    handle_message(self, lk, msg)
                except Exception:  # a handler bug must not kill the receive path
                    self.counters.rx_rejected += 1

    def _flush_tx(self) -> None:
        for link, addr, data in self.tx_line.pop_due(self.time):
            self.counters.tx_datagrams += 1
            self.counters.per_link[link]["tx"] += 1
            self._ready.append((link, addr, data))

    def _telemetry(self) -> None:
        now = self.time
        for name, lk in self.links.items():
            for stream, due in lk.next_due.items():
                if due <= now + 1e-9:
                    iv = lk.interval[stream]
                    self.send(name, telemetry.BUILDERS[stream](self, lk.encoder))
                    # Keep the phase: a late tick does not shift the whole stream.
                    lk.next_due[stream] = max(due + iv, now + 0.5 * self.dt) if not math.isinf(iv) else math.inf

    def _update_autopilot(self) -> None:
        ap, v, now = self.autopilot, self.vehicle, self.time
        ap.update(now, v.landed)
        for notice in ap.take_notices():
            self.statustext(notice.severity, notice.text)
        newly_failed = v.failed & ~self._failed_seen
        for i in np.flatnonzero(newly_failed):
            self.autoflight.set_rotor_failed(int(i))  # the autopilot's failure detector, idealised
            self.statustext(mav.MAV_SEVERITY_CRITICAL, f"Motor {int(i) + 1} failure detected")
        self._failed_seen |= newly_failed

        mode = (ap.main_mode, ap.sub_mode)
        if not ap.armed:
            if not np.all(np.isnan(v.commands)):
                v.stop_motors()
            self._flight_mode = None
            return
        if ap.offboard_drives_motors():
            if not np.array_equal(ap.setpoint, v.commands, equal_nan=True):
                v.set_commands(ap.setpoint)
            self._flight_mode = None
            return
        auto = mode in ((MAIN_AUTO, SUB_AUTO_LAND), (MAIN_AUTO, SUB_AUTO_LOITER))
        if not auto or v.landed:
            # Armed on the ground (or in a mode it does not fly): motors idle at zero thrust.
            if not np.array_equal(v.commands, np.zeros(v.n)):
                v.set_commands(np.zeros(v.n))
            self._flight_mode = None
            return
        if self._flight_mode != mode:
            self._flight_mode = mode
            self.autoflight.begin(v.state, now, descend=mode[1] == SUB_AUTO_LAND)
            self._next_control = now
        if now + 1e-12 >= self._next_control:
            self._next_control = now + self.autoflight.period
            v.set_commands(self.autoflight.commands(v.state, now, self.params["MPC_LAND_SPEED"]))


def _discard_partial(parser) -> None:
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mav.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False


def _fresh_parser(cfg):
    p = mav.MAVLink(None, srcSystem=cfg.system_id, srcComponent=cfg.component_id)
    p.robust_parsing = True
    return p


def _initial_params(cfg: SimConfig) -> dict:
    f = cfg.faults
    values = {
        "SIM_LOSS_RX": f.rx.loss, "SIM_LAT_RX": f.rx.latency, "SIM_JIT_RX": f.rx.jitter,
        "SIM_LOSS_TX": f.tx.loss, "SIM_LAT_TX": f.tx.latency, "SIM_JIT_TX": f.tx.jitter,
        "SIM_SPEED": cfg.speed,
    }
    values.update(cfg.params)
    return values
