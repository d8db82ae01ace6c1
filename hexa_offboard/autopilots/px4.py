"""What the companion needs to know about PX4 (pure): its handshake, its rotor parameters for an
airframe and the normalisation its control allocator applies to a 3-D thrust setpoint.

PX4 describes a multirotor by `CA_ROTORn_PX/PY/PZ` (position, m, body FRD), `CA_ROTORn_AX/AY/AZ`
(thrust direction), `CA_ROTORn_CT` (thrust at full actuator output, N: thrust = CT u, the motor
curve being linearised by THR_MDL_FAC) and `CA_ROTORn_KM` (moment ratio, positive for a CCW
rotor). Its effectiveness column is (src/modules/control_allocator/ActuatorEffectiveness/
ActuatorEffectivenessRotors.cpp, computeEffectivenessMatrix)

    force  = CT axis                moment = CT (p x axis) - CT KM axis

Ours (hexa_offboard.airframe) is [r x u + km u; u] per newton, so with CT = thrust_max the two
agree column for column when KM = -km.

Thrust setpoints are dimensionless. ControlAllocationPseudoInverse (updateControlAllocation
MatrixScale, normalizeControlAllocationMatrix) divides column 3+a of pinv(B) by

    scale_a = sum_i |pinv(B)[i, 3+a]| / #{i : |pinv(B)[i, 3+a]| > FLT_EPSILON}

so a normalised setpoint c_a gives actuators pinv(B)[:, 3+a] c_a / scale_a and, B having full
rank, the force B u = c_a / scale_a along axis a: c_a = F_a scale_a (F in newtons, as CT is).
For a tilted geometry the three scales differ: that is why the conversion is per axis.
"""

from __future__ import annotations

import math

import numpy as np

from hexa_offboard.autopilots import HandshakePlan

# Offboard etiquette (PX4): setpoints stream before the switch to OFFBOARD (COM_OF_LOSS_T: no
# OFFBOARD without them), the companion's own take-off from the ground.
HANDSHAKE = HandshakePlan(name="PX4", in_charge="OFFBOARD", stream_first=True)

FLT_EPSILON = 1.1920929e-07  # float32 epsilon, PX4's threshold for a non-zero mix entry


def rotor_parameters(airframe) -> list[dict]:
    """CA_ROTORn_* values (n from 0, as PX4 numbers them; rotor 0 is Motor 1) for an airframe."""
    out = []
    for rot in airframe.rotors:
        p, a = rot.position, rot.axis
        out.append(
            {
                "PX": float(p[0]), "PY": float(p[1]), "PZ": float(p[2]),
                "AX": float(a[0]), "AY": float(a[1]), "AZ": float(a[2]),
                "CT": float(rot.thrust_max), "KM": -float(rot.km),
            }
        )  # fmt: skip
    return out


def effectiveness(rotors) -> np.ndarray:
    """B (6 x n), rows [roll, pitch, yaw, thrust x, y, z] per unit actuator output, as PX4 builds
    it from CA_ROTORn_* (the axis normalised, as ActuatorEffectivenessRotors does)."""
    B = np.zeros((6, len(rotors)))
    for i, r in enumerate(rotors):
        axis = np.array([r["AX"], r["AY"], r["AZ"]], dtype=float)
        norm = float(np.linalg.norm(axis))
        if norm < FLT_EPSILON:
            continue
        axis /= norm
        pos = np.array([r["PX"], r["PY"], r["PZ"]], dtype=float)
        ct, km = r["CT"], r["KM"]
        B[:3, i] = ct * np.cross(pos, axis) - ct * km * axis
        B[3:, i] = ct * axis
    return B


def thrust_scale(rotors) -> tuple[float, float, float]:
    """(scale_x, scale_y, scale_z), 1/N: PX4's normalised thrust c_a = F_a * scale_a."""
    mix = np.linalg.pinv(effectiveness(rotors))
    scales = [0.0, 0.0, 0.0]
    z_scale = 1.0
    for a in (2, 1, 0):  # z first: an axis no actuator reaches takes z's scale (as PX4 does)
        col = np.abs(mix[:, 3 + a])
        nonzero = int(np.count_nonzero(col > FLT_EPSILON))
        scales[a] = float(col.sum()) / nonzero if nonzero else z_scale
        if a == 2:
            z_scale = scales[2]
    if not all(math.isfinite(s) and s > 0.0 for s in scales):
        raise ValueError(f"PX4 thrust normalisation is degenerate for this geometry: {scales}")
    return tuple(scales)


def attitude_lead(omega_d, attitude_p, rate_max) -> tuple:
    """The rotation (body axes, a rotation vector) by which to lead the attitude setpoint so that
    PX4's attitude P law commands the reference's body rate on a vehicle that is on the reference.

    AttitudeControl::update (src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp) turns
    the error q^-1 q_sp into rate_sp = P o 2 imag(q^-1 q_sp) (the yaw part weighted by
    MC_YAW_WEIGHT and its gain divided by it, so MC_YAW_P is the small-angle yaw gain), clipped
    to MC_*RATE_MAX, and adds no roll/pitch rate feed-forward: an attitude setpoint that only
    follows the reference lags a turning one by about omega / P (43 deg at the paper
    trajectory's 4.9 rad/s with MC_ROLL_P 6.5). With q_sp = q_D exp(lead) and 2 sin(|lead|/2)
    lead/|lead| = omega_D / P, the P law's own output is omega_D. The yaw weighting makes this exact
    for a lead about one axis and close (first order) for a mixed one; rate_sp beyond MC_*RATE_MAX
    is clipped by PX4 whatever we send, so the lead asks for at most that."""
    w, x, y, z = attitude_lead_quat(omega_d, attitude_p, rate_max)
    h = math.sqrt(x * x + y * y + z * z)  # sin(angle / 2)
    if h == 0.0:
        return (0.0, 0.0, 0.0)
    k = 2.0 * math.atan2(h, w) / h
    return (x * k, y * k, z * k)


def attitude_lead_quat(omega_d, attitude_p, rate_max) -> tuple:
    """attitude_lead as a unit quaternion (w, x, y, z), what the output stage multiplies by: with
    e = clip(omega_D) / P, the lead's half angle has sin = min(1, |e| / 2), so the quaternion is
    (sqrt(1 - h^2), e h / |e|) with h = min(1, |e| / 2), no trigonometry (the tick runs it)."""
    wx, wy, wz = omega_d
    px, py, pz = attitude_p
    mx, my, mz = rate_max
    ex = (-mx if wx < -mx else mx if wx > mx else wx) / px if px > 0.0 else 0.0
    ey = (-my if wy < -my else my if wy > my else wy) / py if py > 0.0 else 0.0
    ez = (-mz if wz < -mz else mz if wz > mz else wz) / pz if pz > 0.0 else 0.0
    n = math.sqrt(ex * ex + ey * ey + ez * ez)
    if n < 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    h = 0.5 * n if n < 2.0 else 1.0
    k = h / n
    return (math.sqrt(1.0 - h * h), ex * k, ey * k, ez * k)
