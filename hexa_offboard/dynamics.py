"""Rigid body on SE(3): the Euler-Poincare equations (paper eq. 14-15) and a Lie-group integrator.

    H' = H T~                                   (14)
    I T' = ad_T^T (I T) + W_g + W               (15)
    W_g = [0; m R^T g_world]                    (21, with gravity a vector: z-up [0,0,-9.81], NED [0,0,9.81])

Twist T = [omega; v] and wrench W = [tau; f] are in body coordinates; v = R^T d(xi)/dt (eq. 17).
Written out, (15) is J omega' = J omega x omega + tau and m v' = m v x omega + m R^T g + f.

The integrator is RKMK4 (Runge-Kutta-Munthe-Kaas, classical RK4 tableau, in its form with the
fewest commutators) on the group SO(3) x R^3: the attitude advances as R exp(Theta), so R stays a
rotation to rounding; position and the world-frame velocity R v live in a vector space, where
RKMK is plain RK4. It has the order of RKMK4 on SE(3) (4, tests/test_dynamics.py), costs less,
and is exact for free fall. Body wrenches are held constant over a step (zero-order hold).

The hot path works on flat tuples of Python floats (`RigidBody.step_flat`): state
x = (R row-major 9, p 3, omega 3, v 3), wrench w = (tau 3, f 3). Small numpy arrays cost about a
microsecond per operation here, scalar floats about 20 ns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Below this |Theta|^2 (|Theta| < 0.01 rad, i.e. |omega| dt < 0.01) the exponential's coefficients
# use their Taylor series to th^4; the first omitted term, th^6/7!, is below 2e-16 (rounding).
# It saves a sqrt, a sin, a cos and two divisions in each of the four stages.
_SERIES_TH2 = 1e-4


def _exp_coeffs(th2: float) -> tuple[float, float]:
    """(sin th / th, (1 - cos th) / th^2) for th^2 = |Theta|^2 >= _SERIES_TH2."""
    if not th2 < math.inf:  # inf or NaN: the state has blown up (math.sin would say "domain error")
        raise FloatingPointError(f"non-finite attitude increment |omega dt|^2 = {th2}")
    th = math.sqrt(th2)
    return math.sin(th) / th, (1.0 - math.cos(th)) / th2


@dataclass(frozen=True, slots=True)
class RigidBodyState:
    R: np.ndarray  # 3x3, body -> world
    p: np.ndarray  # (3,) position of the body origin (centre of mass) in the world frame, m
    omega: np.ndarray  # (3,) body angular velocity, rad/s
    v: np.ndarray  # (3,) body linear velocity R^T d(p)/dt, m/s

    def pose(self) -> np.ndarray:
        H = np.eye(4)
        H[:3, :3] = self.R
        H[:3, 3] = self.p
        return H

    def twist(self) -> np.ndarray:
        return np.concatenate([self.omega, self.v])

    def velocity_world(self) -> np.ndarray:
        return self.R @ self.v

    def flat(self) -> tuple:
        """(R row-major 9, p 3, omega 3, v 3) as Python floats, for the fast paths."""
        try:
            return (*self.R.ravel().tolist(), *self.p.tolist(), *self.omega.tolist(), *self.v.tolist())
        except AttributeError:  # built from lists rather than arrays
            return tuple(np.concatenate([np.ravel(self.R), self.p, self.omega, self.v]).astype(float).tolist())

    @classmethod
    def from_flat(cls, x) -> "RigidBodyState":
        a = np.array(x, dtype=float)
        return cls(a[:9].reshape(3, 3), a[9:12], a[12:15], a[15:18])

    @classmethod
    def at_rest(cls, R=None, p=None) -> "RigidBodyState":
        R = np.eye(3) if R is None else np.array(R, dtype=float)
        p = np.zeros(3) if p is None else np.array(p, dtype=float)
        return cls(R, p, np.zeros(3), np.zeros(3))


def check_inertia(mass, inertia) -> tuple[float, np.ndarray]:
    """Validate mass > 0 and a symmetric positive-definite 3x3 inertia; return them as floats."""
    mass = float(mass)
    J = np.array(inertia, dtype=float)
    if J.shape == (3,):
        J = np.diag(J)
    if not (math.isfinite(mass) and mass > 0.0):
        raise ValueError(f"mass must be a positive number, got {mass}")
    if J.shape != (3, 3) or not np.all(np.isfinite(J)):
        raise ValueError(f"inertia must be a finite 3x3 matrix, got shape {J.shape}")
    if not np.allclose(J, J.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(J).max()))):
        raise ValueError("inertia must be symmetric")
    if np.linalg.eigvalsh(J).min() <= 0.0:
        raise ValueError("inertia must be positive definite")
    return mass, 0.5 * (J + J.T)


class RigidBody:
    """A floating rigid body with body-frame inertia and a constant world gravity vector."""

    def __init__(self, mass, inertia, gravity):
        self.mass, self.inertia = check_inertia(mass, inertia)
        g = np.array(gravity, dtype=float)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ValueError(f"gravity must be a finite 3-vector, got {gravity!r}")
        self.gravity = g
        self._g = tuple(g.tolist())
        # The integrator works in principal axes (Euler's equations then cost 3 products each).
        # For a diagonal inertia those are the body axes; otherwise J = Q diag(Jd) Q^T and each
        # step converts in and out (slower, and rare: airframes are specified in principal axes).
        J = self.inertia
        if np.count_nonzero(J - np.diag(np.diag(J))) == 0:
            Jd, self._Q = np.diag(J).copy(), None
        else:
            Jd, Q = np.linalg.eigh(J)
            if np.linalg.det(Q) < 0.0:
                Q[:, 0] = -Q[:, 0]
            self._Q = Q
        self._Jd = tuple(Jd.tolist())
        jx, jy, jz = self._Jd
        self._consts = ((jy - jz) / jx, (jz - jx) / jy, (jx - jy) / jz, 1.0 / jx, 1.0 / jy, 1.0 / jz, 1.0 / self.mass)

    # -- numpy API ------------------------------------------------------------------------
    def acceleration(self, state: RigidBodyState, wrench) -> np.ndarray:
        """dT/dt = I^-1 (ad_T^T I T + W_g + W), eq. 15, as (6,) [omega'; v'] in body coordinates."""
        w, v, R = state.omega, state.v, state.R
        W = np.asarray(wrench, dtype=float)
        domega = np.linalg.solve(self.inertia, np.cross(self.inertia @ w, w) + W[:3])
        dv = np.cross(v, w) + R.T @ self.gravity + W[3:] / self.mass
        return np.concatenate([domega, dv])

    def step(self, state: RigidBodyState, wrench, dt: float, force_world=None) -> RigidBodyState:
        """Advance by dt with the body wrench [tau; f] held constant over the step.

        `force_world` (optional, N) is an extra force held constant in the world frame, such as
        wind; gravity is already included. Sum body-frame disturbances into `wrench` yourself.
        """
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        fw = None if force_world is None else tuple(np.asarray(force_world, dtype=float).tolist())
        x = self.step_flat(state.flat(), tuple(np.asarray(wrench, dtype=float).tolist()), dt, fw)
        return RigidBodyState.from_flat(x)

    def energy(self, state: RigidBodyState) -> float:
        """Kinetic energy 1/2 T^T I T (J)."""
        w, v = state.omega, state.v
        return 0.5 * float(w @ self.inertia @ w) + 0.5 * self.mass * float(v @ v)

    def spatial_momentum(self, state: RigidBodyState) -> np.ndarray:
        """Momentum in world coordinates [angular about the world origin; linear] (conserved when free)."""
        P = self.mass * (state.R @ state.v)
        L = state.R @ (self.inertia @ state.omega) + np.cross(state.p, P)
        return np.concatenate([L, P])

    # -- fast path ------------------------------------------------------------------------
    def step_flat(self, x, w, h, force_world=None) -> tuple:
        """RKMK4 step on flat tuples (see the module docstring for the layout)."""
        if force_world is None:
            a0 = self._g
        else:
            im = 1.0 / self.mass
            a0 = (self._g[0] + force_world[0] * im, self._g[1] + force_world[1] * im, self._g[2] + force_world[2] * im)
        if self._Q is None:
            return self._step_principal(x, w, h, a0)
        Q = self._Q
        a = np.asarray(x, dtype=float)
        ww = np.asarray(w, dtype=float)
        xp = np.concatenate([(a[:9].reshape(3, 3) @ Q).ravel(), a[9:12], Q.T @ a[12:15], Q.T @ a[15:18]])
        wp = np.concatenate([Q.T @ ww[:3], Q.T @ ww[3:]])
        y = np.array(self._step_principal(tuple(xp.tolist()), tuple(wp.tolist()), h, a0))
        R = y[:9].reshape(3, 3) @ Q.T
        # Q is orthonormal only to rounding and the same Q is applied every step, so its error
        # would accumulate linearly; one Newton-Schulz step puts R back on SO(3).
        R = R @ (1.5 * np.eye(3) - 0.5 * (R.T @ R))
        out = np.concatenate([R.ravel(), y[9:12], Q @ y[12:15], Q @ y[15:18]])
        return tuple(out.tolist())

    def _step_principal(self, x, w, h, a0) -> tuple:
        """RKMK4 step with the body axes along the principal axes of inertia.

        Classical RK4 tableau in the Munthe-Kaas form with the fewest commutators (Iserles,
        Munthe-Kaas, Norsett, Zanna, Acta Numerica 2000, sec. 5.4), transposed to the body form
        R' = R omega~ (so the commutator terms change sign):
            Theta2 = h/2 u1,  Theta3 = h/2 u2 + h^2/8 u1 x u2,  Theta4 = h u3,
            Theta  = h/6 (u1 + 2 u2 + 2 u3 + u4) + h^2/12 u1 x u4,   R1 = R exp(Theta),
        with u_i the body angular velocity at stage i. Written out without helper calls: a
        Python call costs as much as ten multiplications, and this runs at 1 kHz or more.
        """
        r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz, wx, wy, wz, bx, by, bz = x
        tx, ty, tz, fx, fy, fz = w
        # Euler's equations in principal axes: omega_x' = (J_y - J_z)/J_x omega_y omega_z + tau_x/J_x.
        ex, ey, ez, ijx, ijy, ijz, im = self._consts
        ux, uy, uz = tx * ijx, ty * ijy, tz * ijz
        # World-frame constant acceleration (gravity + world force), body force per unit mass.
        ax0, ay0, az0 = a0
        fx *= im
        fy *= im
        fz *= im
        hh = 0.5 * h
        h6 = h / 6.0
        # World-frame velocity V = R v.
        Vx = r00 * bx + r01 * by + r02 * bz
        Vy = r10 * bx + r11 * by + r12 * bz
        Vz = r20 * bx + r21 * by + r22 * bz

        # Stage 1: Theta = 0.
        d1x = ex * wy * wz + ux
        d1y = ey * wz * wx + uy
        d1z = ez * wx * wy + uz
        # Stage 2: Theta2 = h/2 u1.
        o2x, o2y, o2z = wx + hh * d1x, wy + hh * d1y, wz + hh * d1z
        d2x = ex * o2y * o2z + ux
        d2y = ey * o2z * o2x + uy
        d2z = ez * o2x * o2y + uz
        qx, qy, qz = hh * wx, hh * wy, hh * wz
        # s2 = exp(Theta2) f/m by Rodrigues on the vector (the stage acceleration is a0 + R s2).
        th2 = qx * qx + qy * qy + qz * qz
        if th2 < _SERIES_TH2:
            a = 1.0 - th2 * (1.0 / 6.0 - th2 / 120.0)
            b = 0.5 - th2 * (1.0 / 24.0 - th2 / 720.0)
        else:
            a, b = _exp_coeffs(th2)
        cx, cy, cz = qy * fz - qz * fy, qz * fx - qx * fz, qx * fy - qy * fx
        sx = fx + a * cx + b * (qy * cz - qz * cy)
        sy = fy + a * cy + b * (qz * cx - qx * cz)
        sz = fz + a * cz + b * (qx * cy - qy * cx)
        s2x, s2y, s2z = sx, sy, sz
        # Stage 3: Theta3 = h/2 u2 + h^2/8 u1 x u2.
        o3x, o3y, o3z = wx + hh * d2x, wy + hh * d2y, wz + hh * d2z
        d3x = ex * o3y * o3z + ux
        d3y = ey * o3z * o3x + uy
        d3z = ez * o3x * o3y + uz
        c = 0.125 * h * h
        qx, qy, qz = hh * o2x + c * (wy * o2z - wz * o2y), hh * o2y + c * (wz * o2x - wx * o2z), hh * o2z + c * (wx * o2y - wy * o2x)
        # s3 = exp(Theta3) f/m by Rodrigues on the vector (the stage acceleration is a0 + R s3).
        th2 = qx * qx + qy * qy + qz * qz
        if th2 < _SERIES_TH2:
            a = 1.0 - th2 * (1.0 / 6.0 - th2 / 120.0)
            b = 0.5 - th2 * (1.0 / 24.0 - th2 / 720.0)
        else:
            a, b = _exp_coeffs(th2)
        cx, cy, cz = qy * fz - qz * fy, qz * fx - qx * fz, qx * fy - qy * fx
        sx = fx + a * cx + b * (qy * cz - qz * cy)
        sy = fy + a * cy + b * (qz * cx - qx * cz)
        sz = fz + a * cz + b * (qx * cy - qy * cx)
        s3x, s3y, s3z = sx, sy, sz
        # Stage 4: Theta4 = h u3.
        o4x, o4y, o4z = wx + h * d3x, wy + h * d3y, wz + h * d3z
        d4x = ex * o4y * o4z + ux
        d4y = ey * o4z * o4x + uy
        d4z = ez * o4x * o4y + uz
        qx, qy, qz = h * o3x, h * o3y, h * o3z
        # s4 = exp(Theta4) f/m by Rodrigues on the vector, left in sx, sy, sz.
        th2 = qx * qx + qy * qy + qz * qz
        if th2 < _SERIES_TH2:
            a = 1.0 - th2 * (1.0 / 6.0 - th2 / 120.0)
            b = 0.5 - th2 * (1.0 / 24.0 - th2 / 720.0)
        else:
            a, b = _exp_coeffs(th2)
        cx, cy, cz = qy * fz - qz * fy, qz * fx - qx * fz, qx * fy - qy * fx
        sx = fx + a * cx + b * (qy * cz - qz * cy)
        sy = fy + a * cy + b * (qz * cx - qx * cz)
        sz = fz + a * cz + b * (qx * cy - qy * cx)

        c = h * h / 12.0
        qx = h6 * (wx + 2.0 * (o2x + o3x) + o4x) + c * (wy * o4z - wz * o4y)
        qy = h6 * (wy + 2.0 * (o2y + o3y) + o4y) + c * (wz * o4x - wx * o4z)
        qz = h6 * (wz + 2.0 * (o2z + o3z) + o4z) + c * (wx * o4y - wy * o4x)
        nwx = wx + h6 * (d1x + 2.0 * (d2x + d3x) + d4x)
        nwy = wy + h6 * (d1y + 2.0 * (d2y + d3y) + d4y)
        nwz = wz + h6 * (d1z + 2.0 * (d2z + d3z) + d4z)
        # Stage accelerations A_i = a0 + R s_i enter only as the RK4 sums, so R is applied to the
        # sums: position with stage velocities V, V + h/2 A1, V + h/2 A2, V + h A3 gets
        # h V + h^2/6 (A1 + A2 + A3); velocity gets h/6 (A1 + 2 A2 + 2 A3 + A4).
        Fx, Fy, Fz = fx + s2x + s3x, fy + s2y + s3y, fz + s2z + s3z
        npx = px + h * (Vx + h6 * (3.0 * ax0 + r00 * Fx + r01 * Fy + r02 * Fz))
        npy = py + h * (Vy + h6 * (3.0 * ay0 + r10 * Fx + r11 * Fy + r12 * Fz))
        npz = pz + h * (Vz + h6 * (3.0 * az0 + r20 * Fx + r21 * Fy + r22 * Fz))
        Fx, Fy, Fz = fx + 2.0 * (s2x + s3x) + sx, fy + 2.0 * (s2y + s3y) + sy, fz + 2.0 * (s2z + s3z) + sz
        dVx = h * ax0 + h6 * (r00 * Fx + r01 * Fy + r02 * Fz)
        dVy = h * ay0 + h6 * (r10 * Fx + r11 * Fy + r12 * Fz)
        dVz = h * az0 + h6 * (r20 * Fx + r21 * Fy + r22 * Fz)

        # R exp(Theta), exp by Rodrigues: E = I + a Q + b Q^2 with Q^2 = q q^T - |q|^2 I.
        th2 = qx * qx + qy * qy + qz * qz
        if th2 < _SERIES_TH2:
            a = 1.0 - th2 * (1.0 / 6.0 - th2 / 120.0)
            b = 0.5 - th2 * (1.0 / 24.0 - th2 / 720.0)
        else:
            a, b = _exp_coeffs(th2)
        bxy, bxz, byz = b * qx * qy, b * qx * qz, b * qy * qz
        e00 = 1.0 - b * (qy * qy + qz * qz)
        e11 = 1.0 - b * (qx * qx + qz * qz)
        e22 = 1.0 - b * (qx * qx + qy * qy)
        e01, e10 = bxy - a * qz, bxy + a * qz
        e02, e20 = bxz + a * qy, bxz - a * qy
        e12, e21 = byz - a * qx, byz + a * qx
        n00 = r00 * e00 + r01 * e10 + r02 * e20
        n01 = r00 * e01 + r01 * e11 + r02 * e21
        n02 = r00 * e02 + r01 * e12 + r02 * e22
        n10 = r10 * e00 + r11 * e10 + r12 * e20
        n11 = r10 * e01 + r11 * e11 + r12 * e21
        n12 = r10 * e02 + r11 * e12 + r12 * e22
        n20 = r20 * e00 + r21 * e10 + r22 * e20
        n21 = r20 * e01 + r21 * e11 + r22 * e21
        n22 = r20 * e02 + r21 * e12 + r22 * e22
        # New body velocity R1^T (V + dV) = E^T v + R1^T dV: E is orthonormal to rounding, whereas
        # the slowly accumulated rounding of R would be applied twice per step (R^T R v).
        nbx = e00 * bx + e10 * by + e20 * bz + n00 * dVx + n10 * dVy + n20 * dVz
        nby = e01 * bx + e11 * by + e21 * bz + n01 * dVx + n11 * dVy + n21 * dVz
        nbz = e02 * bx + e12 * by + e22 * bz + n02 * dVx + n12 * dVy + n22 * dVz
        return (n00, n01, n02, n10, n11, n12, n20, n21, n22, npx, npy, npz, nwx, nwy, nwz, nbx, nby, nbz)


def step_numpy(body: RigidBody, state: RigidBodyState, wrench, h: float) -> RigidBodyState:
    """The same RKMK4 step written with numpy, one line per formula: the benchmark baseline and
    the test oracle for `RigidBody.step_flat` (which is this, unrolled into scalars)."""
    from hexa_offboard.se3 import exp_so3

    J, m, g = body.inertia, body.mass, body.gravity
    W = np.asarray(wrench, dtype=float)
    tau, f = W[:3], W[3:]
    R, w, v = state.R, state.omega, state.v

    def domega(om):
        return np.linalg.solve(J, np.cross(J @ om, om) + tau)

    def accel(theta):  # world acceleration with the attitude R exp(theta)
        return g + R @ exp_so3(theta) @ f / m

    V = R @ v
    u1, d1, A1 = w, domega(w), accel(np.zeros(3))
    u2 = w + h / 2 * d1
    d2, A2 = domega(u2), accel(h / 2 * u1)
    u3 = w + h / 2 * d2
    d3, A3 = domega(u3), accel(h / 2 * u2 + h * h / 8 * np.cross(u1, u2))
    u4 = w + h * d3
    d4, A4 = domega(u4), accel(h * u3)
    E = exp_so3(h / 6 * (u1 + 2 * u2 + 2 * u3 + u4) + h * h / 12 * np.cross(u1, u4))
    R1 = R @ E
    dV = h / 6 * (A1 + 2 * A2 + 2 * A3 + A4)
    return RigidBodyState(
        R1, state.p + h * (V + h / 6 * (A1 + A2 + A3)), w + h / 6 * (d1 + 2 * d2 + 2 * d3 + d4), E.T @ v + R1.T @ dV
    )
