"""PX4's control allocator and motor output, as the simulated PX4 v1.14 runs them (pure).

* `effectiveness_from_params`  ActuatorEffectivenessRotors::computeEffectivenessMatrix: from the
  CA_ROTORn_PX/PY/PZ/AX/AY/AZ/CT/KM parameters; axis normalised; rows [roll, pitch, yaw, Fx, Fy, Fz]
* `PseudoInverseAllocator`      ControlAllocationPseudoInverse.cpp (v1.14+ per-axis thrust
  normalisation, roll/pitch/yaw normalisation, every |mix| < 1e-3 zeroed) and
  ControlAllocation::clipActuatorSetpoint; motor range [0, 1], [-1, 1] for CA_R_REV bits
  (ControlAllocator.cpp, update_effectiveness_matrix_if_needed)
* `motor_output`                FunctionMotors.hpp: the THR_MDL_FAC inverse thrust curve, a
  negative command on a non-reversible motor is NaN (motor off)
"""

from __future__ import annotations

import math

import numpy as np

FLT_EPSILON = 1.1920929e-07


def effectiveness_from_params(params, count: int) -> np.ndarray:
    B = np.zeros((6, count))
    for i in range(count):
        axis = np.array([params[f"CA_ROTOR{i}_AX"], params[f"CA_ROTOR{i}_AY"], params[f"CA_ROTOR{i}_AZ"]])
        norm = float(np.linalg.norm(axis))
        if norm > FLT_EPSILON:
            axis = axis / norm
        else:
            continue  # a rotor without an axis is left out (its column stays 0)
        ct, km = params[f"CA_ROTOR{i}_CT"], params[f"CA_ROTOR{i}_KM"]
        if abs(ct) < FLT_EPSILON:
            continue
        pos = np.array([params[f"CA_ROTOR{i}_PX"], params[f"CA_ROTOR{i}_PY"], params[f"CA_ROTOR{i}_PZ"]])
        B[:3, i] = ct * np.cross(pos, axis) - ct * km * axis
        B[3:, i] = ct * axis
    return B


class PseudoInverseAllocator:
    """CA_METHOD 0: actuator = clip(mix_normalised @ control). `control` is PX4's normalised
    [torque roll, pitch, yaw, thrust x, y, z] (FRD); `scale` converts back to B's units."""

    def __init__(self, B: np.ndarray, reversible: np.ndarray):
        self.B = np.asarray(B, dtype=float)
        n = self.B.shape[1]
        mix = np.linalg.pinv(self.B)
        scale = np.ones(6)
        # roll and pitch: the pinv column norm, counted over the actuators that produce it
        nz_roll = sum(1 for i in range(n) if abs(mix[i, 0]) > 1e-3)
        nz_pitch = sum(1 for i in range(n) if abs(mix[i, 1]) > 1e-3)
        roll = math.sqrt(float(mix[:, 0] @ mix[:, 0]) / (nz_roll / 2.0)) if nz_roll else 0.0
        pitch = math.sqrt(float(mix[:, 1] @ mix[:, 1]) / (nz_pitch / 2.0)) if nz_pitch else 0.0
        scale[0] = scale[1] = max(roll, pitch)
        scale[2] = float(mix[:, 2].max())
        # thrust: z first; an axis no actuator reaches takes z's scale
        scale[5] = 1.0
        for axis in (2, 1, 0):
            col = mix[:, 3 + axis]
            nonzero = [abs(c) for c in col if abs(c) > FLT_EPSILON]
            scale[3 + axis] = sum(nonzero) / len(nonzero) if nonzero else scale[5]
        if scale[0] > FLT_EPSILON:
            mix[:, 0] /= scale[0]
            mix[:, 1] /= scale[1]
        if scale[2] > FLT_EPSILON:
            mix[:, 2] /= scale[2]
        if scale[3] > FLT_EPSILON:
            mix[:, 3] /= scale[3]
            mix[:, 4] /= scale[4]
            mix[:, 5] /= scale[5]
        mix[np.abs(mix) < 1e-3] = 0.0
        self.mix = mix
        self.scale = scale
        self.reversible = tuple(bool(r) for r in reversible)
        self.minimum = np.where(self.reversible, -1.0, 0.0)
        self.maximum = np.ones(n)

    def allocate(self, control) -> np.ndarray:
        """Actuator setpoints, clipped to each actuator's range (NaN propagates)."""
        u = self.mix @ np.asarray(control, dtype=float)
        return np.minimum(np.maximum(u, self.minimum), self.maximum)

    def allocated_control(self, actuators) -> np.ndarray:
        """ControlAllocation::getAllocatedControl: what the clipped actuators produce, normalised."""
        return (self.B @ np.asarray(actuators, dtype=float)) * self.scale

    def saturation(self, control, actuators):
        """(positive, negative) flags of the torque axes that could not be allocated, for the rate
        controller's anti-windup (control_allocator_status)."""
        unallocated = (np.asarray(control, dtype=float)[:3] - self.allocated_control(actuators)[:3]).tolist()
        return tuple(u > FLT_EPSILON for u in unallocated), tuple(u < -FLT_EPSILON for u in unallocated)


def motor_output(actuators, thr_mdl_fac: float, reversible) -> np.ndarray:
    """FunctionMotors::updateValues: relative thrust -> motor signal in [-1, 1] (the signal of a
    reversible ESC, or [0, 1] of a one-way one), NaN = off."""
    f = float(thr_mdl_fac)
    out = np.empty(len(actuators))
    for i, control in enumerate(np.asarray(actuators, dtype=float).tolist()):
        if not math.isfinite(control):
            out[i] = math.nan
            continue
        x = control
        if 0.0 < f <= 1.0:
            a, b = f, 1.0 - f
            tmp1 = b / (2.0 * a)
            tmp2 = b * b / (4.0 * a * a)
            if control > FLT_EPSILON:
                x = -tmp1 + math.sqrt(tmp2 + control / a)
            elif control < -FLT_EPSILON:
                x = tmp1 - math.sqrt(tmp2 - control / a)
            else:
                x = 0.0
        if not reversible[i] and x < -FLT_EPSILON:
            x = math.nan  # a one-way motor asked to push back: off
        out[i] = x
    return out
