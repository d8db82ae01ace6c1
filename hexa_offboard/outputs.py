"""The output stages: what one control step becomes on the wire (`control.output`).

    motors           per-motor normalised commands in [-1, 1] (MotorMap): SET_ACTUATOR_CONTROL_TARGET,
                     for PX4 <= 1.13 with a pass-through mixer or the ArduPilot Lua bridge
    attitude_thrust  PX4 v1.14+: SET_ATTITUDE_TARGET with the reference attitude and the allocated
                     body force as PX4's normalised 3-D thrust_body (FRD); PX4 runs the attitude
                     loop and its own allocation, and flies the vehicle itself when we stop

Each stage gives the same four things, so the controller, the mission, the failsafes and the
log never ask which one is in use: `columns` (name, unit) for the flight log, `setpoint(result,
x, r)` from a control step's allocation (flat state x, flat reference r), `idle(x)` for the handshake's stream, `pack(encoder, t, values)`.
A setpoint is always finite and in range: a non-finite value is replaced (0 thrust, 0 command)
and counted in `nonfinite_count`; none ever reaches the wire.
"""

from __future__ import annotations

import math

from hexa_offboard.autopilots.px4 import attitude_lead_quat
from hexa_offboard.motors import MotorMap
from hexa_offboard.se3 import quat_from_rot_flat

OUTPUTS = ("attitude_thrust", "motors")


class MotorOutput:
    name = "motors"

    def __init__(self, airframe):
        self.motors = MotorMap.from_airframe(airframe)
        self.n = airframe.n_rotors
        self.columns = [(f"cmd_{i + 1}", "-") for i in range(self.n)]
        self._idle = [0.0] * self.n

    @property
    def nonfinite_count(self) -> int:
        return self.motors.nonfinite_count

    def setpoint(self, allocation, x, r) -> list:
        thrusts = getattr(allocation, "thrust_list", None)  # Python floats (allocation.AllocationResult)
        return self.motors.thrust_to_command_list(allocation.thrusts if thrusts is None else thrusts)

    def idle(self, x) -> list:
        return list(self._idle)

    def pack(self, encoder, t: float, values) -> bytes:
        return encoder.actuators(_usec(t), values)


class AttitudeThrustOutput:
    """`thrust_scale` (1/N per body axis): PX4's normalisation for this geometry
    (hexa_offboard.autopilots.px4.thrust_scale), so that c = F * scale."""

    name = "attitude_thrust"
    columns = [(f"sp_q_{a}", "-") for a in "wxyz"] + [(f"sp_thrust_{a}", "-") for a in "xyz"]

    def __init__(self, airframe, thrust_scale, attitude_p=None, rate_max=None):
        self.scale = tuple(float(s) for s in thrust_scale)
        if len(self.scale) != 3 or not all(math.isfinite(s) and s > 0.0 for s in self.scale):
            raise ValueError(f"thrust_scale must be three positive numbers, got {thrust_scale!r}")
        # PX4's attitude P gains and rate limits (rad/s): with them the setpoint leads a turning
        # reference so that PX4's P law commands the reference's rate (autopilots.px4.attitude_lead)
        self.lead = attitude_p is not None
        self.attitude_p = tuple(attitude_p) if attitude_p is not None else None
        self.rate_max = tuple(rate_max) if rate_max is not None else (math.inf,) * 3
        self.nonfinite_count = 0
        self._att = None  # the last reference attitude and rate, and the setpoint quaternion

    def _quat(self, r) -> tuple:
        key = tuple(r[:15])  # R_D and omega_D
        if self._att is None or self._att[0] != key:
            self._att = (key, self._setpoint_quat(r))
        return self._att[1]

    def _setpoint_quat(self, r) -> tuple:
        qw, qx, qy, qz = quat_from_rot_flat(r[:9])
        if not self.lead:
            return (qw, qx, qy, qz)
        bw, bx, by, bz = attitude_lead_quat(r[12:15], self.attitude_p, self.rate_max)  # body axes
        # q_D (x) lead, in floats (a numpy exp per tick cost more than the rest of the output)
        w = qw * bw - qx * bx - qy * by - qz * bz
        x = qw * bx + qx * bw + qy * bz - qz * by
        y = qw * by - qx * bz + qy * bw + qz * bx
        z = qw * bz + qx * by - qy * bx + qz * bw
        return (w, x, y, z) if w >= 0.0 else (-w, -x, -y, -z)

    def setpoint(self, allocation, x, r) -> list:
        # The attitude PX4 is to hold is the reference's (led by the reference's rate over PX4's
        # P gain, when the gains are known): a fully-actuated vehicle's attitude is independent
        # of its motion. The force is the one the allocation found feasible together
        # with the torque, in body axes at the state's attitude (PX4 applies thrust_body in the
        # body frame it has when the setpoint arrives, a few milliseconds on).
        qw, qx, qy, qz = self._quat(r)
        f = getattr(allocation, "allocated_list", None)  # Python floats (allocation.AllocationResult)
        if f is None:
            f = allocation.allocated.tolist()
        sx, sy, sz = self.scale
        cx, cy, cz = f[3] * sx, f[4] * sy, f[5] * sz
        if not math.isfinite(cx + cy + cz):  # NaN or Inf in any: that axis gets no thrust
            cx, cy, cz = (c if math.isfinite(c) else self._nonfinite() for c in (cx, cy, cz))
        return [qw, qx, qy, qz,
                -1.0 if cx < -1.0 else 1.0 if cx > 1.0 else cx,
                -1.0 if cy < -1.0 else 1.0 if cy > 1.0 else cy,
                -1.0 if cz < -1.0 else 1.0 if cz > 1.0 else cz]  # fmt: skip

    def _nonfinite(self) -> float:
        self.nonfinite_count += 1
        return 0.0

    def idle(self, x) -> list:
        """Hold the attitude it has, no thrust (the stream PX4 wants before OFFBOARD and arming)."""
        q = (1.0, 0.0, 0.0, 0.0) if x is None else quat_from_rot_flat(x[:9])
        return [*q, 0.0, 0.0, 0.0]

    def pack(self, encoder, t: float, values) -> bytes:
        return encoder.attitude_target(_msec(t), values[:4], values[4:7])


def make_output(name: str, airframe, attitude_thrust=None):
    """`attitude_thrust`: the deployment's control.attitude_thrust record (PX4's attitude gains
    and rate limits, and whether to lead the setpoint), or None for no lead."""
    if name == "motors":
        return MotorOutput(airframe)
    if name == "attitude_thrust":
        from hexa_offboard.autopilots import px4

        scale = px4.thrust_scale(px4.rotor_parameters(airframe))
        if attitude_thrust is None or not attitude_thrust.lead:
            return AttitudeThrustOutput(airframe, scale)
        return AttitudeThrustOutput(airframe, scale, attitude_thrust.attitude_p, [math.radians(v) for v in attitude_thrust.rate_max_deg_s])
    raise ValueError(f"unknown output {name!r} (expected one of {', '.join(OUTPUTS)})")


def _usec(t: float) -> int:
    return int(t * 1e6) & 0xFFFFFFFFFFFFFFFF


def _msec(t: float) -> int:
    return int(t * 1e3) & 0xFFFFFFFF
