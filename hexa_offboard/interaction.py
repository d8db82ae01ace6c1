"""Aerial interaction (docs/interaction.md): the external wrench observer and the force layer
that rides on the SE(3) controller. Pure: every call carries its time; no I/O, no clock.

Observer (momentum-based, first order; De Luca & Mattone 2003, Ruggiero et al. 2014 for VToL).
The rigid body's momentum, with twist T = [omega; v] and I = diag(J, m 1):
    h = J omega (body),   P = m R v (world)       (I T, the linear part carried to the world
                                                   frame, where gravity is constant and the
                                                   Coriolis term m v x omega of eq. 15 vanishes)
    dh/dt = J omega x omega + tau_u + tau_e       (eq. 15, rotational part)
    dP/dt = m g + R f_u + R f_e                   (eq. 15, translational part, world frame)
with [tau_u; f_u] = M lambda the rotors' wrench and [tau_e; f_e] the external one. The residual
    r(t) = K ( I T(t) - I T(0) - int_0^t (model terms + applied wrench + r) ds )
obeys dr/dt = K (W_e - r): each component is the external wrench through a first-order low pass
of bandwidth K (rad/s), from velocities only (no differentiated acceleration: white velocity
noise sigma reaches the force estimate as K m sigma, not as m sigma / dt). The applied wrench is the commanded
rotor thrusts (the service passes those its wire commands give through the motor map, dead band
included) through a first-order motor lag (time constant tau_m; the simulator lags the rotor
speed, whose square is the thrust: close to it for small changes), integrated exactly over each
interval between samples.

Force layer (`ContactController`), on a known surface (point, unit normal n out of it) with the
tool tip r_t (body FRD):
    free        the mission's reference as it is
    approach    the reference's tool tip moves along -n at approach speed until contact is
                detected (the estimated force along n above detect_n for detect_s)
    contact     explicit force: a feed-forward force -F_d n (world) added to the controller's
                wrench, F_d ramping to the commanded force; an admittance on the reference
                along n, D_a dDelta/dt = F_hat_n - F_d, removes the residual (the controller's
                kp2 spring turns Delta into force); the estimated external torque is cancelled
                (the tip's moment arm would otherwise tilt the vehicle by F r / kp1);
                the feed-forward force and torque are clipped to force_limit_n / torque_limit_nm
    release     after hold_s (or when the mission's contact phase ends) F_d ramps to 0, then
                the reference returns to the stand-off pose, where the approach began
    lost        the estimated normal force stayed below lost_n for lost_s in contact (the
                surface went away): the feed-forward is dropped at once and the reference goes
                back, by a minimum-jerk transition, to the stand-off pose (the last free-flight
                pose); then a hover there, with no new approach
An interrupted mission (a landing, a failsafe descent) lets go at once: `abort`, no ramp.
"""

from __future__ import annotations

import math
from operator import mul

import numpy as np

from hexa_offboard.trajectory import min_jerk

FREE, APPROACH, CONTACT, RELEASE, LOST = 0, 1, 2, 3, 4
STATE_NAMES = ("free", "approach", "contact", "release", "lost")


class WrenchObserverNumpy:
    """The observer in numpy, one line per formula: the test oracle of `WrenchObserver` (the same
    arithmetic unrolled into Python floats, about 6 times faster at this size).

    `update(t, x)` -> the estimated external wrench [tau; f] in body FRD; `command(thrusts)`
    after each control step.

    x: the flat state (R row-major 9, p 3, omega 3, v 3; body twist) sampled at time t (the
    flight controller's clock: the interval between samples is what the physics integrated).
    `command(thrusts)`: the rotor thrusts (N) commanded this tick, applied until the next sample.
    The first sample only initialises (the estimate starts at zero); a sample no newer than the
    last is skipped, a non-finite one refused and counted.
    """

    def __init__(self, mass, inertia, gravity, effectiveness, bandwidth: float, motor_time_constant: float = 0.0):
        if not (math.isfinite(bandwidth) and bandwidth > 0.0):
            raise ValueError(f"observer bandwidth must be > 0 rad/s, got {bandwidth}")
        self.m = float(mass)
        self.J = np.array(inertia, dtype=float).reshape(3, 3)
        self.g = np.array(gravity, dtype=float)
        self.M = np.array(effectiveness, dtype=float)
        self.K = float(bandwidth)
        self.tau_m = float(motor_time_constant)
        self.reset()

    def reset(self) -> None:
        self._t = None
        self._h = self._P = None
        self._lam = None  # modelled actual thrusts (after the lag), N
        self._cmd = np.zeros(self.M.shape[1])  # the command in force (motors idle before the first)
        self._int = np.zeros(6)
        self.r_body = np.zeros(6)  # [tau_e; f_e] body
        self.force_world = np.zeros(3)
        self.rejected = 0  # samples refused (non-finite, time not increasing)

    def command(self, thrusts) -> None:
        cmd = np.asarray(thrusts, dtype=float)
        if cmd.shape == (self.M.shape[1],) and np.all(np.isfinite(cmd)):
            self._cmd = cmd.copy()
        else:
            self.rejected += 1

    def update(self, t: float, x) -> np.ndarray:
        a = np.asarray(x, dtype=float)
        if not (np.all(np.isfinite(a)) and math.isfinite(t)):
            self.rejected += 1
            return self.r_body
        R = a[:9].reshape(3, 3)
        omega, v = a[12:15], a[15:18]
        h = self.J @ omega
        P = self.m * (R @ v)
        if self._t is None:
            self._t, self._h0, self._P0 = t, h, P
            self._lam = self._cmd.copy()
            self._R, self._omega = R, omega
            return self.r_body
        dt = t - self._t
        if not dt > 0.0:
            return self.r_body  # the same sample again (no new telemetry this tick)
        # The applied thrusts over [t_prev, t]: the lag toward the previous command, integrated exactly.
        if self.tau_m > 0.0:
            e = math.exp(-dt / self.tau_m)
            lam_int = self._cmd * dt + (self._lam - self._cmd) * self.tau_m * (1.0 - e)
            self._lam = self._cmd + (self._lam - self._cmd) * e
        else:
            lam_int = self._cmd * dt
            self._lam = self._cmd.copy()
        W_int = self.M @ lam_int  # body wrench impulse, N m s / N s
        # Model terms by the trapezoid over the interval (R and omega at both ends).
        R_mid = 0.5 * (self._R + R)
        gyro = 0.5 * (np.cross(self.J @ self._omega, self._omega) + np.cross(h, omega))
        self._int[:3] += (gyro + self.r_body[:3]) * dt + W_int[:3]
        self._int[3:] += (self.m * self.g + self.force_world) * dt + R_mid @ W_int[3:]
        tau_e = self.K * (h - self._h0 - self._int[:3])
        F_e = self.K * (P - self._P0 - self._int[3:])
        self.force_world = F_e
        self.r_body = np.concatenate([tau_e, R.T @ F_e])
        self._t, self._R, self._omega = t, R, omega
        return self.r_body


class WrenchObserver:
    """The observer the service runs (see WrenchObserverNumpy for the contract and the formulas):
    scalar Python, since a small numpy call costs about a microsecond and this runs every tick.
    `r_body` is a 6-tuple [tau_e (body); f_e (body)], `force_world` a 3-tuple (world)."""

    def __init__(self, mass, inertia, gravity, effectiveness, bandwidth: float, motor_time_constant: float = 0.0):
        if not (math.isfinite(bandwidth) and bandwidth > 0.0):
            raise ValueError(f"observer bandwidth must be > 0 rad/s, got {bandwidth}")
        self.m = float(mass)
        self._J = tuple(np.array(inertia, dtype=float).reshape(9).tolist())
        self._mg = tuple((self.m * np.array(gravity, dtype=float)).tolist())
        M = np.array(effectiveness, dtype=float)
        self.n_rotors = M.shape[1]
        self._M = tuple(tuple(row) for row in M.tolist())
        self.K = float(bandwidth)
        self.tau_m = float(motor_time_constant)
        self.reset()

    def reset(self) -> None:
        self._t = None
        self._cmd = [0.0] * self.n_rotors  # the command in force (motors idle before the first)
        self._lam = None
        self._int = [0.0] * 6
        self.r_body = (0.0,) * 6
        self.force_world = (0.0, 0.0, 0.0)
        self.rejected = 0

    def command(self, thrusts) -> None:
        cmd = [float(c) for c in thrusts]
        if len(cmd) == self.n_rotors and math.isfinite(sum(cmd)):  # see update()
            self._cmd = cmd
        else:
            self.rejected += 1

    def update(self, t: float, x):
        # a NaN or Inf anywhere makes the sum non-finite (finite values overflow it only past
        # 1e308: refused too), at a tenth of the cost of a check per element every tick
        if not (math.isfinite(t) and math.isfinite(sum(x))):
            self.rejected += 1
            return self.r_body
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = x[:9]
        wx, wy, wz, vx, vy, vz = x[12:18]
        J00, J01, J02, J10, J11, J12, J20, J21, J22 = self._J
        hx = J00 * wx + J01 * wy + J02 * wz
        hy = J10 * wx + J11 * wy + J12 * wz
        hz = J20 * wx + J21 * wy + J22 * wz
        m = self.m
        Px = m * (r00 * vx + r01 * vy + r02 * vz)
        Py = m * (r10 * vx + r11 * vy + r12 * vz)
        Pz = m * (r20 * vx + r21 * vy + r22 * vz)
        # J omega x omega = h x omega
        gx, gy, gz = hy * wz - hz * wy, hz * wx - hx * wz, hx * wy - hy * wx
        if self._t is None:
            self._t, self._p0 = t, (hx, hy, hz, Px, Py, Pz)
            self._lam = list(self._cmd)
            self._prev = (r00, r01, r02, r10, r11, r12, r20, r21, r22, gx, gy, gz)
            return self.r_body
        dt = t - self._t
        if not dt > 0.0:
            return self.r_body
        cmd, lam = self._cmd, self._lam
        if self.tau_m > 0.0:
            e = math.exp(-dt / self.tau_m)
            c = self.tau_m * (1.0 - e)
            lam_int = [ci * dt + (li - ci) * c for ci, li in zip(cmd, lam)]
            self._lam = [ci + (li - ci) * e for ci, li in zip(cmd, lam)]
        else:
            lam_int = [ci * dt for ci in cmd]
            self._lam = list(cmd)
        W = [sum(map(mul, row, lam_int)) for row in self._M]  # the same products and order as a generator, 2x faster
        q00, q01, q02, q10, q11, q12, q20, q21, q22, pgx, pgy, pgz = self._prev
        # R_mid f (trapezoid of R over the interval) and the mean gyroscopic term
        fx, fy, fz = W[3], W[4], W[5]
        Fx = 0.5 * ((q00 + r00) * fx + (q01 + r01) * fy + (q02 + r02) * fz)
        Fy = 0.5 * ((q10 + r10) * fx + (q11 + r11) * fy + (q12 + r12) * fz)
        Fz = 0.5 * ((q20 + r20) * fx + (q21 + r21) * fy + (q22 + r22) * fz)
        I = self._int
        rb, fw, mg = self.r_body, self.force_world, self._mg
        I[0] += (0.5 * (pgx + gx) + rb[0]) * dt + W[0]
        I[1] += (0.5 * (pgy + gy) + rb[1]) * dt + W[1]
        I[2] += (0.5 * (pgz + gz) + rb[2]) * dt + W[2]
        I[3] += (mg[0] + fw[0]) * dt + Fx
        I[4] += (mg[1] + fw[1]) * dt + Fy
        I[5] += (mg[2] + fw[2]) * dt + Fz
        K = self.K
        p0 = self._p0
        tx, ty, tz = K * (hx - p0[0] - I[0]), K * (hy - p0[1] - I[1]), K * (hz - p0[2] - I[2])
        ex, ey, ez = K * (Px - p0[3] - I[3]), K * (Py - p0[4] - I[4]), K * (Pz - p0[5] - I[5])
        self.force_world = (ex, ey, ez)
        self.r_body = (tx, ty, tz,
                       r00 * ex + r10 * ey + r20 * ez, r01 * ex + r11 * ey + r21 * ez, r02 * ex + r12 * ey + r22 * ez)  # fmt: skip
        self._t = t
        self._prev = (r00, r01, r02, r10, r11, r12, r20, r21, r22, gx, gy, gz)
        return self.r_body


class ContactController:
    """Per tick: `shape(t, dt, x, r, F_hat_world, tau_hat_body)` -> (r', extra body wrench or None).
    `gains`: config.InteractionConfig (control.interaction).

    The reference moves only along the surface normal, by `offset` (m, along +n): the mission
    holds the stand-off pose (the last free-flight pose) during its contact phase, so offset 0
    is that pose, and every retreat is offset -> 0 by a minimum-jerk transition.
    """

    def __init__(self, gains, normal, force_n: float, hold_s: float):
        self.g = gains
        self.hold_s = float(hold_s)
        n = np.array(normal, dtype=float)
        self.n = n / np.linalg.norm(n)
        self.force_cmd = min(float(force_n), gains.force_limit_n)
        self.state = FREE
        self.since = 0.0
        self.offset = 0.0  # m along n
        self.offset_rate = 0.0  # m/s along n (the reference's feed-forward velocity)
        self.offset_acc = 0.0
        self.force_ref = 0.0  # F_d now, N
        self.f_normal = 0.0  # estimated contact force along n (N; > 0 pushes the vehicle out)
        self.contact_time = 0.0  # s in CONTACT
        self.contacts = self.losses = self.no_contact = 0
        self.engaged = False
        self._above_since = self._below_since = None
        self._release_from = 0.0
        self._retreat = None  # (t0, offset at start) of a retreat to offset 0

    def begin(self, t: float) -> None:
        """The mission's contact phase begins: approach from the stand-off pose."""
        self.engaged = True
        if self.state == FREE:
            self._go(t, APPROACH)

    def end(self, t: float) -> None:
        """The mission's contact phase ends: ramp the force down, then retreat."""
        self.engaged = False
        if self.state == CONTACT:
            self._release_from = self.force_ref
            self._go(t, RELEASE)
        elif self.state == APPROACH:
            self._start_retreat(t, RELEASE)

    def abort(self, t: float) -> None:
        """The mission is interrupted (a landing, a failsafe descent): no ramp, the force goes at
        once and the reference retreats to the stand-off pose, within the mission's stop time."""
        self.engaged = False
        if self.state in (APPROACH, CONTACT) or (self.state == RELEASE and self._retreat is None):
            self._start_retreat(t, RELEASE)

    def _go(self, t, state):
        self.state, self.since = state, t

    def _start_retreat(self, t, state):
        self._go(t, state)
        self.force_ref = 0.0
        self._retreat = (t, self.offset)

    def shape(self, t: float, dt: float, x, r, F_hat_world, tau_hat_body):
        g, n = self.g, self.n
        self.f_normal = fn = float(F_hat_world[0] * n[0] + F_hat_world[1] * n[1] + F_hat_world[2] * n[2])
        st = self.state
        self.offset_rate = self.offset_acc = 0.0
        if st == APPROACH:
            if fn > g.detect_n:
                self._above_since = t if self._above_since is None else self._above_since
            else:
                self._above_since = None
            if self._above_since is not None and t - self._above_since >= g.detect_s:
                self._go(t, CONTACT)
                self.contacts += 1
                self._below_since = None
            elif self.offset < -g.max_travel_m:  # nothing there: give up and go back
                self.no_contact += 1
                self._start_retreat(t, RELEASE)
            else:
                self.offset -= g.approach_speed_m_s * dt
                self.offset_rate = -g.approach_speed_m_s
        elif st == CONTACT:
            self.contact_time += dt
            # from the detection level (what the tip already pushes with) up to the command, so the
            # admittance does not read the impact as too much force and pull the tool off
            f0 = min(g.detect_n, self.force_cmd)
            self.force_ref = f0 + (self.force_cmd - f0) * min_jerk((t - self.since) / g.force_ramp_s)[0]
            if fn < g.lost_n and t - self.since > g.force_ramp_s:
                self._below_since = t if self._below_since is None else self._below_since
            else:
                self._below_since = None
            if self._below_since is not None and t - self._below_since >= g.lost_s:
                self.losses += 1
                self._start_retreat(t, LOST)  # the feed-forward force goes at once
            elif t - self.since >= g.force_ramp_s + self.hold_s:
                self._release_from = self.force_ref  # held long enough: release
                self._go(t, RELEASE)
            else:
                # admittance along n: a force above the reference moves the reference out
                self.offset_rate = self._admittance(fn)
                self.offset += dt * self.offset_rate
        elif st == RELEASE and self._retreat is None:
            u = (t - self.since) / g.force_ramp_s
            self.force_ref = self._release_from * (1.0 - min_jerk(u)[0])
            self.offset_rate = self._admittance(fn)
            self.offset += dt * self.offset_rate
            if u >= 1.0:
                self._start_retreat(t, RELEASE)
        if self._retreat is not None:
            t0, o0 = self._retreat
            T = g.retreat_s
            s, ds, dds = min_jerk((t - t0) / T)
            self.offset = o0 * (1.0 - s)
            self.offset_rate, self.offset_acc = -o0 * ds / T, -o0 * dds / (T * T)
            if t - t0 >= T:  # (not s >= 1: the quintic rounds to 1 a little before its end)
                self._retreat, self.offset, self.offset_rate, self.offset_acc = None, 0.0, 0.0, 0.0
                if self.state == RELEASE:
                    self._go(t, FREE)  # LOST stays LOST: hover at the stand-off pose, no new approach
        return self._reference(r), self._wrench(x, tau_hat_body)

    def _admittance(self, fn: float) -> float:
        """The reference's speed along n, (F_est - F_ref) / D_a, limited to the approach speed (a
        surface that gives way must not drag the reference along faster than it came)."""
        v = (fn - self.force_ref) / self.g.admittance_damping_n_s_m
        lim = self.g.approach_speed_m_s
        return max(-lim, min(lim, v))

    def _reference(self, r):
        o = self.offset
        if o == 0.0 and self.offset_rate == 0.0 and self.offset_acc == 0.0:
            return r
        n = self.n
        out = list(r)
        out[9] += o * n[0]
        out[10] += o * n[1]
        out[11] += o * n[2]
        # v_D = R_D^T d(xi_D)/dt: the offset's rate and acceleration along n, in the desired frame
        # (the mission's contact phase is a hover: omega_D = 0, so dv_D = R_D^T d2(xi_D)/dt2)
        for k in range(3):
            rn = r[k] * n[0] + r[3 + k] * n[1] + r[6 + k] * n[2]  # (R_D^T n)_k
            out[15 + k] += self.offset_rate * rn
            out[21 + k] += self.offset_acc * rn
        return out

    def _wrench(self, x, tau_hat):
        """-F_d n (world) as a body force, and the estimated external torque cancelled, clipped."""
        if self.state not in (CONTACT, RELEASE) or self._retreat is not None:
            return None
        n, F = self.n, -self.force_ref
        f = [F * (x[k] * n[0] + x[3 + k] * n[1] + x[6 + k] * n[2]) for k in range(3)]  # R^T (-F_d n)
        tau = [-float(c) for c in tau_hat]
        tn = math.sqrt(sum(c * c for c in tau))
        lim = self.g.torque_limit_nm
        if tn > lim:
            tau = [c * lim / tn for c in tau]
        return (*tau, *f)


class ContactStats:
    """What the summary says of a contact mission, from the force layer's own numbers (the
    estimate: the truth is the simulator's, compared in tests and in `demo --mission contact`)."""

    def __init__(self):
        self.begun = False
        self.n = 0
        self.sq = 0.0  # sum of (F_est - F_ref)^2 over the hold (after the ramp)
        self.peak = 0.0
        self.att_sq = 0.0
        self.att_max = 0.0
        self.n_contact = 0

    def add(self, cc: ContactController, att_err_deg: float) -> None:
        if cc.state != CONTACT:
            return
        self.n_contact += 1
        self.att_sq += att_err_deg * att_err_deg
        self.att_max = max(self.att_max, att_err_deg)
        self.peak = max(self.peak, cc.f_normal)
        if cc.force_ref >= cc.force_cmd - 1e-9:  # the ramp is over: the hold
            e = cc.f_normal - cc.force_ref
            self.n += 1
            self.sq += e * e

    def summary(self, cc) -> dict:
        if cc is None:
            return {"contact_mission": False}
        return {
            "contact_mission": True,
            "state": STATE_NAMES[cc.state],
            "contacts": cc.contacts,
            "losses": cc.losses,
            "no_contact": cc.no_contact,
            "contact_time_s": cc.contact_time,
            "force_cmd_n": cc.force_cmd,
            "force_rms_error_est_n": math.sqrt(self.sq / self.n) if self.n else math.nan,
            "force_peak_est_n": self.peak,
            "attitude_rms_in_contact_deg": math.sqrt(self.att_sq / self.n_contact) if self.n_contact else math.nan,
            "attitude_max_in_contact_deg": self.att_max,
        }
