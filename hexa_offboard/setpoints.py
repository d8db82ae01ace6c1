"""Live 6-DoF setpoints from other processes: validation, the feasible reference, the timeouts.

Pure (every input carries `now`); the service's shell (offboard.py, `SetpointEndpoint` at the end
of this module) moves the datagrams. A local process (a planner, a teleoperation script, a GCS)
sends MAVLink SET_POSITION_TARGET_LOCAL_NED (the position) and SET_ATTITUDE_TARGET (the attitude,
honoured independently of the motion: a fully-actuated vehicle can hold any attitude within
`max_tilt_deg` at any position) to `setpoints.listen` (127.0.0.1 by default). docs/api.md has
the protocol; in short:

- every setpoint is checked (`SetpointGate.position` / `.attitude`): finite, frame LOCAL_NED,
  position inside the geofence (a box about the take-off point), an optional velocity below
  max_speed_m_s, a unit quaternion tilted at most max_tilt_deg, addressed to us, newer than the
  last one from that sender, and the vehicle flying. A refused one changes nothing and is
  counted by its reason (summary.json `setpoints.refused`);
- the accepted targets are not flown as they come: `Smoother` turns them into a reference whose
  speed, acceleration, angular rate and angular acceleration stay inside `Bounds`, derived from
  the airframe's wrench set (`bounds_from_airframe`), so the controller's feed-forward wrench
  stays inside what the rotors can give with a share left for the feedback;
- priority: the pilot always wins (the flight controller leaving OFFBOARD ends the service's
  control: the state machine's PILOT_TAKEOVER); then live setpoints: the first accepted setpoint
  while flying takes over from the mission or the API, for the rest of the flight; then the
  mission / API. A stream that stops (no accepted setpoint for timeout_s) holds where the
  reference comes to rest; land_after_s later the vehicle lands (the machine's LANDING), unless
  the stream resumes first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hexa_offboard.schema import Group, Key

MAV_FRAME_LOCAL_NED = 1
# SET_POSITION_TARGET_LOCAL_NED.type_mask bits (POSITION_TARGET_TYPEMASK)
PT_IGNORE_POSITION = 0b111
PT_IGNORE_VELOCITY = 0b111000
PT_IGNORE_YAW = 1024
# SET_ATTITUDE_TARGET.type_mask bit (ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
AT_IGNORE_ATTITUDE = 128
QUATERNION_TOLERANCE = 0.01  # |q| within 1 % of 1 is normalised (as the telemetry decoder does)
SENDER_RESTART_MS = 1000  # a sender's clock going back by more than this is a restart, not a reorder
REFUSALS = ("not_flying", "not_for_us", "nonfinite", "bad_frame", "unsupported_mask", "outside_geofence", "too_fast", "bad_quaternion", "too_tilted", "out_of_order")

def _check_setpoints(v, where, ctx):
    host, _, port = v["listen"].rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise where("listen", f"expected HOST:PORT, got {v['listen']!r}")
    for key in ("geofence.north_m", "geofence.east_m", "geofence.height_m"):
        lo, hi = v[key]
        if not lo < hi:
            raise where(key, f"expected [min, max] with min < max, got [{lo:g}, {hi:g}]")
    if v["enabled"]:
        try:
            bounds_from_airframe(ctx["airframe"], ctx["control"].gravity, v["max_speed_m_s"], math.radians(v["max_rate_deg_s"]), v["reference_share"], v["torque_share"])
        except ValueError as exc:
            raise where("torque_share", str(exc)) from None


SETPOINTS = Group("SetpointsConfig", "setpoints", (
    Key.boolean("enabled", False, doc="accept live setpoints from other processes (docs/api.md)"),
    Key.string("listen", "127.0.0.1:14590", nonempty=True, doc="HOST:PORT of the UDP endpoint the service owns for them; keep it on loopback (check warns otherwise)"),
    Key.number("timeout_s", 0.5, gt=0.0, le=60.0, doc="no accepted setpoint for this long: hold where the reference comes to rest"),
    Key.number("land_after_s", 5.0, ge=0.0, le=3600.0, doc="held this long after the timeout: land (a resumed stream cancels it)"),
    Key.vector("geofence.north_m", 2, [-5.0, 5.0], ge=-1000.0, le=1000.0, field="fence_north_m", doc="allowed north offsets from the take-off point, m (min, max)"),
    Key.vector("geofence.east_m", 2, [-5.0, 5.0], ge=-1000.0, le=1000.0, field="fence_east_m", doc="allowed east offsets, m"),
    Key.vector("geofence.height_m", 2, [0.3, 5.0], ge=0.0, le=1000.0, field="fence_height_m", doc="allowed heights above the take-off point, m (positive up)"),
    Key.number("max_speed_m_s", 1.0, gt=0.0, le=20.0, doc="the reference's speed limit (and a setpoint's velocity field above it is refused)"),
    Key.number("max_rate_deg_s", 60.0, gt=0.0, le=360.0, doc="the reference's angular rate limit"),
    Key.number("max_tilt_deg", 30.0, ge=0.0, le=90.0, doc="attitude setpoints tilted further from level are refused"),
    Key.number("reference_share", 0.5, gt=0.0, lt=1.0, doc="share of the airframe's wrench set the reference may use; the rest is the feedback's"),
    Key.number("torque_share", 0.1, gt=0.0, lt=1.0, doc="of that, the part for torque (the rest for force): how the bounds are split (tilted_hex_1p5kg, margin 1.22, leaves force for its weight below 0.18)"),
    Key.number("telemetry_hz", 50.0, gt=0.0, le=250.0, doc="the vehicle's state (LOCAL_POSITION_NED, ATTITUDE_QUATERNION, HOME_POSITION) sent back to each sender"),
), checks=(_check_setpoints,))
SetpointsConfig = SETPOINTS.record
SetpointsConfig.__module__ = __name__


# ------------------------------------------------------------------------------ the bounds


@dataclass(frozen=True)
class Bounds:
    speed_m_s: float
    accel_m_s2: float
    rate_rad_s: float
    angular_accel_rad_s2: float
    how: str  # the derivation, in words, for events.log and docs


def bounds_from_airframe(airframe, gravity: float, max_speed_m_s: float, max_rate_rad_s: float, reference_share: float, torque_share: float) -> Bounds:
    """The reference's acceleration limits from the wrench set (design.airframe_report).

    The wrench set W is convex. (0, f) is in W for every force |f| <= r0 (the zero-torque force
    radius) and (tau, 0) for every torque |tau| <= T_min. So, for kappa = torque_share,
    (tau, f) = kappa (tau / kappa, 0) + (1 - kappa) (0, f / (1 - kappa)) is in W whenever
    |tau| <= kappa T_min and |f| <= (1 - kappa) r0. The reference needs f = m (a - g) (body
    frame, |f| <= m g + m |a|) and tau = J alpha + omega x J omega (|tau| <= J_max (|alpha| +
    |omega|^2)). With s = reference_share of the spare of each, the rest left to the feedback:

        a_max     = s ((1 - kappa) r0 - m g) / m
        alpha_max = s kappa T_min / J_max - omega_max^2

    Raises ValueError when nothing is left (the airframe cannot hover at every attitude with
    that split, or omega_max alone uses the torque).
    """
    from hexa_offboard.design import airframe_report

    rep = airframe_report(airframe, gravity)
    m = airframe.mass
    J_max = float(np.max(np.linalg.eigvalsh(np.asarray(airframe.inertia, dtype=float))))
    s, k = reference_share, torque_share
    spare = (1.0 - k) * rep.zero_torque_force_radius - m * gravity
    if spare <= 0.0:
        raise ValueError(f"with torque_share {k:g} the force left ({(1 - k) * rep.zero_torque_force_radius:.3g} N) does not hold the weight ({m * gravity:.3g} N): lower setpoints.torque_share")
    a_max = s * spare / m
    alpha_max = s * k * rep.T_min / J_max - max_rate_rad_s**2
    if alpha_max <= 0.0:
        raise ValueError(f"max_rate_deg_s {math.degrees(max_rate_rad_s):g} alone uses the torque budget ({s * k * rep.T_min:.3g} N m): lower it or raise setpoints.torque_share")
    how = (
        f"acceleration {a_max:.3g} m/s^2 = {s:g} x ((1 - {k:g}) x {rep.zero_torque_force_radius:.3g} N - {m * gravity:.3g} N) / {m:g} kg; "
        f"angular acceleration {alpha_max:.3g} rad/s^2 = {s:g} x {k:g} x {rep.T_min:.3g} N m / {J_max:.3g} kg m^2 - ({max_rate_rad_s:.3g} rad/s)^2"
    )
    return Bounds(max_speed_m_s, a_max, max_rate_rad_s, alpha_max, how)


# ------------------------------------------------------------------------------ validation


@dataclass
class Target:
    position_ned_m: np.ndarray | None = None  # absolute LOCAL_NED
    yaw_rad: float | None = None  # from the position setpoint, used until an attitude setpoint comes
    attitude: np.ndarray | None = None  # 3x3, body FRD -> NED
    quaternion: tuple | None = None  # the same, (w, x, y, z)
    last_accepted: float = -math.inf  # service clock


@dataclass
class SetpointGate:
    """Checks each setpoint and keeps the latest accepted targets."""

    cfg: object  # SetpointsConfig
    system_id: int
    component_id: int
    home: np.ndarray | None = None  # take-off point (NED), set when the flight starts; None: not flying
    target: Target = field(default_factory=Target)
    accepted: int = 0
    refused: dict = field(default_factory=lambda: {r: 0 for r in REFUSALS})
    _last_ms: dict = field(default_factory=dict)  # (sender, kind) -> time_boot_ms

    def _refuse(self, why: str) -> str:
        self.refused[why] += 1
        return why

    def _common(self, sender, kind, time_boot_ms, target_system, target_component) -> str | None:
        if target_system not in (0, self.system_id) or target_component not in (0, self.component_id):
            return self._refuse("not_for_us")
        if self.home is None:
            return self._refuse("not_flying")
        last = self._last_ms.get((sender, kind))
        if last is not None and 0 <= last - time_boot_ms <= SENDER_RESTART_MS:
            return self._refuse("out_of_order")
        return None

    def position(self, now, sender, time_boot_ms, target_system, target_component, frame, type_mask, xyz, vxyz, yaw) -> str | None:
        """SET_POSITION_TARGET_LOCAL_NED; None if accepted, else the reason it was refused."""
        if not all(math.isfinite(x) for x in (*xyz, *vxyz, yaw)):
            return self._refuse("nonfinite")  # before anything else: NaN compares false everywhere
        if (why := self._common(sender, "position", time_boot_ms, target_system, target_component)) is not None:
            return why
        if frame != MAV_FRAME_LOCAL_NED:
            return self._refuse("bad_frame")
        if type_mask & PT_IGNORE_POSITION:
            return self._refuse("unsupported_mask")
        c = self.cfg
        off = np.asarray(xyz, dtype=float) - self.home
        height = -off[2]
        if not (c.fence_north_m[0] <= off[0] <= c.fence_north_m[1] and c.fence_east_m[0] <= off[1] <= c.fence_east_m[1] and c.fence_height_m[0] <= height <= c.fence_height_m[1]):
            return self._refuse("outside_geofence")
        if not type_mask & PT_IGNORE_VELOCITY and math.hypot(*vxyz) > c.max_speed_m_s:
            return self._refuse("too_fast")
        self._last_ms[(sender, "position")] = time_boot_ms
        t = self.target
        t.position_ned_m = np.asarray(xyz, dtype=float)
        if not type_mask & PT_IGNORE_YAW:
            t.yaw_rad = float(yaw)
        t.last_accepted = now
        self.accepted += 1
        return None

    def attitude(self, now, sender, time_boot_ms, target_system, target_component, type_mask, q) -> str | None:
        """SET_ATTITUDE_TARGET (q = w, x, y, z: body FRD to NED); rates and thrust are not used."""
        if not all(math.isfinite(x) for x in q):
            return self._refuse("nonfinite")
        if (why := self._common(sender, "attitude", time_boot_ms, target_system, target_component)) is not None:
            return why
        if type_mask & AT_IGNORE_ATTITUDE:
            return self._refuse("unsupported_mask")
        n = math.sqrt(sum(x * x for x in q))
        if abs(n - 1.0) > QUATERNION_TOLERANCE:
            return self._refuse("bad_quaternion")
        w, x, y, z = (v / n for v in q)
        R = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])  # fmt: skip
        if math.degrees(math.acos(max(-1.0, min(1.0, R[2, 2])))) > self.cfg.max_tilt_deg:
            return self._refuse("too_tilted")
        self._last_ms[(sender, "attitude")] = time_boot_ms
        self.target.attitude = R
        self.target.quaternion = (w, x, y, z)
        self.target.last_accepted = now
        self.accepted += 1
        return None


# ------------------------------------------------------------------------------ the reference


def _norm(v) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _scaled(v, k) -> tuple:
    return (v[0] * k, v[1] * k, v[2] * k)


def _clamped(v, limit: float) -> tuple:
    n = _norm(v)
    return tuple(v) if n <= limit else _scaled(v, limit / n)


def _qmul(a, b) -> tuple:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)  # fmt: skip


def _qrot(q) -> tuple:
    """Row-major rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))  # fmt: skip


def _qlog_err(q, qt) -> tuple:
    """Rotation vector (body frame of q) from q to qt, the short way (|angle| <= pi)."""
    w, x, y, z = _qmul((q[0], -q[1], -q[2], -q[3]), qt)
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    sv = math.sqrt(x * x + y * y + z * z)
    if sv < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(sv, w) / sv
    return (k * x, k * y, k * z)


def _qexp(v) -> tuple:
    """Unit quaternion of the rotation vector v."""
    th = _norm(v)
    if th < 1e-9:
        return (1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2])
    k = math.sin(0.5 * th) / th
    return (math.cos(0.5 * th), k * v[0], k * v[1], k * v[2])


def _quat_of(R) -> tuple:
    from hexa_offboard.se3 import rot_to_quat

    return tuple(float(x) for x in rot_to_quat(np.asarray(R, dtype=float)))


class Smoother:
    """A reference that chases a target pose within `Bounds`, one step per control tick.

    Translation (world NED) and rotation (body FRD, on SO(3)) each: the wanted velocity points
    at the target with magnitude min(v_max, sqrt(a_max d), k d) (the square root brakes in time
    at half the allowed deceleration, the linear part settles); the acceleration follows it,
    a = clamp(K (v_wanted - v), a_max), K = 4 k, which makes the settling linear part critically
    damped. So |v| <= v_max, |a| <= a_max, |omega| <= omega_max, |alpha| <= alpha_max at every
    tick, whatever the targets do. `flat` is the controller's reference (Reference.flat layout).
    In Python floats with a quaternion attitude: it runs every tick (about 25 us, not 150 with
    numpy's small-array overhead).
    """

    K = 10.0  # 1/s: how fast the acceleration follows the wanted velocity (0.1 s)

    def __init__(self, bounds: Bounds, r_flat):
        self.b = bounds
        r = [float(x) for x in r_flat]
        R = np.array(r[:9]).reshape(3, 3)
        self.q = _quat_of(R)
        self.p = tuple(r[9:12])
        self.w = tuple(r[12:15])  # body
        self.v = tuple((R @ r[15:18]).tolist())  # world
        self.alpha = tuple(r[18:21])
        self.a = tuple((R @ (np.array(r[21:24]) + np.cross(r[12:15], r[15:18]))).tolist())
        self.p_target, self.q_target = self.p, self.q
        self.flat = tuple(r)

    @property
    def R(self) -> np.ndarray:
        return np.array(_qrot(self.q)).reshape(3, 3)

    @property
    def R_target(self) -> np.ndarray:
        return np.array(_qrot(self.q_target)).reshape(3, 3)

    @R_target.setter
    def R_target(self, R) -> None:
        self.q_target = _quat_of(R)

    def stopping_point(self) -> tuple:
        """Where the position comes to rest braking at half a_max from now (the hold target)."""
        k = _norm(self.v) / self.b.accel_m_s2
        return tuple(p + v * k for p, v in zip(self.p, self.v))

    @property
    def at_rest(self) -> bool:
        """Settled to a millimetre and a milliradian: a landing may start from here."""
        dp = tuple(a - b for a, b in zip(self.p_target, self.p))
        return _norm(self.v) < 1e-3 and _norm(self.w) < 1e-3 and _norm(dp) < 1e-3 and _norm(_qlog_err(self.q, self.q_target)) < 1e-3

    def _chase(self, e, v, speed, accel, dt):
        """One step of the wanted-velocity law on error e: returns (new rate, acceleration)."""
        K = self.K
        d = _norm(e)
        want = _scaled(e, min(speed, math.sqrt(accel * d), 0.25 * K * d) / d) if d > 0.0 else (0.0, 0.0, 0.0)
        a = _clamped(tuple(K * (x - y) for x, y in zip(want, v)), accel)
        return _clamped(tuple(x + y * dt for x, y in zip(v, a)), speed), a

    def step(self, dt: float) -> tuple:
        b = self.b
        e = tuple(t - p for t, p in zip(self.p_target, self.p))
        v_new, self.a = self._chase(e, self.v, b.speed_m_s, b.accel_m_s2, dt)
        self.p = tuple(p + 0.5 * (v0 + v1) * dt for p, v0, v1 in zip(self.p, self.v, v_new))
        self.v = v_new
        w_new, self.alpha = self._chase(_qlog_err(self.q, self.q_target), self.w, b.rate_rad_s, b.angular_accel_rad_s2, dt)
        q = _qmul(self.q, _qexp(tuple(0.5 * (w0 + w1) * dt for w0, w1 in zip(self.w, w_new))))
        n = math.sqrt(sum(x * x for x in q))
        self.q = tuple(x / n for x in q)
        self.w = w_new
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R = _qrot(self.q)
        vx, vy, vz = self.v
        vb = (r00 * vx + r10 * vy + r20 * vz, r01 * vx + r11 * vy + r21 * vz, r02 * vx + r12 * vy + r22 * vz)  # R^T v
        ax, ay, az = self.a
        ab = (r00 * ax + r10 * ay + r20 * az, r01 * ax + r11 * ay + r21 * az, r02 * ax + r12 * ay + r22 * az)
        wx, wy, wz = self.w
        dv = (ab[0] - (wy * vb[2] - wz * vb[1]), ab[1] - (wz * vb[0] - wx * vb[2]), ab[2] - (wx * vb[1] - wy * vb[0]))
        self.flat = (*R, *self.p, *self.w, *vb, *self.alpha, *dv)
        return self.flat

    def sample_flat(self, t: float) -> tuple:  # a Trajectory for the mission's timeline
        return self.flat


class LiveSetpoints:
    """The gate, the smoother and the timeouts, for the service's tick."""

    def __init__(self, cfg, bounds: Bounds, system_id: int, component_id: int):
        self.cfg, self.bounds = cfg, bounds
        self.gate = SetpointGate(cfg, system_id, component_id)
        self.smoother: Smoother | None = None
        self.engaged_at: float | None = None
        self.holding_since: float | None = None
        self.timeouts = 0  # times the stream stopped
        self.resumed = 0
        self._last_step = None

    def start_flight(self, home_ned) -> None:
        self.gate.home = np.asarray(home_ned, dtype=float).copy()

    def stop_flight(self) -> None:
        self.gate.home = None

    def wants_control(self, now: float) -> bool:
        """A fresh accepted setpoint and not engaged yet: take over this tick."""
        return self.smoother is None and self.gate.home is not None and now - self.gate.target.last_accepted <= self.cfg.timeout_s

    def engage(self, now: float, r_flat) -> Smoother:
        self.smoother = Smoother(self.bounds, r_flat)
        self.engaged_at = now
        return self.smoother

    def step(self, now: float, dt: float, landing: bool = False) -> list[tuple[str, str]]:
        """Advance the reference to `now` (by `dt`, the control period, on the first step; then by
        the time since the last step, so skipped deadlines do not slow the reference down: the
        bounds hold whatever the step). Returns events (level, text) for the log."""
        if self._last_step is not None:
            dt = min(max(now - self._last_step, 0.0), 10.0 * dt)  # a stall longer than that is the failsafes' business
        self._last_step = now
        out = []
        sm, t = self.smoother, self.gate.target
        fresh = now - t.last_accepted <= self.cfg.timeout_s
        if landing:  # the mission lands from where this comes to rest
            if self.holding_since is None:
                self.holding_since = now
                sm.p_target = sm.stopping_point()
        elif fresh:
            if self.holding_since is not None:
                self.holding_since = None
                self.resumed += 1
                out.append(("info", "setpoint stream resumed"))
            if t.position_ned_m is not None:
                sm.p_target = tuple(t.position_ned_m.tolist())
            if t.quaternion is not None:
                sm.q_target = t.quaternion
            elif t.yaw_rad is not None:
                sm.q_target = (math.cos(0.5 * t.yaw_rad), 0.0, 0.0, math.sin(0.5 * t.yaw_rad))  # level, that heading
        elif self.holding_since is None:
            self.holding_since = now
            self.timeouts += 1
            sm.p_target = sm.stopping_point()
            out.append(("warning", f"no accepted setpoint for {self.cfg.timeout_s:g} s: holding; landing in {self.cfg.land_after_s:g} s unless the stream resumes"))
        sm.step(dt)
        return out

    def land_request(self, now: float) -> str | None:
        """The reason to land, once the stream has been gone for timeout_s + land_after_s."""
        if self.smoother is not None and self.holding_since is not None and now - self.holding_since >= self.cfg.land_after_s:
            return f"setpoint stream lost for {self.cfg.timeout_s + self.cfg.land_after_s:g} s: landing"
        return None

    def summary(self) -> dict:
        g = self.gate
        return {
            "accepted": g.accepted,
            "refused": dict(g.refused),
            "engaged_at_s": self.engaged_at,
            "timeouts": self.timeouts,
            "resumed": self.resumed,
            "bounds": {"speed_m_s": self.bounds.speed_m_s, "accel_m_s2": self.bounds.accel_m_s2, "rate_rad_s": self.bounds.rate_rad_s, "angular_accel_rad_s2": self.bounds.angular_accel_rad_s2},
        }


# ------------------------------------------------------------------------------ the shell


class SetpointEndpoint:
    """The UDP socket the service owns for live setpoints (asyncio; no decision is made here).

    Datagrams go through the service's receive path (`Receiver`: garbage and bad frames are
    counted, never raised); SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET go to the
    gate, every other message is counted `other` and ignored. Unsigned: keep it on loopback.
    Back to every address that sent a valid frame in the last CLIENT_TTL_S: the vehicle's state
    at telemetry_hz (LOCAL_POSITION_NED, ATTITUDE_QUATERNION; HOME_POSITION, the take-off point
    the geofence is about, while flying), which also paces a client on the service's clock.
    """

    CLIENT_TTL_S = 5.0

    def __init__(self, cfg, live: LiveSetpoints, now, system_id: int, component_id: int):
        from hexa_offboard.mavlink.receiver import Receiver, new_mavlink

        self.cfg, self.live, self.now = cfg, live, now
        self.mav = new_mavlink(system_id, component_id)
        self.receiver = Receiver(new_mavlink(system_id, component_id), self._on_message)
        self.other = 0
        self.datagrams = 0  # received, any content
        self.states_sent = 0  # state bursts sent (to all clients)
        self.clients: dict = {}  # address -> last heard (service clock)
        self.transport = None
        self._next_state = -math.inf

    @classmethod
    async def open(cls, cfg, live, now, system_id, component_id) -> "SetpointEndpoint":
        import asyncio

        from hexa_offboard.errors import ConfigError

        self = cls(cfg, live, now, system_id, component_id)
        host, _, port = cfg.listen.rpartition(":")
        try:
            port_n = int(port)
        except ValueError:
            raise ConfigError(f"expected HOST:PORT, got {cfg.listen!r}", key="setpoints.listen") from None
        outer = self

        class Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):
                outer.datagrams += 1
                outer.receiver.feed(data, addr, outer.now())

            def error_received(self, exc):  # a client gone (ICMP port unreachable): forget nothing, send on
                pass

        loop = asyncio.get_running_loop()
        try:
            self.transport, _ = await loop.create_datagram_endpoint(Proto, local_addr=(host.strip("[]") or "127.0.0.1", port_n))
        except OSError as exc:
            raise ConfigError(f"cannot listen on {cfg.listen}: {exc.strerror or exc}", key="setpoints.listen") from None
        return self

    @property
    def local_address(self):
        return self.transport.get_extra_info("sockname")

    def _on_message(self, msg, addr, now) -> None:
        self.clients[addr] = now
        kind = msg.get_type()
        gate = self.live.gate
        sender = (addr, msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            gate.position(now, sender, msg.time_boot_ms, msg.target_system, msg.target_component, msg.coordinate_frame, msg.type_mask,
                          (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), msg.yaw)  # fmt: skip
        elif kind == "SET_ATTITUDE_TARGET":
            gate.attitude(now, sender, msg.time_boot_ms, msg.target_system, msg.target_component, msg.type_mask, tuple(msg.q))
        else:
            self.other += 1

    def send_state(self, now: float, state, home) -> None:
        if now < self._next_state or self.transport is None:
            return
        self._next_state = now + 1.0 / self.cfg.telemetry_hz
        for addr, heard in list(self.clients.items()):
            if now - heard > self.CLIENT_TTL_S:
                del self.clients[addr]
        if not self.clients:
            return
        from hexa_offboard.se3 import quat_from_rot_flat

        ms = int(now * 1000) & 0xFFFFFFFF
        v = state.R @ state.v
        q = state.q or quat_from_rot_flat(state.R.ravel().tolist())
        bufs = [
            self.mav.local_position_ned_encode(ms, *(float(x) for x in state.p), *(float(x) for x in v)).pack(self.mav),
            self.mav.attitude_quaternion_encode(ms, *(float(x) for x in q), *(float(x) for x in state.omega)).pack(self.mav),
        ]
        if home is not None:
            h = home[:3, 3]
            bufs.append(self.mav.home_position_encode(0, 0, 0, float(h[0]), float(h[1]), float(h[2]), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0).pack(self.mav))
        data = b"".join(bufs)
        for addr in self.clients:
            self.transport.sendto(data, addr)
        self.states_sent += 1

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
