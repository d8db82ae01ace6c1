"""ArduCopter's own controllers for the 6-DoF scripting frame, as the simulated ArduPilot flies
them (pure; Python floats, world NED / body FRD as elsewhere in the simulator; ArduPilot itself
works in NEU centimetres, converted here once).

    position -> velocity -> acceleration (PosControl, AC_PosControl.cpp)
    acceleration -> thrust vector -> forward/lateral + a level attitude target
        (AttitudeControl6DoF.thrust_vector, AC_AttitudeControl_Multi_6DoF.cpp
         input_thrust_vector_heading + set_forward_lateral)
    attitude target -> body rate target -> roll/pitch/yaw (AttitudeControl6DoF.rate_run,
        AC_AttitudeControl.cpp angle P, AC_AttitudeControl_Multi.cpp rate PIDs)
    throttle (PosControl.update_z: accel PID * 0.001 + MOT_THST_HOVER, angle boost)

then the frame script's mixer (sim/ardupilot/mixer.py) with throttle/forward/lateral/roll/pitch/
yaw. What is simplified, each said where it is done: no input shaping (ATC_INPUT_TC, the
jerk-limited kinematic shaping of AC_PosControl, the acceleration limits of the attitude
targets), no notch or target/error filters except the D-term and yaw-error low-passes, no
hover-throttle learning, no EKF (the truth, as the rest of the simulator).
"""

from __future__ import annotations

import math

GRAVITY_MSS = 9.80665  # AP_Math GRAVITY_MSS


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """AP_Math control.cpp sqrt_controller: linear near zero, square root beyond (a constant
    deceleration `second_ord_lim`), never more than the error in one step."""
    if second_ord_lim <= 0.0:
        correction = error * p
    elif p == 0.0:
        correction = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error)
    else:
        linear_dist = second_ord_lim / (p * p)
        if error > linear_dist:
            correction = math.sqrt(2.0 * second_ord_lim * (error - linear_dist / 2.0))
        elif error < -linear_dist:
            correction = -math.sqrt(2.0 * second_ord_lim * (-error - linear_dist / 2.0))
        else:
            correction = error * p
    if dt > 0.0:
        limit = abs(error) / dt
        correction = max(-limit, min(limit, correction))
    return correction


def lowpass_alpha(hz: float, dt: float) -> float:
    """LowPassFilter's first-order coefficient (0 Hz: no filter)."""
    if hz <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * hz)
    return dt / (dt + rc)


class PID:
    """AC_PID reduced to what the defaults use: P and I on the error, D on the error's low-passed
    derivative (FLTD), integrator clamped to IMAX and frozen while `limit` pushes the same way
    (update_all's limit flag); the target and error filters (FLTT/FLTE) only where given."""

    def __init__(self, p, i, d, imax, d_hz=0.0, e_hz=0.0):
        self.set_gains(p, i, d, imax)
        self.d_hz, self.e_hz = float(d_hz), float(e_hz)
        self.integrator = 0.0
        self._err = None
        self._deriv = 0.0

    def set_gains(self, p, i, d, imax) -> None:
        """New gains (a PARAM_SET) keep the integrator, as AP_Param changes do."""
        self.kp, self.ki, self.kd, self.imax = float(p), float(i), float(d), float(imax)

    def reset(self, integrator: float = 0.0) -> None:
        self.integrator = max(-self.imax, min(self.imax, integrator))
        self._err = None
        self._deriv = 0.0

    def update(self, target: float, measured: float, dt: float, limit: bool = False) -> float:
        err = target - measured
        if self.e_hz > 0.0 and self._err is not None:
            err = self._err + lowpass_alpha(self.e_hz, dt) * (err - self._err)
        if self._err is not None and dt > 0.0 and self.kd != 0.0:
            raw = (err - self._err) / dt
            self._deriv += lowpass_alpha(self.d_hz, dt) * (raw - self._deriv)
        self._err = err
        if self.ki != 0.0 and dt > 0.0:
            step = err * self.ki * dt
            # AC_PID::update_i: with limit set, the integrator may only shrink
            if not limit or (self.integrator > 0.0) != (step > 0.0):
                self.integrator = max(-self.imax, min(self.imax, self.integrator + step))
        return self.kp * err + self.integrator + self.kd * self._deriv


class PosControl:
    """AC_PosControl: NE and U controllers. Targets are NED metres; `accel_target` (NED m/s^2,
    horizontal) and `throttle` are the outputs. Gains and limits from the PSC_*/WPNAV_* values
    the profile passes (`configure`)."""

    def __init__(self):
        self.pos_target = [0.0, 0.0, 0.0]  # NED
        self.vel_desired = [0.0, 0.0, 0.0]  # NED feed-forward
        self.accel_target = [0.0, 0.0, 0.0]
        self.vel_target = [0.0, 0.0, 0.0]
        self.throttle = 0.0
        self.last_xy = -math.inf  # time of the last update (is_active_NE / is_active_U)
        self.last_z = -math.inf
        self.configure({})

    def configure(self, g: dict) -> None:
        get = g.get
        self.pos_xy_p = get("PSC_POSXY_P", 1.0)
        self.pos_z_p = get("PSC_POSZ_P", 1.0)
        vel_xy = (get("PSC_VELXY_P", 2.0), get("PSC_VELXY_I", 1.0), get("PSC_VELXY_D", 0.5), get("PSC_VELXY_IMAX", 1000.0) / 100.0)
        accel_z = (get("PSC_ACCZ_P", 0.5), get("PSC_ACCZ_I", 1.0), get("PSC_ACCZ_D", 0.0), get("PSC_ACCZ_IMAX", 800.0))
        if not hasattr(self, "accel_z"):
            self.vel_xy = [PID(*vel_xy, d_hz=5.0) for _ in range(2)]
            self.accel_z = PID(*accel_z, d_hz=20.0)
        for pid in self.vel_xy:
            pid.set_gains(*vel_xy)
        self.accel_z.set_gains(*accel_z)
        self.vel_z_p = get("PSC_VELZ_P", 5.0)
        self.speed_xy = get("WPNAV_SPEED", 1000.0) / 100.0
        self.speed_up = get("WPNAV_SPEED_UP", 250.0) / 100.0
        self.speed_dn = get("WPNAV_SPEED_DN", 150.0) / 100.0
        self.accel_xy_max = get("WPNAV_ACCEL", 250.0) / 100.0
        self.accel_z_max = get("WPNAV_ACCEL_Z", 100.0) / 100.0
        self.lean_max = math.radians(get("ANGLE_MAX", 3000.0) / 100.0)

    def is_active_xy(self, now: float) -> bool:
        return now - self.last_xy <= 0.2  # POSCONTROL_ACTIVE_TIMEOUT_MS 200

    def is_active_z(self, now: float) -> bool:
        return now - self.last_z <= 0.2

    # -- initialisation (AC_PosControl::init_xy_controller / init_z_controller)
    def init_xy(self, pos, vel, lean_accel=(0.0, 0.0)) -> None:
        """Targets on the present state; the velocity integrators from the attitude target's lean
        (lean_angles_to_accel_xy): for the 6-DoF frame the attitude target is level, so zero."""
        self.pos_target[0], self.pos_target[1] = float(pos[0]), float(pos[1])
        self.vel_desired[0], self.vel_desired[1] = float(vel[0]), float(vel[1])
        for k in range(2):
            self.vel_xy[k].reset(lean_accel[k])
            self.accel_target[k] = lean_accel[k]

    def init_z(self, pos_z, vel_z, throttle_in: float, hover: float) -> None:
        """Target on the present altitude; the acceleration integrator from the throttle the
        attitude controller was last given (init_z_controller: (throttle_in - hover) * 1000)."""
        self.pos_target[2] = float(pos_z)
        self.vel_desired[2] = float(vel_z)
        self.accel_z.reset((throttle_in - hover) * 1000.0)

    def stopping_point_xy(self, pos, vel) -> tuple:
        """get_stopping_point_xy: where a deceleration at the NE acceleration limit ends."""
        out = []
        kp, a = self.pos_xy_p, self.accel_xy_max
        speed = math.hypot(vel[0], vel[1])
        for k in range(2):
            if speed < 1e-6:
                out.append(float(pos[k]))
                continue
            linear_v = a / kp
            if speed <= linear_v:
                dist = speed / kp
            else:
                dist = a / (2.0 * kp * kp) + speed * speed / (2.0 * a)
            out.append(float(pos[k]) + vel[k] / speed * dist)
        return tuple(out)

    # -- the controllers
    def update_xy(self, now: float, pos, vel, dt: float) -> None:
        """Position P (sqrt controller) -> velocity PID -> NE acceleration target, limited to
        the lean angle's acceleration (AC_PosControl::update_xy_controller)."""
        self.last_xy = now
        ex, ey = self.pos_target[0] - pos[0], self.pos_target[1] - pos[1]
        dist = math.hypot(ex, ey)
        vx, vy = self.vel_desired[0], self.vel_desired[1]
        if dist > 1e-9:
            s = sqrt_controller(dist, self.pos_xy_p, self.accel_xy_max, dt) / dist
            vx, vy = vx + ex * s, vy + ey * s
        speed = math.hypot(vx, vy)
        if speed > self.speed_xy:
            vx, vy = vx * self.speed_xy / speed, vy * self.speed_xy / speed
        self.vel_target[0], self.vel_target[1] = vx, vy
        limit = abs(self.accel_target[0]) + abs(self.accel_target[1]) >= GRAVITY_MSS * math.tan(self.lean_max) * 0.999
        ax = self.vel_xy[0].update(vx, vel[0], dt, limit)
        ay = self.vel_xy[1].update(vy, vel[1], dt, limit)
        amax = GRAVITY_MSS * math.tan(self.lean_max)
        a = math.hypot(ax, ay)
        if a > amax:
            ax, ay = ax * amax / a, ay * amax / a
        self.accel_target[0], self.accel_target[1] = ax, ay

    def update_z(self, now: float, pos_z: float, vel_z: float, accel_up: float, hover: float, dt: float, limit: bool) -> float:
        """Altitude P (sqrt controller) -> climb rate (speed limits) -> vel P -> acceleration PID
        * 0.001 + hover (AC_PosControl::update_z_controller); NED in, throttle out."""
        self.last_z = now
        up_err = -(self.pos_target[2] - pos_z)  # NEU
        climb = sqrt_controller(up_err, self.pos_z_p, self.accel_z_max, dt)
        climb = max(-self.speed_dn, min(self.speed_up, climb)) - self.vel_desired[2]
        self.vel_target[2] = -climb
        accel_up_target = self.vel_z_p * (climb - (-vel_z))  # m/s^2, up
        self.accel_target[2] = -accel_up_target
        pid = self.accel_z
        pid.imax = max(pid.imax, hover * 1000.0)  # "ensure imax is always large enough to overpower hover throttle"
        out = pid.update(accel_up_target * 100.0, accel_up * 100.0, dt, limit) * 0.001 + hover
        self.throttle = out
        return out


def euler312_of_thrust_vector(tv, heading: float) -> tuple:
    """attitude_from_thrust_vector(thrust_vector, heading).to_vector312() -> (roll, pitch): the
    rotation taking up (0, 0, -1) onto the thrust vector, after the heading (AC_AttitudeControl.cpp)."""
    n = math.sqrt(tv[0] * tv[0] + tv[1] * tv[1] + tv[2] * tv[2])
    if n < 1e-12:
        return 0.0, 0.0
    x, y, z = tv[0] / n, tv[1] / n, tv[2] / n
    # up % tv = (0,0,-1) x (x,y,z) = (y, -x, 0)
    cx, cy = y, -x
    s = math.hypot(cx, cy)
    angle = math.acos(max(-1.0, min(1.0, -z)))
    if s < 1e-12:
        qt = (1.0, 0.0, 0.0, 0.0)
    else:
        h = 0.5 * angle
        k = math.sin(h) / s
        qt = (math.cos(h), cx * k, cy * k, 0.0)
    hy = 0.5 * heading
    qy = (math.cos(hy), 0.0, 0.0, math.sin(hy))
    w1, x1, y1, z1 = qt
    w2, _, _, z2 = qy
    w = w1 * w2 - z1 * z2
    qx = x1 * w2 + y1 * z2
    qyy = y1 * w2 - x1 * z2
    qz = w1 * z2 + z1 * w2
    # third row of the DCM: c.x = 2(xz - wy), c.y = 2(yz + wx), c.z = 1 - 2(x^2 + y^2)
    cxr = 2.0 * (qx * qz - w * qyy)
    cyr = 2.0 * (qyy * qz + w * qx)
    czr = 1.0 - 2.0 * (qx * qx + qyy * qyy)
    return math.asin(max(-1.0, min(1.0, cyr))), math.atan2(-cxr, czr)


def euler321(R) -> tuple:
    """(roll, pitch, yaw) of a body->NED rotation (AP's ahrs roll/pitch/yaw)."""
    return (math.atan2(R[2][1], R[2][2]), math.asin(max(-1.0, min(1.0, -R[2][0]))), math.atan2(R[1][0], R[0][0]))


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class AttitudeControl6DoF:
    """AC_AttitudeControl_Multi_6DoF over AC_AttitudeControl_Multi, without input shaping.

    `thrust_vector(tv, heading)` is input_thrust_vector_heading: the thrust vector's 312 angles
    become forward = -sin(pitch) and lateral = sin(roll) (forward_enable / lateral_enable, true by
    default) and the attitude target is the roll/pitch offset (0) with the heading;
    `level(heading)` is the same with no horizontal thrust (rate inputs zero forward/lateral).
    `rate_run(R, omega, dt, limits)` runs the angle P (ATC_ANG_*_P, body-frame error of the
    target attitude) and the rate PIDs (ATC_RAT_*), returning roll, pitch, yaw in -1..1, and gives
    the mixer the measured roll/pitch as offsets (rate_controller_run: "always point directly up")."""

    def __init__(self):
        self.forward = 0.0
        self.lateral = 0.0
        self.target = (0.0, 0.0, 0.0)  # roll, pitch, yaw (rad)
        self.throttle_in = 0.0  # what set_throttle_out was last given (init_z_controller reads it)
        self.configure({})

    def configure(self, g: dict) -> None:
        get = g.get
        self.ang_p = (get("ATC_ANG_RLL_P", 4.5), get("ATC_ANG_PIT_P", 4.5), get("ATC_ANG_YAW_P", 4.5))
        gains = [
            tuple(get(f"ATC_RAT_{ax}_{k}", d) for k, d in zip(("P", "I", "D", "IMAX"), defaults))
            for ax, defaults in (("RLL", (0.135, 0.135, 0.0036, 0.5)), ("PIT", (0.135, 0.135, 0.0036, 0.5)), ("YAW", (0.18, 0.018, 0.0, 0.5)))
        ]
        if not hasattr(self, "rate"):  # FLTD 20 Hz roll/pitch, yaw error 2.5 Hz (AC_ATC_MULTI_RATE_*_FILT_HZ)
            self.rate = (PID(*gains[0], d_hz=20.0), PID(*gains[1], d_hz=20.0), PID(*gains[2], e_hz=2.5))
        for pid, g_ in zip(self.rate, gains):
            pid.set_gains(*g_)

    def reset_rate_integrators(self) -> None:
        for pid in self.rate:
            pid.reset()

    def thrust_vector(self, tv, heading: float) -> None:
        roll, pitch = euler312_of_thrust_vector(tv, heading)
        self.forward = -math.sin(pitch)
        self.lateral = math.sin(roll)
        self.target = (0.0, 0.0, heading)  # roll/pitch offsets 0 (set_offset_roll_pitch, Lua only)

    def level(self, heading: float) -> None:
        self.forward = self.lateral = 0.0
        self.target = (0.0, 0.0, heading)

    def set_throttle_out(self, throttle: float, R) -> float:
        """set_throttle_out with angle boost (get_throttle_boosted, simplified to the measured tilt)."""
        self.throttle_in = throttle
        cos_tilt = R[2][2]
        inverted = max(0.0, min(1.0, 10.0 * cos_tilt))
        return throttle * inverted / max(0.1, min(1.0, cos_tilt))

    def rate_run(self, R, omega, dt: float, limit_rpy: bool) -> tuple:
        roll, pitch, yaw = euler321(R)
        tr, tp, ty = self.target
        # body-frame attitude error of the target (small-angle: the euler errors through the
        # body rates' kinematics, exact at level attitude, which the 6-DoF frame holds)
        er, ep, ey = wrap_pi(tr - roll), wrap_pi(tp - pitch), wrap_pi(ty - yaw)
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        rate_t = (
            self.ang_p[0] * er - sp * self.ang_p[2] * ey,
            cr * self.ang_p[1] * ep + sr * cp * self.ang_p[2] * ey,
            -sr * self.ang_p[1] * ep + cr * cp * self.ang_p[2] * ey,
        )
        out = tuple(
            max(-1.0, min(1.0, self.rate[k].update(rate_t[k], float(omega[k]), dt, limit_rpy))) for k in range(3)
        )
        return out, roll, pitch
