"""One control step, the same everywhere it runs (the service, the simulator's own autopilot,
`simulate`, `check`): state + reference -> the SE(3) controller's wrench -> the gravity priority
force -> the allocation -> the output stage's setpoint, returned as one `StepResult`.

    step = ControlStep(airframe, gains, gravity, MotorOutput(airframe))
    res = step.run(x, r)          # x: flat state (R row-major 9, p 3, omega 3, v 3); r: flat reference
    res.setpoint                  # what goes on the wire (finite, in range; the output's columns)

The priority force is the gravity support -W_g = R^T (-m g) in body coordinates: when the wrench
cannot be met, the allocator keeps the torque and the force that holds the vehicle up first
(docs/allocation.md). Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexa_offboard.allocation import AllocationResult, Allocator
from hexa_offboard.control import GeometricController


@dataclass(slots=True)
class StepResult:
    wrench: tuple  # the controller's [tau; f], body FRD (N m, N)
    phi_rot: float  # J, rotational part of the error function (eq. 36)
    phi_trans: float  # J, translational part
    allocation: AllocationResult  # thrusts (N), allocated / unallocated wrench, saturated rotors
    setpoint: list  # the output stage's values, in the order of its log columns
    pos_err_m: float  # |xi_D - xi_B|
    att_err_deg: float  # rotation angle of R_D^T R_B

    @property
    def saturated_rotors(self) -> int:
        a = self.allocation
        return 0 if a.exact else int(np.count_nonzero(a.saturated))  # exact: none at a limit

    @property
    def unallocated_norm(self) -> float:
        a = self.allocation
        return 0.0 if a.exact else math.hypot(*a.unallocated.tolist())


class ControlStep:
    def __init__(self, airframe, gains, gravity, output):
        self.controller = GeometricController(gains, airframe.mass, airframe.inertia, gravity)
        self.allocator = Allocator.from_airframe(airframe)
        self.output = output
        self._weight = tuple((-airframe.mass * np.asarray(gravity, dtype=float)).tolist())  # -W_g, world

    def run(self, x, r, extra=None) -> StepResult:
        """`extra`: a body wrench [tau; f] added to the controller's before the allocation (the
        interaction layer's force feed-forward, hexa_offboard.interaction); None: nothing."""
        w, phi_rot, phi_trans, _ = self.controller.evaluate_flat(x, r)
        if extra is not None:
            w = tuple(a + b for a, b in zip(w, extra))
        res = self.allocate(x, w)
        setpoint = self.output.setpoint(res, x, r)
        pos_err = math.dist(r[9:12], x[9:12])
        # the rotation angle of R_D^T R from its trace (the trace is the elementwise product's sum)
        c = 0.5 * (r[0] * x[0] + r[1] * x[1] + r[2] * x[2] + r[3] * x[3] + r[4] * x[4] + r[5] * x[5] + r[6] * x[6] + r[7] * x[7] + r[8] * x[8] - 1.0)
        att_err = math.degrees(math.acos(max(-1.0, min(1.0, c))))
        return StepResult(w, phi_rot, phi_trans, res, setpoint, pos_err, att_err)

    def allocate(self, x, wrench) -> AllocationResult:
        """The allocation of `wrench` at the attitude of flat state x, gravity support first."""
        res = self.allocator.allocate_exact(wrench)
        if res is not None:  # met inside the box (normal flight): no priority to apply
            return res
        wb = self._weight  # R^T (-m g) in floats (x holds R row-major): no numpy per tick
        prio = (
            x[0] * wb[0] + x[3] * wb[1] + x[6] * wb[2],
            x[1] * wb[0] + x[4] * wb[1] + x[7] * wb[2],
            x[2] * wb[0] + x[5] * wb[1] + x[8] * wb[2],
        )
        return self.allocator.allocate(wrench, priority_force=prio)

    def idle(self, x) -> list:
        """The output's setpoint for 'nothing yet': the handshake's stream (x may be None)."""
        return self.output.idle(x)

    def set_rotor_failed(self, index: int, failed: bool = True) -> None:
        self.allocator.set_rotor_failed(index, failed)
