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

from pymavlink.dialects.v20 import common as mav

from hexa_offboard.mavlink.receiver import discard_partial_frame
from hexa_offboard.signing import SigningCounters, SigningSession, is_signing_rejection
from sim import telemetry
from sim.autopilots import profile_class
from sim.config import DirectionFaults, SimConfig, params_file_values
from sim.faults import DelayLine, SensorNoiseModel, make_rngs
from sim.params import SIM_DEFS, ParamTable
from sim.protocol import handle_message
from sim.vehicle import Vehicle


@dataclass
class Counters:
    rx_datagrams: int = 0
    rx_messages: int = 0  # parsed messages accepted for handling
    rx_malformed: int = 0  # bad CRC, truncated, garbage
    rx_unknown: int = 0  # a message id the dialect does not know (its CRC cannot be checked)
    rx_foreign: int = 0  # addressed to another system or component
    rx_rejected: int = 0  # well-formed but absurd (out-of-range or non-finite values)
    rx_ignored: int = 0  # handled as the firmware does: not at all (e.g. #139 on PX4 v1.14)
    rx_lost: int = 0  # dropped by the configured receive loss
    tx_datagrams: int = 0
    tx_lost: int = 0  # dropped by the configured transmit loss
    tx_no_peer: int = 0  # nobody to send to on that link yet
    rx_not_partner: int = 0  # valid messages from a sender other than the link's partner
    per_link: dict = field(default_factory=dict)  # link -> {"rx": n, "tx": n}
    signing: SigningCounters = field(default_factory=SigningCounters)  # every link's, summed

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in ("per_link", "signing")}
        d.update({f"rx_{k}": v for k, v in self.signing.as_dict().items()})
        d["per_link"] = {k: dict(v) for k, v in self.per_link.items()}
        return d


class Link:
    """One MAVLink link's protocol state: encoder (own sequence numbers), parser, streams, peer."""

    def __init__(self, cfg, sysid: int, compid: int, signing: SigningSession, link_id: int):
        self.name = cfg.name
        self.cfg = cfg
        self._ids = (sysid, compid)
        self._signing = signing
        self.encoder = signing.attach(mav.MAVLink(None, srcSystem=sysid, srcComponent=compid), link_id)
        # The lockstep step markers (sim/server.py) go out with their own sequence numbers and
        # signing stream, so that the link's own traffic keeps its sequence gaps (loss) readable.
        self.marker_encoder = signing.attach(mav.MAVLink(None, srcSystem=sysid, srcComponent=compid), (link_id + 128) % 256)
        self.reset_parser()
        self.peer = cfg.send_to
        self.partner_known = False  # a sender became the partner (cfg.partner 'first': for good)
        self.default_interval = {n: (1.0 / hz if hz > 0 else math.inf) for n, hz in cfg.streams_hz.items()}
        self.interval = dict(self.default_interval)
        self.next_due = {n: (0.0 if math.isfinite(iv) else math.inf) for n, iv in self.interval.items()}  # a stream at 0 Hz never goes
        # A lower bound of min(next_due), kept so that a step with nothing due skips the link
        # (most steps): set_interval can only lower it, _telemetry makes it exact again.
        self.earliest_due = min(self.next_due.values(), default=math.inf)
        self.last_sample = {}  # stream -> index of the data sample it last sent (profile.stream_sample_steps)

    def reset_parser(self) -> None:
        """A fresh parser (after pymavlink raised); the replay state lives in the session."""
        self.parser = mav.MAVLink(None, srcSystem=self._ids[0], srcComponent=self._ids[1])
        self.parser.robust_parsing = True
        self._signing.attach(self.parser)

    def set_interval(self, name: str, interval: float, now: float) -> None:
        self.interval[name] = interval
        self.next_due[name] = now  # a new rate starts at once, as PX4 does
        self.earliest_due = min(self.earliest_due, now)

    def interval_us(self, name: str) -> int:
        iv = self.interval[name]
        return -1 if math.isinf(iv) else int(round(iv * 1e6))


class SimCore:
    """`unix_time`: the wall clock (s since 1970) at start, needed only with signing (the
    initial signing timestamp); the shell passes it, the core reads no clock itself."""

    def __init__(self, cfg: SimConfig, unix_time: float | None = None):
        self.cfg = cfg
        af = cfg.airframe
        profile = profile_class(cfg.autopilot)
        self.params = ParamTable(SIM_DEFS + profile.PARAM_DEFS, _initial_params(cfg, profile))
        self.vehicle = Vehicle(af, cfg.motor_time_constant, cfg.ground_friction, cfg.events, cfg.physics, surfaces=cfg.surfaces, tool_tip=cfg.tool_tip)
        self.dt = 1.0 / cfg.physics_rate
        rngs = make_rngs(cfg.faults.seed)
        self.noise = SensorNoiseModel(cfg.faults.noise, rngs["noise"])
        self.rx_line = DelayLine(cfg.faults.rx, rngs["rx"])
        self.tx_line = DelayLine(cfg.faults.tx, rngs["tx"])
        if cfg.signing.enabled and unix_time is None:
            raise ValueError("SimCore: signing is enabled, so pass unix_time (the wall clock at start)")
        self.counters = Counters(per_link={lc.name: {"rx": 0, "tx": 0} for lc in cfg.links})
        self.signing = SigningSession(cfg.signing, unix_time or 0.0, self.counters.signing)
        # One link id per link (MAVLink: "normally the channel"), so a router that merges our links
        # sees separate signing streams.
        self.links = {
            lc.name: Link(lc, cfg.system_id, cfg.component_id, self.signing, (cfg.signing.link_id + i) % 256)
            for i, lc in enumerate(cfg.links)
        }
        self.time = 0.0
        self.load = 0.0  # fraction of wall time spent computing, set by the shell
        self.odometry_resets = 0
        self.max_touchdown_speed = 0.0  # m/s, the hardest of every touch-down so far
        self._ready: list = []  # (link, addr, bytes) due for sending
        self.autopilot = profile(self, cfg)
        self._sample_steps_for = None  # the parameter version _sample_steps_cache was made for
        self._sample_steps_cache: dict = {}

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
            touchdowns = v.touchdowns
            v.step(dt)
            if v.touchdowns != touchdowns:
                self.max_touchdown_speed = max(self.max_touchdown_speed, v.last_touchdown_speed)
            self.time = v.time
        self._deliver_due()
        self._flush_tx()

    def take_outgoing(self) -> list:
        out, self._ready = self._ready, []
        return out

    def next_wakeup(self) -> float:
        """Simulated time of the next scheduled telemetry or delayed datagram."""
        t = min((l.earliest_due for l in self.links.values()), default=math.inf)
        for line in (self.rx_line, self.tx_line):
            due = line.next_due()
            if due is not None:
                t = min(t, due)
        return t

    # -- sending --------------------------------------------------------------------------
    def send(self, link: str, msg) -> None:
        """Queue a message on one link (through the transmit loss/latency model); None (a stream
        with nothing to send, e.g. GPS_RAW_INT without a GPS) is not sent."""
        if msg is None:
            return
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
                lk.reset_parser()
                continue
            if lk.parser.buf_len() > 0:
                # A datagram is a unit: a truncated packet at its end must not swallow the next one.
                self.counters.rx_malformed += 1
                discard_partial_frame(lk.parser)
            for msg in msgs:
                kind = msg.get_type()
                if kind == "BAD_DATA":
                    if not is_signing_rejection(msg):  # those the signing counters already hold
                        self.counters.rx_malformed += 1
                    continue
                if kind.startswith("UNKNOWN_"):
                    self.counters.rx_unknown += 1  # unverifiable: must not redirect our telemetry
                    continue
                if not lk.partner_known or lk.cfg.partner == "last":
                    lk.peer, lk.partner_known = addr, True
                elif addr != lk.peer:
                    self.counters.rx_not_partner += 1  # handled, but never answered
                try:
                    handle_message(self, lk, msg)
                except Exception:  # a handler bug must not kill the receive path
                    self.counters.rx_rejected += 1

    def _flush_tx(self) -> None:
        for link, addr, data in self.tx_line.pop_due(self.time):
            self.counters.tx_datagrams += 1
            self.counters.per_link[link]["tx"] += 1
            self._ready.append((link, addr, data))

    def _sample_steps(self) -> dict:
        """The profile's stream_sample_steps, again after any parameter change."""
        version = self.params.version
        if self._sample_steps_for != version:
            self._sample_steps_for, self._sample_steps_cache = version, self.autopilot.stream_sample_steps()
        return self._sample_steps_cache

    def _telemetry(self) -> None:
        now = self.time
        samples = self._sample_steps()
        step = round(now / self.dt)
        for name, lk in self.links.items():
            if lk.earliest_due > now + 1e-9:
                continue
            for stream, due in lk.next_due.items():
                if due <= now + 1e-9:
                    every = samples.get(stream)
                    if every is not None:
                        k = step // every  # the data's latest sample
                        if lk.last_sample.get(stream) == k:  # nothing new since the last send:
                            lk.next_due[stream] = ((k + 1) * every - 0.5) * self.dt  # due again at the next sample's step
                            continue
                        lk.last_sample[stream] = k
                    iv = lk.interval[stream]
                    self.send(name, telemetry.BUILDERS[stream](self, lk.encoder))
                    # Keep the phase: a late tick does not shift the whole stream.
                    lk.next_due[stream] = max(due + iv, now + 0.5 * self.dt) if not math.isinf(iv) else math.inf
            lk.earliest_due = min(lk.next_due.values(), default=math.inf)

    def _update_autopilot(self) -> None:
        ap = self.autopilot
        ap.step(self.time)
        for notice in ap.take_notices():
            self.statustext(notice.severity, notice.text)


def _initial_params(cfg: SimConfig, profile) -> dict:
    """The airframe's own values (a configured vehicle), then the params file, then `params:`."""
    f = cfg.faults
    values = dict(profile.initial_params(cfg.airframe)) if cfg.airframe_params else {}
    values.update({
        "SIM_LOSS_RX": f.rx.loss, "SIM_LAT_RX": f.rx.latency, "SIM_JIT_RX": f.rx.jitter,
        "SIM_LOSS_TX": f.tx.loss, "SIM_LAT_TX": f.tx.latency, "SIM_JIT_TX": f.tx.jitter,
        "SIM_SPEED": cfg.speed,
    })  # fmt: skip
    if cfg.params_file:
        values.update(params_file_values(cfg.params_file, cfg.autopilot))
    values.update(cfg.params)
    return values
