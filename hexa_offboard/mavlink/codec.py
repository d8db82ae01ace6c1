"""Pure MAVLink codec: telemetry -> VehicleState with sanity checks, commands -> packets.

Wire conventions: world NED, body FRD, quaternion (w, x, y, z) rotating FRD vectors into NED.
The state the controller gets is the paper's: R, p (world), omega, v (body; v = R^T dp/dt).

`TelemetryDecoder.handle(msg, rx_time)` accepts only the configured flight controller's system
and component, and rejects (and counts, in `rejected`) any sample that must not reach the
controller: NaN/Inf, a quaternion whose norm is off by more than QUAT_NORM_TOL, absurd values,
a duplicate or out-of-order timestamp, an unknown ODOMETRY frame, a failed estimator. Time
going back by more than REBOOT_BACKSTEP_S means the flight controller rebooted: all held
telemetry is dropped and the new clock accepted. An ODOMETRY reset_counter change (estimator
reset) is counted and reported; the sample is accepted as the estimator's new best estimate.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from hexa_offboard.config import DEFAULTS, TELEMETRY_SOURCES
from hexa_offboard.mavlink.fastpath import FramePacker

QUAT_NORM_TOL = 1e-2  # |‖q‖ - 1| above this is rejected; below it q is normalised
REBOOT_BACKSTEP_S = 1.0  # a timestamp this far back may be a reboot, less is out of order
REBOOT_EVIDENCE = 3  # consecutive samples of one stream on the new, earlier clock that make it a reboot
MAX_POSITION_M = 1e5
MAX_SPEED_M_S = 150.0
MAX_RATE_RAD_S = 35.0  # about 2000 deg/s, the full scale of common gyros

PX4_MAIN_MODE_OFFBOARD = 6
ARDUPILOT_MODE_GUIDED = 4
_ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
_CUSTOM = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_NOT_AUTOPILOTS = {
    mavlink2.MAV_TYPE_GCS,
    mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink2.MAV_TYPE_GIMBAL,
    mavlink2.MAV_TYPE_ADSB,
    mavlink2.MAV_TYPE_CAMERA,
}
# ODOMETRY: pose frames whose z axis points down (gravity +z), and velocity frames.
_POSE_FRAMES = {mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_FRD}
# MAV_FRAME_BODY_NED (8) is, for velocities, defined as the same as BODY_FRD.
_BODY_VELOCITY_FRAMES = {mavlink2.MAV_FRAME_BODY_FRD, mavlink2.MAV_FRAME_BODY_NED}
_WORLD_VELOCITY_FRAMES = {mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_FRD}

REJECT_REASONS = (
    "foreign",  # another system or component (GCS, other vehicles): ignored
    "before_fc",  # telemetry before the flight controller's first heartbeat
    "nonfinite",
    "bad_quaternion",
    "out_of_range",
    "duplicate",
    "out_of_order",
    "bad_frame",
    "estimator_failed",
    "foreign_link",  # the flight controller's ids, signed on another of its links (its GCS link)
)


class VehicleState:
    """The state the controller gets; `flat` is its one canonical form, R (row-major 9), p,
    omega, v as Python floats: what the controller's flat fast path takes, with no numpy per
    sample. The numpy views R, p, omega, v are made on first use (logging, tools, tests).

    R: body FRD -> world NED; p: m, world NED; omega: rad/s, body; v: m/s, body (R^T of the NED
    velocity); fc_time: s, the flight controller's clock (time since its boot); rx_time: s, local
    monotonic receive time of the oldest part of this state; q: the wire quaternion (w, x, y, z),
    normalised, for logging.
    """

    __slots__ = ("flat", "fc_time", "rx_time", "reset_counter", "q", "_arrays")

    def __init__(self, R, p, omega, v, fc_time: float, rx_time: float, reset_counter: int = 0, q: tuple = ()):
        arrays = tuple(np.array(a, dtype=float) for a in (R, p, omega, v))
        self._init(tuple(np.concatenate([a.ravel() for a in arrays]).tolist()), fc_time, rx_time, reset_counter, q)
        self._arrays = arrays

    def _init(self, flat, fc_time, rx_time, reset_counter, q) -> None:
        self.flat, self.fc_time, self.rx_time, self.reset_counter, self.q = flat, fc_time, rx_time, reset_counter, q
        self._arrays = None

    @classmethod
    def from_flat(cls, flat: tuple, fc_time: float, rx_time: float, reset_counter: int = 0, q: tuple = ()) -> "VehicleState":
        s = cls.__new__(cls)
        s._init(flat, fc_time, rx_time, reset_counter, q)
        return s

    def _views(self) -> tuple:
        if self._arrays is None:
            x = np.array(self.flat)
            self._arrays = (x[:9].reshape(3, 3), x[9:12], x[12:15], x[15:18])
        return self._arrays

    R = property(lambda self: self._views()[0])
    p = property(lambda self: self._views()[1])
    omega = property(lambda self: self._views()[2])
    v = property(lambda self: self._views()[3])

    def __repr__(self) -> str:
        return f"VehicleState(flat={self.flat!r}, fc_time={self.fc_time!r}, rx_time={self.rx_time!r}, reset_counter={self.reset_counter!r}, q={self.q!r})"

    def age(self, now: float) -> float:
        return now - self.rx_time

    def rigid_body(self):
        from hexa_offboard.dynamics import RigidBodyState

        return RigidBodyState(R=self.R, p=self.p, omega=self.omega, v=self.v)


@dataclass(frozen=True)
class Heartbeat:
    """What the service needs from the flight controller's HEARTBEAT."""

    rx_time: float
    autopilot: int
    vehicle_type: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & _ARMED)

    @property
    def failsafe(self) -> bool:
        """PX4 (streams/HEARTBEAT.hpp) and ArduPilot (vehicle_system_status) report a failsafe in
        force as MAV_STATE_CRITICAL, or EMERGENCY; a pilot's mode change leaves it ACTIVE."""
        return self.system_status in (mavlink2.MAV_STATE_CRITICAL, mavlink2.MAV_STATE_EMERGENCY)

    @property
    def active(self) -> bool:
        """MAV_STATE_ACTIVE: ArduPilot sends STANDBY while it believes it has landed
        (vehicle_system_status: land_complete), ACTIVE once it believes it flies."""
        return self.system_status == mavlink2.MAV_STATE_ACTIVE

    @property
    def offboard(self) -> bool:
        """In the mode that takes our commands: PX4 OFFBOARD (main mode in bits 16-23 = 6), or
        ArduPilot GUIDED (custom mode 4)."""
        if self.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return self.custom_mode == ARDUPILOT_MODE_GUIDED
        return bool(self.base_mode & _CUSTOM) and ((self.custom_mode >> 16) & 0xFF) == PX4_MAIN_MODE_OFFBOARD

    def mode_name(self) -> str:
        if self.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
            from hexa_offboard.autopilots.ardupilot import COPTER_MODES

            return COPTER_MODES.get(self.custom_mode, f"custom mode {self.custom_mode}")
        main, sub = (self.custom_mode >> 16) & 0xFF, (self.custom_mode >> 24) & 0xFF
        names = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED", 8: "RATTITUDE"}
        name = names.get(main, f"main mode {main}")
        if main == 4:
            subs = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET", 9: "PRECLAND"}
            name += "." + subs.get(sub, str(sub))
        return name


@dataclass(frozen=True)
class Event:
    """What handle() found: kind is heartbeat, state, ack, statustext, version (autopilot type,
    flight_sw_version), fc_reboot, estimator_reset."""

    kind: str
    data: object = None


class _Sample:
    __slots__ = ("t", "rx", "a", "b", "q")

    def __init__(self, t: float, rx: float, a: tuple, b: tuple, q: tuple = ()):
        self.t, self.rx = t, rx
        self.a = a  # attitude: R row-major (9 floats); position: p
        self.b = b  # attitude: omega; position: NED velocity
        self.q = q  # attitude: the unit quaternion


class TelemetryDecoder:
    def __init__(
        self,
        source: str = DEFAULTS["telemetry.source"],
        fc_system_id: int | None = DEFAULTS["link.fc_system_id"],
        fc_component_id: int = DEFAULTS["link.fc_component_id"],
        max_skew_s: float = DEFAULTS["telemetry.max_skew_s"],
    ):
        """Defaults are the deployment's (config.DEFAULTS); fc_system_id None: the first autopilot heard."""
        if source not in TELEMETRY_SOURCES:
            raise ValueError(f"unknown telemetry source {source!r}")
        self.source = source
        self.fc_system_id = fc_system_id
        self.fc_component_id = fc_component_id
        self.max_skew_s = max_skew_s
        self.fc_known = fc_system_id is not None
        self.rejected = dict.fromkeys(REJECT_REASONS, 0)
        self.accepted = 0
        self.heartbeats = 0  # the flight controller's, handed on
        self.reboots = 0
        self.estimator_resets = 0
        self.latest: VehicleState | None = None
        self.heartbeat: Heartbeat | None = None
        self._last_t: dict[str, float] = {}
        self._att: _Sample | None = None
        self._pos: _Sample | None = None
        self._reset_counter: int | None = None
        self.fc_link_id: int | None = None  # signing link id of the flight controller's stream to us
        self._backstep: dict[str, tuple[int, float]] = {}  # stream -> (samples, last t) on an earlier clock

    # -- dispatch -------------------------------------------------------------------------
    def handle(self, msg, rx_time: float) -> Event | None:
        name = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if not self.fc_known:
            if name == "HEARTBEAT" and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID and msg.type not in _NOT_AUTOPILOTS:
                self.fc_system_id, self.fc_component_id, self.fc_known = src_sys, src_comp, True
            else:
                self.rejected["before_fc" if name in _TELEMETRY else "foreign"] += 1
                return None
        if src_sys != self.fc_system_id or src_comp != self.fc_component_id:
            self.rejected["foreign"] += 1
            return None
        link = signed_link_id(msg)
        if link is not None:
            # Signed: the flight controller's stream on the link we talk to is pinned by its
            # first heartbeat; the same ids signed on another of its links (a GCS link bridged
            # in) are genuine, but they are not our link's state and must not steer us.
            if self.fc_link_id is None and name == "HEARTBEAT":
                self.fc_link_id = link
            elif self.fc_link_id is not None and link != self.fc_link_id:
                self.rejected["foreign_link"] += 1
                return None
        handler = _HANDLERS.get(name)
        return handler(self, msg, rx_time) if handler is not None else None

    def _reject(self, reason: str) -> None:
        self.rejected[reason] += 1
        return None

    def _check_time(self, stream: str, t: float):
        """None if the timestamp is usable, else the rejection reason; detects reboots.

        One sample more than REBOOT_BACKSTEP_S older than the last is not a reboot: a genuine
        sample can arrive late (a queue, a retransmitting radio). A reboot is REBOOT_EVIDENCE
        consecutive samples of the stream, each newer than the one before, all on the earlier
        clock; any sample on the old clock in between clears the evidence."""
        last = self._last_t.get(stream)
        if last is not None:
            if t == last:
                return "duplicate"
            if t < last:
                if last - t <= REBOOT_BACKSTEP_S:
                    return "out_of_order"
                n, prev = self._backstep.get(stream, (0, -math.inf))
                n = n + 1 if t > prev else 1
                if n < REBOOT_EVIDENCE:
                    self._backstep[stream] = (n, t)
                    return "out_of_order"
                self._reboot()
                self._last_t[stream] = t
                return "reboot"
        self._backstep.pop(stream, None)
        self._last_t[stream] = t
        return None

    def _reboot(self) -> None:
        self.reboots += 1
        self._last_t.clear()
        self._backstep.clear()
        self._att = self._pos = None
        self.latest = None
        self._reset_counter = None

    # -- messages -------------------------------------------------------------------------
    def _heartbeat(self, m, rx_time):
        hb = Heartbeat(rx_time, m.autopilot, m.type, m.base_mode, m.custom_mode, m.system_status)
        self.heartbeat = hb
        self.heartbeats += 1
        return Event("heartbeat", hb)

    def _attitude(self, m, rx_time):
        if self.source != "attitude_position":
            return None
        q = (m.q1, m.q2, m.q3, m.q4)
        w = (m.rollspeed, m.pitchspeed, m.yawspeed)
        bad = _check_quat_rates(q, w)
        if bad:
            return self._reject(bad)
        t = m.time_boot_ms * 1e-3
        verdict = self._check_time("attitude", t)
        if verdict not in (None, "reboot"):
            return self._reject(verdict)
        R, qu = _rotation(q)
        self._att = _Sample(t, rx_time, R, w, qu)
        return self._combine(verdict)

    def _position(self, m, rx_time):
        if self.source != "attitude_position":
            return None
        p = (m.x, m.y, m.z)
        v = (m.vx, m.vy, m.vz)
        bad = _check_position_velocity(p, v)
        if bad:
            return self._reject(bad)
        t = m.time_boot_ms * 1e-3
        verdict = self._check_time("position", t)
        if verdict not in (None, "reboot"):
            return self._reject(verdict)
        self._pos = _Sample(t, rx_time, p, v)
        return self._combine(verdict)

    def _combine(self, verdict):
        if verdict == "reboot":
            return Event("fc_reboot")
        att, pos = self._att, self._pos
        if att is None or pos is None or abs(att.t - pos.t) > self.max_skew_s:
            return None
        R = att.a
        dt = att.t - pos.t
        # Bring the position to the attitude's time when it is the older part (at most max_skew).
        (x, y, z), (vx, vy, vz) = pos.a, pos.b
        p = (x + vx * dt, y + vy * dt, z + vz * dt) if dt > 0.0 else pos.a
        state = VehicleState.from_flat((*R, *p, *att.b, *_rotate_back(R, pos.b)), max(att.t, pos.t), min(att.rx, pos.rx), 0, att.q)
        return self._accept(state)

    def _odometry(self, m, rx_time):
        if self.source != "odometry":
            return None
        q = tuple(m.q)
        w = (m.rollspeed, m.pitchspeed, m.yawspeed)
        p = (m.x, m.y, m.z)
        vel = (m.vx, m.vy, m.vz)
        bad = _check_quat_rates(q, w) or _check_position_velocity(p, vel)
        if bad:
            return self._reject(bad)
        if m.frame_id not in _POSE_FRAMES:
            return self._reject("bad_frame")
        if m.child_frame_id in _BODY_VELOCITY_FRAMES:
            body_velocity = True
        elif m.child_frame_id in _WORLD_VELOCITY_FRAMES:
            body_velocity = False
        else:
            return self._reject("bad_frame")
        if m.quality == -1:
            return self._reject("estimator_failed")
        verdict = self._check_time("odometry", m.time_usec * 1e-6)
        if verdict not in (None, "reboot"):
            return self._reject(verdict)
        R, qu = _rotation(q)
        v = vel if body_velocity else _rotate_back(R, vel)
        state = VehicleState.from_flat((*R, *p, *w, *v), m.time_usec * 1e-6, rx_time, m.reset_counter, qu)
        reset = self._reset_counter is not None and m.reset_counter != self._reset_counter
        self._reset_counter = m.reset_counter
        event = self._accept(state)
        if verdict == "reboot":
            return Event("fc_reboot", state)
        if reset:
            self.estimator_resets += 1
            return Event("estimator_reset", state)
        return event

    def _accept(self, state: VehicleState) -> Event:
        self.accepted += 1
        self.latest = state
        return Event("state", state)

    def _autopilot_version(self, m, rx_time):
        autopilot = self.heartbeat.autopilot if self.heartbeat is not None else None
        return Event("version", (autopilot, int(m.flight_sw_version)))

    def _ack(self, m, rx_time):
        return Event("ack", (m.command, m.result))

    def _statustext(self, m, rx_time):
        return Event("statustext", (m.severity, sanitize_text(m.text)))


_HANDLERS = {
    "HEARTBEAT": TelemetryDecoder._heartbeat,
    "ATTITUDE_QUATERNION": TelemetryDecoder._attitude,
    "LOCAL_POSITION_NED": TelemetryDecoder._position,
    "ODOMETRY": TelemetryDecoder._odometry,
    "COMMAND_ACK": TelemetryDecoder._ack,
    "AUTOPILOT_VERSION": TelemetryDecoder._autopilot_version,
    "STATUSTEXT": TelemetryDecoder._statustext,
}
_TELEMETRY = {"ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY"}
HANDLED_MESSAGES = frozenset(_HANDLERS)  # what TelemetryDecoder.handle looks at; it ignores the rest


def message_ids(names) -> frozenset[int]:
    return frozenset(getattr(mavlink2, "MAVLINK_MSG_ID_" + name) for name in names)


def signed_link_id(msg) -> int | None:
    """The signing link id of a received MAVLink 2 frame, None if it is not signed."""
    buf = msg.get_msgbuf()
    if len(buf) > 13 and buf[0] == 0xFD and buf[2] & 0x01:  # MAVLINK_IFLAG_SIGNED
        return buf[-13]
    return None


def sanitize_text(raw, limit: int = 200) -> str:
    """A string from the link, safe for a terminal and a log line: NULs end it, every control
    or format character (newlines, ANSI escapes, bidi overrides) is shown as an escape instead
    of acting, and it is cut at `limit` characters. A STATUSTEXT is the flight controller's
    words, but a forged or garbled one must not rewrite the operator's screen."""
    import unicodedata

    text = raw.decode("utf-8", "replace") if isinstance(raw, (bytes, bytearray)) else str(raw)
    text = text.split("\x00", 1)[0]
    out = []
    for ch in text[:limit]:
        if unicodedata.category(ch)[0] == "C":  # Cc control, Cf format, Cs, Co, Cn
            out.append(f"\\x{ord(ch):02x}" if ord(ch) < 0x100 else f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return "".join(out)


def _rotation(q) -> tuple[tuple, tuple]:
    """(R row-major as 9 floats, the unit quaternion) for a quaternion (w, x, y, z) that passed
    _check_quat_rates: se3.quat_to_rot's formulas in Python floats (tests compare the two)."""
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    R = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip
    return R, (w, x, y, z)


def _rotate_back(R, u) -> tuple:
    """R^T u for R row-major (9 floats): a world (NED) vector in body coordinates."""
    a, b, c = u
    return (R[0] * a + R[3] * b + R[6] * c, R[1] * a + R[4] * b + R[7] * c, R[2] * a + R[5] * b + R[8] * c)


def _finite(values) -> bool:
    return all(math.isfinite(x) for x in values)


def _check_quat_rates(q, w):
    if not (_finite(q) and _finite(w)):
        return "nonfinite"
    n = math.sqrt(sum(x * x for x in q))
    if abs(n - 1.0) > QUAT_NORM_TOL:
        return "bad_quaternion"
    if max(abs(x) for x in w) > MAX_RATE_RAD_S:
        return "out_of_range"
    return None


def _check_position_velocity(p, v):
    if not (_finite(p) and _finite(v)):
        return "nonfinite"
    if max(abs(x) for x in p) > MAX_POSITION_M or math.sqrt(sum(x * x for x in v)) > MAX_SPEED_M_S:
        return "out_of_range"
    return None


# ------------------------------------------------------------------------------ commands


# SET_ATTITUDE_TARGET (#82) with its thrust_body extension (mavlink common.xml; PX4's receiver
# reads it): the 39-byte base payload, then float[3] thrust_body. type_mask: ignore the three
# body rates (1, 2, 4); ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET (32).
_ATTITUDE_TARGET = struct.Struct("<I4fffffBBB3f")
ATTITUDE_TARGET_LEN = _ATTITUDE_TARGET.size  # 51
TYPEMASK_BODY_RATES_IGNORE = 1 | 2 | 4
TYPEMASK_THRUST_BODY_SET = 32
TYPEMASK_THROTTLE_IGNORE = 64
TYPEMASK_ATTITUDE_IGNORE = 128
ATTITUDE_TARGET_TYPE_MASK = TYPEMASK_BODY_RATES_IGNORE | TYPEMASK_THRUST_BODY_SET


def decode_attitude_target(msg) -> dict:
    """The fields of a received SET_ATTITUDE_TARGET, thrust_body included (read from the frame:
    pymavlink's dialect drops the extension; MAVLink 2 strips trailing zero bytes, which the
    receiver fills back in)."""
    buf = bytes(msg.get_msgbuf())
    if buf[0] == 0xFD:  # MAVLink 2: a 10-byte header, the payload length in byte 1
        payload = buf[10 : 10 + buf[1]]
    else:  # MAVLink 1 carries no extensions
        payload = buf[6 : 6 + buf[1]]
    payload = payload[:ATTITUDE_TARGET_LEN].ljust(ATTITUDE_TARGET_LEN, b"\0")
    t, qw, qx, qy, qz, rr, pr, yr, thrust, ts, tc, mask, bx, by, bz = _ATTITUDE_TARGET.unpack(payload)
    return {
        "time_boot_ms": t, "q": (qw, qx, qy, qz), "body_rates": (rr, pr, yr), "thrust": thrust,
        "target_system": ts, "target_component": tc, "type_mask": mask, "thrust_body": (bx, by, bz),
    }  # fmt: skip
SACT_CHANNELS = 8  # SET_ACTUATOR_CONTROL_TARGET.controls


class Encoder:
    """Packs the service's outgoing messages; each pack advances the sequence number. The two
    per-tick setpoints go through FramePackers (reused buffers, no message objects: packing is
    the cost that matters at 1 kHz); the rest through reused pymavlink message objects. The
    targets are read at every pack (the service learns target_system from the first heartbeat)."""

    def __init__(self, mav, target_system: int, target_component: int, group: int = 0):
        self.mav = mav
        self.target_system = target_system
        self.target_component = target_component
        self.group = group
        sact = mavlink2.MAVLink_set_actuator_control_target_message
        self._sact = FramePacker(sact.id, sact.crc_extra, sact.unpacker.format)
        att = mavlink2.MAVLink_set_attitude_target_message
        self._att = FramePacker(att.id, att.crc_extra, _ATTITUDE_TARGET.format)
        self._zeros = (0.0,) * SACT_CHANNELS
        self._hb = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3
        )

    def _pack(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def actuators(self, time_usec: int, commands) -> bytes:
        """SET_ACTUATOR_CONTROL_TARGET (#139): commands[i] in [-1, 1] drives motor i+1 (through a
        PX4 <= 1.13 pass-through mixer or the ArduPilot Lua bridge)."""
        n = len(commands)
        if n > SACT_CHANNELS:
            raise ValueError(f"SET_ACTUATOR_CONTROL_TARGET carries at most {SACT_CHANNELS} motors, got {n}")
        buf = self._sact.pack(self.mav, int(time_usec), *commands, *self._zeros[n:], self.group, self.target_system, self.target_component)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def attitude_target(self, time_boot_ms: int, q, thrust_body) -> bytes:
        """SET_ATTITUDE_TARGET with an attitude quaternion (w, x, y, z; FRD -> NED) and the 3-D
        normalised thrust_body (FRD, each in [-1, 1]); body rates ignored. pymavlink's bundled
        common.xml lacks the thrust_body extension, so the 51-byte payload is packed here."""
        buf = self._att.pack(
            self.mav, int(time_boot_ms) & 0xFFFFFFFF, *q, 0.0, 0.0, 0.0,
            # thrust (the scalar) is ignored with THRUST_BODY_SET; send the body z thrust's size
            # so that a receiver without the extension still sees a sane collective.
            min(1.0, abs(thrust_body[2])),
            self.target_system, self.target_component, ATTITUDE_TARGET_TYPE_MASK, *thrust_body,
        )  # fmt: skip
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def command_long(self, command: int, *params: float, confirmation: int = 0) -> bytes:
        p = list(params) + [0.0] * (7 - len(params))
        msg = mavlink2.MAVLink_command_long_message(self.target_system, self.target_component, command, confirmation, *p)
        return self._pack(msg)

    def heartbeat(self, system_status: int = mavlink2.MAV_STATE_ACTIVE) -> bytes:
        self._hb.system_status = system_status
        return self._pack(self._hb)

    def set_message_interval(self, message_id: int, rate_hz: float) -> bytes:
        interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        return self.command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(message_id), interval_us)

    def request_autopilot_version(self) -> bytes:
        return self.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE, float(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION))

    def set_mode_offboard(self) -> bytes:
        return self.command_long(mavlink2.MAV_CMD_DO_SET_MODE, float(_CUSTOM), float(PX4_MAIN_MODE_OFFBOARD))

    def arm(self, arm: bool = True, force: bool = False) -> bytes:
        """ARM_DISARM; `force` sets param2 21196, which skips the autopilot's checks (ArduPilot
        refuses a plain disarm while it believes it flies)."""
        return self.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, 21196.0 if force else 0.0)

    def takeoff(self, height_m: float) -> bytes:
        """MAV_CMD_NAV_TAKEOFF, param7 the height above home in metres (ArduPilot: GUIDED)."""
        return self.command_long(mavlink2.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan, 0.0, 0.0, float(height_m))


def telemetry_message_ids(source: str) -> tuple[int, ...]:
    if source == "odometry":
        return (mavlink2.MAVLINK_MSG_ID_ODOMETRY,)
    return (mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)


ACK_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
ACK_IN_PROGRESS = mavlink2.MAV_RESULT_IN_PROGRESS


def ack_name(result: int) -> str:
    entry = mavlink2.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"result {result}"
