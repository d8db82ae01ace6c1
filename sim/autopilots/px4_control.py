"""PX4's multicopter control laws, as the simulated PX4 runs them (pure functions and small
classes; quaternions (w, x, y, z) rotating body FRD into world NED, as PX4's Quatf). The
attitude and rate loops are Python floats (they run at 200-1000 Hz), position control numpy.

Each piece names the PX4 file it follows (docs/simulator.md has the table):

* `AttitudeControl`  src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp (the classic
  quaternion P law with yaw weight and rate limits; not main's reference model)
* `RateControl`      src/lib/rate_control/rate_control.cpp (PID on the rate error, D on the
  measured angular acceleration, anti-windup from the allocator's saturation flags)
* `PositionControl`  src/modules/mc_pos_control/PositionControl/PositionControl.cpp (position P
  -> velocity PID -> acceleration -> thrust vector, NaN = axis not controlled)
* `thrust_to_attitude`, `limit_tilt`, `constrain_xy`
                     src/modules/mc_pos_control/PositionControl/ControlMath.cpp
"""

from __future__ import annotations

import math

import numpy as np

G = 9.80665  # CONSTANTS_ONE_G
FLT_EPSILON = 1.1920929e-07


# -- quaternion helpers (Hamilton product, as matrix::Quaternion) -------------------------------
# In Python floats, tuples in and out: the attitude and rate loops run at 200-1000 Hz in the
# simulated PX4, and numpy's per-call cost on 3- and 4-vectors was most of their time.

NAN4 = (math.nan, math.nan, math.nan, math.nan)


def qmul(a, b) -> tuple:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )  # fmt: skip


def qinv(q) -> tuple:
    w, x, y, z = q
    n2 = w * w + x * x + y * y + z * z
    if n2 == 0.0:
        return NAN4
    return (w / n2, -x / n2, -y / n2, -z / n2)


def qnormalize(q) -> tuple:
    """q / |q|; a zero or non-finite q gives NaN (as numpy's 0 / 0 did)."""
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n == 0.0:
        return NAN4
    return (w / n, x / n, y / n, z / n)


def qcanonical(q) -> tuple:
    """The same rotation with w >= 0 (matrix::Quaternion::canonical)."""
    w, x, y, z = q
    if w < 0.0 or (w == 0.0 and (x < 0.0 or (x == 0.0 and (y < 0.0 or (y == 0.0 and z < 0.0))))):
        return (-w, -x, -y, -z)
    return (w, x, y, z)


def dcm(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def dcm_z(q) -> tuple:
    w, x, y, z = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), w * w - x * x - y * y + z * z)


def quat_from_dcm(R) -> np.ndarray:
    """matrix::Quaternion(const Dcm &) (Shepperd's method, largest diagonal first)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0)
        q = [s * 0.5, (R[2, 1] - R[1, 2]) * 0.5 / s, (R[0, 2] - R[2, 0]) * 0.5 / s, (R[1, 0] - R[0, 1]) * 0.5 / s]
    else:
        i = int(np.argmax([R[0, 0], R[1, 1], R[2, 2]]))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(R[i, i] - R[j, j] - R[k, k] + 1.0)
        q = [0.0, 0.0, 0.0, 0.0]
        q[i + 1] = s * 0.5
        s = 0.5 / s
        q[0] = (R[k, j] - R[j, k]) * s
        q[j + 1] = (R[j, i] + R[i, j]) * s
        q[k + 1] = (R[k, i] + R[i, k]) * s
    return np.array(qnormalize(q))


def quat_between(src, dst, eps: float = 1e-5) -> tuple:
    """matrix::Quaternion(src, dst): the shortest rotation taking src to dst."""
    sx, sy, sz = src
    dx, dy, dz = dst
    cx, cy, cz = sy * dz - sz * dy, sz * dx - sx * dz, sx * dy - sy * dx
    dt = sx * dx + sy * dy + sz * dz
    if math.sqrt(cx * cx + cy * cy + cz * cz) < eps and dt < 0.0:
        ax, ay, az = abs(sx), abs(sy), abs(sz)
        if ax < ay:
            axis = (1.0, 0.0, 0.0) if ax < az else (0.0, 0.0, 1.0)
        else:
            axis = (0.0, 1.0, 0.0) if ay < az else (0.0, 0.0, 1.0)
        w = 0.0
        ux, uy, uz = axis
        cx, cy, cz = sy * uz - sz * uy, sz * ux - sx * uz, sx * uy - sy * ux
    else:
        w = dt + math.sqrt((sx * sx + sy * sy + sz * sz) * (dx * dx + dy * dy + dz * dz))
    return qnormalize((w, cx, cy, cz))


def yaw_of(q) -> float:
    w, x, y, z = q
    return math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


def _finite(v) -> bool:
    for c in v:
        if not math.isfinite(c):
            return False
    return True


def _clip(x: float, limit: float) -> float:
    return min(max(x, -limit), limit)  # x first: a NaN stays NaN, as np.clip keeps it


# -- attitude ------------------------------------------------------------------------------------


class AttitudeControl:
    """AttitudeControl::update: quaternion error with the yaw weight, P gain, yaw feed-forward,
    rate limits. `set_gains(p, yaw_weight, rate_limit)`: p (3) rad/s per rad, the yaw gain divided by
    the weight as setProportionalGain does (so MC_YAW_P is the true yaw gain)."""

    def __init__(self):
        self.p = (6.5, 6.5, 2.8)
        self.yaw_w = 0.4
        self.rate_limit = tuple(math.radians(r) for r in (220.0, 220.0, 200.0))
        self.qd = (1.0, 0.0, 0.0, 0.0)
        self.yawspeed_sp = math.nan

    def set_gains(self, p, yaw_weight: float, rate_limit) -> None:
        self.yaw_w = min(max(float(yaw_weight), 0.0), 1.0)
        p = [float(g) for g in p]
        if self.yaw_w > 1e-4:
            p[2] /= self.yaw_w
        self.p = tuple(p)
        self.rate_limit = tuple(float(r) for r in rate_limit)

    def set_setpoint(self, qd, yawspeed_sp: float = math.nan) -> None:
        # setAttitudeSetpoint normalises (main: read; v1.14: inferred). A NaN stays NaN.
        self.qd = qnormalize(qd)
        self.yawspeed_sp = yawspeed_sp

    def update(self, q) -> tuple:
        """The body rate setpoint (rad/s, roll pitch yaw) for the attitude q (w, x, y, z)."""
        q = tuple(float(c) for c in q)
        qd = self.qd
        e_z_d = dcm_z(qd)
        qd_red = quat_between(dcm_z(q), e_z_d) if _finite(e_z_d) else NAN4
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd  # a 180 deg tilt error: full attitude control instead of reduced
        else:
            qd_red = qmul(qd_red, q)
        qd_dyaw = qcanonical(qmul(qinv(qd_red), qd)) if _finite(qd_red) else NAN4
        w0 = min(max(qd_dyaw[0], -1.0), 1.0) if math.isfinite(qd_dyaw[0]) else math.nan
        w3 = min(max(qd_dyaw[3], -1.0), 1.0) if math.isfinite(qd_dyaw[3]) else math.nan
        qd = qmul(qd_red, (math.cos(self.yaw_w * math.acos(w0)), 0.0, 0.0, math.sin(self.yaw_w * math.asin(w3))))
        _, ex, ey, ez = qcanonical(qmul(qinv(q), qd))
        p = self.p
        rx, ry, rz = 2.0 * ex * p[0], 2.0 * ey * p[1], 2.0 * ez * p[2]
        yawspeed = self.yawspeed_sp
        if math.isfinite(yawspeed):
            w, x, y, z = q  # + q.inversed().dcm_z() * yawspeed: the world z axis in body axes
            rx += 2 * (x * z - w * y) * yawspeed
            ry += 2 * (y * z + w * x) * yawspeed
            rz += (1 - 2 * (x * x + y * y)) * yawspeed
        lim = self.rate_limit
        return (_clip(rx, lim[0]), _clip(ry, lim[1]), _clip(rz, lim[2]))


# -- rates ---------------------------------------------------------------------------------------


class RateControl:
    """RateControl::update / updateIntegral. Gains per axis (roll, pitch, yaw): P, I, D already
    multiplied by K (MC_*RATE_K), FF, integrator limit. Python floats per axis (it runs on every
    gyro sample)."""

    def __init__(self):
        self.p = self.i = self.d = self.ff = self.lim_int = (0.0, 0.0, 0.0)
        self.integral = [0.0, 0.0, 0.0]
        self.sat_pos = self.sat_neg = (False, False, False)

    def set_gains(self, p, i, d, ff, k, lim_int) -> None:
        k = [float(x) for x in k]
        self.p = tuple(a * float(b) for a, b in zip(k, p))
        self.i = tuple(a * float(b) for a, b in zip(k, i))
        self.d = tuple(a * float(b) for a, b in zip(k, d))
        self.ff = tuple(float(x) for x in ff)
        self.lim_int = tuple(float(x) for x in lim_int)

    def reset_integral(self) -> None:
        self.integral = [0.0, 0.0, 0.0]

    def set_saturation(self, positive, negative) -> None:
        """Per-axis flags (any sequence of truths) of the allocator's last output."""
        self.sat_pos, self.sat_neg = positive, negative

    def update(self, rate, rate_sp, angular_accel, dt: float, landed: bool) -> tuple:
        """The torque setpoint (normalised, roll pitch yaw); the integral advances unless landed."""
        integral = self.integral
        p, i_gain, d, ff, lim = self.p, self.i, self.d, self.ff, self.lim_int
        torque = []
        for k in range(3):
            sp = rate_sp[k]
            e = sp - rate[k]
            torque.append(p[k] * e + integral[k] - d[k] * angular_accel[k] + ff[k] * sp)
            if landed:
                continue
            if self.sat_pos[k]:
                e = min(e, 0.0)
            if self.sat_neg[k]:
                e = max(e, 0.0)
            f = e / math.radians(400.0)
            f = max(0.0, 1.0 - f * f)
            ri = integral[k] + f * i_gain[k] * e * dt
            if math.isfinite(ri):
                integral[k] = min(max(ri, -lim[k]), lim[k])
        return tuple(torque)


# -- position ------------------------------------------------------------------------------------


def _add_if_not_nan(sp: np.ndarray, addition: np.ndarray) -> np.ndarray:
    """ControlMath::addIfNotNanVector3f."""
    out = sp.copy()
    for k in range(3):
        if math.isfinite(out[k]) and math.isfinite(addition[k]):
            out[k] += addition[k]
        elif not math.isfinite(out[k]):
            out[k] = addition[k]
    return out


def constrain_xy(v0, v1, vmax: float) -> np.ndarray:
    """ControlMath::constrainXY: v0 + v1 limited to vmax, v0 (the position part) first."""
    v0 = np.asarray(v0, dtype=float)
    v1 = np.asarray(v1, dtype=float)
    if np.linalg.norm(v0 + v1) <= vmax:
        return v0 + v1
    if np.linalg.norm(v0) >= vmax:
        return v0 / np.linalg.norm(v0) * vmax
    if np.linalg.norm(v1 - v0) < 0.001:
        return v0 / np.linalg.norm(v0) * vmax
    if np.linalg.norm(v0) < 0.001:
        return v1 / np.linalg.norm(v1) * vmax
    u1 = v1 / np.linalg.norm(v1)
    m = float(u1 @ v0)
    c = float(v0 @ v0) - vmax * vmax
    s = -m + math.sqrt(m * m - c)
    return v0 + u1 * s


def limit_tilt(body_unit, world_unit, max_angle: float) -> np.ndarray:
    """ControlMath::limitTilt."""
    dot = float(np.dot(body_unit, world_unit))
    angle = min(math.acos(max(-1.0, min(1.0, dot))), max_angle)
    rejection = body_unit - dot * world_unit
    if float(np.dot(rejection, rejection)) < FLT_EPSILON:
        rejection = np.array([1.0, 0.0, 0.0])
    return math.cos(angle) * world_unit + math.sin(angle) * rejection / np.linalg.norm(rejection)


def bodyz_to_attitude(body_z, yaw_sp: float) -> np.ndarray:
    """ControlMath::bodyzToAttitude: the attitude whose body z is body_z with heading yaw_sp."""
    body_z = np.asarray(body_z, dtype=float).copy()
    if float(body_z @ body_z) < FLT_EPSILON:
        body_z[2] = 1.0
    body_z /= np.linalg.norm(body_z)
    y_c = np.array([-math.sin(yaw_sp), math.cos(yaw_sp), 0.0])
    body_x = np.cross(y_c, body_z)
    if body_z[2] < 0.0:
        body_x = -body_x  # keep the nose to the front while upside down
    if abs(body_z[2]) < 1e-6:
        body_x = np.array([0.0, 0.0, 1.0])
    body_x /= np.linalg.norm(body_x)
    body_y = np.cross(body_z, body_x)
    return quat_from_dcm(np.column_stack([body_x, body_y, body_z]))


def thrust_to_attitude(thr_sp, yaw_sp: float):
    """ControlMath::thrustToAttitude: (q_d, thrust_body) with thrust only along body z."""
    thr_sp = np.asarray(thr_sp, dtype=float)
    q = bodyz_to_attitude(-thr_sp, yaw_sp)
    return q, np.array([0.0, 0.0, -float(np.linalg.norm(thr_sp))])


class PositionControl:
    """PositionControl::update. Setpoints pos_sp, vel_sp, acc_sp (NED; NaN = not given), yaw_sp.
    Output thr_sp: the normalised thrust vector in NED (hover_thrust holds the weight)."""

    def __init__(self):
        self.gain_pos_p = np.array([0.95, 0.95, 1.0])
        self.gain_vel_p = np.array([1.8, 1.8, 4.0])
        self.gain_vel_i = np.array([0.4, 0.4, 2.0])
        self.gain_vel_d = np.array([0.2, 0.2, 0.0])
        self.lim_vel_horizontal = 12.0
        self.lim_vel_up = 3.0
        self.lim_vel_down = 1.5
        self.lim_thr_min = 0.12
        self.lim_thr_max = 1.0
        self.lim_thr_xy_margin = 0.3
        self.lim_tilt = math.radians(45.0)
        self.hover_thrust = 0.5
        self.vel_int = np.zeros(3)
        self.thr_sp = np.zeros(3)

    def reset_integral(self) -> None:
        self.vel_int = np.zeros(3)

    def update(self, pos, vel, vel_dot, pos_sp, vel_sp, acc_sp, dt: float) -> np.ndarray:
        pos_sp = np.asarray(pos_sp, dtype=float)
        vel_sp = np.asarray(vel_sp, dtype=float).copy()
        acc_sp = np.asarray(acc_sp, dtype=float).copy()
        # _positionControl
        vel_sp_position = (pos_sp - pos) * self.gain_pos_p
        vel_sp = _add_if_not_nan(vel_sp, vel_sp_position)
        vsp_pos = np.where(np.isfinite(vel_sp_position), vel_sp_position, 0.0)
        vel_sp[:2] = constrain_xy(vsp_pos[:2], (vel_sp - vsp_pos)[:2], self.lim_vel_horizontal)
        vel_sp[2] = min(max(vel_sp[2], -self.lim_vel_up), self.lim_vel_down)
        # _velocityControl
        self.vel_int[2] = min(max(self.vel_int[2], -G), G)
        vel_error = vel_sp - vel
        acc_sp_velocity = vel_error * self.gain_vel_p + self.vel_int - vel_dot * self.gain_vel_d
        acc_sp = _add_if_not_nan(acc_sp, acc_sp_velocity)
        thr = self._acceleration_control(acc_sp)
        if (thr[2] >= -self.lim_thr_min and vel_error[2] >= 0.0) or (thr[2] <= -self.lim_thr_max and vel_error[2] <= 0.0):
            vel_error[2] = 0.0
        xy = thr[:2].copy()
        xy_norm = float(np.linalg.norm(xy))
        thr_max_sq = self.lim_thr_max**2
        allocated_xy = min(xy_norm, self.lim_thr_xy_margin)
        thr[2] = max(thr[2], -math.sqrt(max(0.0, thr_max_sq - allocated_xy**2)))
        thr_max_xy_sq = thr_max_sq - thr[2] ** 2
        thr_max_xy = math.sqrt(thr_max_xy_sq) if thr_max_xy_sq > 0.0 else 0.0
        if xy_norm > thr_max_xy:
            thr[:2] = xy / xy_norm * thr_max_xy
        # tracking anti-windup, horizontal
        acc_produced = thr[:2] * (G / self.hover_thrust)
        arw_gain = 2.0 / self.gain_vel_p[0]
        acc_xy = acc_sp[:2]
        acc_limited = acc_produced if float(acc_xy @ acc_xy) > float(acc_produced @ acc_produced) else acc_xy
        vel_error[:2] = vel_error[:2] - arw_gain * (acc_xy - acc_limited)
        vel_error = np.where(np.isfinite(vel_error), vel_error, 0.0)
        self.vel_int = self.vel_int + vel_error * self.gain_vel_i * dt
        self.thr_sp = thr
        return thr

    def _acceleration_control(self, acc_sp) -> np.ndarray:
        # z_specific_force = -g: horizontal and vertical acceleration decoupled for the attitude
        body_z = np.array([-acc_sp[0], -acc_sp[1], G])
        body_z = limit_tilt(body_z / np.linalg.norm(body_z), np.array([0.0, 0.0, 1.0]), self.lim_tilt)
        thrust_ned_z = acc_sp[2] * (self.hover_thrust / G) - self.hover_thrust
        collective = min(thrust_ned_z / float(body_z[2]), -self.lim_thr_min)
        return body_z * collective
