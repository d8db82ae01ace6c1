"""Profile `px4-1.14`: PX4 v1.14 and later, as far as a companion computer can tell.

* SET_ATTITUDE_TARGET (attitude; thrust_body with type_mask bit 32) publishes
  offboard_control_mode (attitude) in every mode and, in OFFBOARD only, the attitude setpoint
  (mavlink_receiver.cpp). SET_ACTUATOR_CONTROL_TARGET (#139) was removed from the receiver: it is
  counted and ignored. MAV_CMD_DO_SET_ACTUATOR is FunctionActuatorSet: latched, never a motor.
* OFFBOARD is available while the latest offboard_control_mode is younger than COM_OF_LOSS_T
  (offboardCheck.cpp). Disarmed, a switch to OFFBOARD is always accepted; armed, only with the
  stream (UserModeIntention.cpp); arming in OFFBOARD needs it ("No offboard signal", modeCheck.cpp).
* Armed in OFFBOARD: AttitudeControl -> RateControl -> the pseudo-inverse allocator of the
  CA_ROTORn_* geometry -> THR_MDL_FAC -> motors. On loss: COM_OBL_RC_ACT through the failsafe
  framework (failsafe.cpp checkModeFallback, framework.cpp getSelectedAction), flown by PX4's
  position controller with z-only body thrust through the same chain; back to OFFBOARD when the
  stream returns (the fallback clears with its condition).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from hexa_offboard.errors import ConfigError

from sim.autopilots.px4_allocation import PseudoInverseAllocator, effectiveness_from_params, motor_output
from sim.autopilots.px4_common import (
    ALTCTL,
    COMMON_PARAMS,
    LAND,
    LOITER,
    OFFBOARD,
    POSCTL,
    PX4_STREAMS,
    RTL,
    STAB,
    TERMINATION,
    PX4Profile,
    _p,
)

MAX_ROTORS = 12  # __max_num_mc_motors from about v1.14 (v1.13: 8)

# fromOffboardLossActParam (failsafe.cpp): COM_OBL_RC_ACT -> action.
OBL_ACTIONS = {0: POSCTL, 1: ALTCTL, 2: STAB, 3: RTL, 4: LAND, 5: LOITER, 6: TERMINATION, 7: "disarm"}
# FailsafeBase::getSelectedAction: where an action that cannot run falls through to.
FALL_THROUGH = (POSCTL, ALTCTL, STAB, LOITER, RTL, LAND, TERMINATION)


def _rotor_params():
    out = []
    for i in range(MAX_ROTORS):
        out += [
            _p(f"CA_ROTOR{i}_PX", 0.0, -100.0, 100.0, f"m, rotor {i} position x (FRD)"),
            _p(f"CA_ROTOR{i}_PY", 0.0, -100.0, 100.0, f"m, rotor {i} position y"),
            _p(f"CA_ROTOR{i}_PZ", 0.0, -100.0, 100.0, f"m, rotor {i} position z"),
            _p(f"CA_ROTOR{i}_AX", 0.0, -100.0, 100.0, f"rotor {i} thrust axis x"),
            _p(f"CA_ROTOR{i}_AY", 0.0, -100.0, 100.0, f"rotor {i} thrust axis y"),
            _p(f"CA_ROTOR{i}_AZ", -1.0, -100.0, 100.0, f"rotor {i} thrust axis z"),
            _p(f"CA_ROTOR{i}_CT", 6.5, 0.0, 100.0, f"N, rotor {i} thrust at full output"),
            _p(f"CA_ROTOR{i}_KM", 0.05, -1.0, 1.0, f"rotor {i} moment ratio (positive: CCW)"),
        ]
    return tuple(out)


PARAMS_1_14 = COMMON_PARAMS + (
    _p("COM_OBL_RC_ACT", 0, 0, 7, "offboard loss: 0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm", True),
    _p("NAV_RCL_ACT", 2, 0, 6, "manual-control loss action (not triggered here: no RC at arming means RC loss is ignored)", True),
    _p("CA_AIRFRAME", 0, 0, 11, "0 multirotor (the only one simulated)", True),
    _p("CA_METHOD", 2, 0, 2, "0 pseudo-inverse with clipping (simulated), 1 sequential desaturation, 2 auto (= 1 for a multirotor)", True),
    _p("CA_ROTOR_COUNT", 0, 0, MAX_ROTORS, "number of rotors", True),
    _p("CA_R_REV", 0, 0, 4095, "bitmask of reversible motors (bit i: motor i+1)", True),
    _p("THR_MDL_FAC", 0.0, 0.0, 1.0, "thrust curve: rel_thrust = f x^2 + (1 - f) x"),
) + _rotor_params()


class PX4v114(PX4Profile):
    name = "px4-1.14"
    # 1.14.0 release: (major << 24) | (minor << 16) | (patch << 8) | FIRMWARE_VERSION_TYPE_OFFICIAL
    FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | mav.FIRMWARE_VERSION_TYPE_OFFICIAL
    PARAM_DEFS = PARAMS_1_14
    # main's tables (2026) add ATTITUDE_QUATERNION 10 Hz to the ground station's link (and GPS_RAW_INT
    # 5 Hz); the v1.13 copy has neither; from which release on is not read: 1.14 takes main's
    STREAMS = {"onboard": PX4_STREAMS["onboard"], "normal": {**PX4_STREAMS["normal"], "ATTITUDE_QUATERNION": 10.0, "GPS_RAW_INT": 5.0}}
    DO_SET_ACTUATOR_ACK = mav.MAV_RESULT_ACCEPTED  # Commander.cpp (UserModeIntention era): answered ACCEPTED

    @classmethod
    def initial_params(cls, airframe) -> dict:
        """A vehicle that flies has its geometry configured: what `fc-setup --fc px4` writes for
        the airframe's CA_* / THR_MDL_FAC / MPC_THR_HOVER / MAV_TYPE, nothing behavioural (the
        failsafe choices stay PX4's defaults unless a params file or `params:` sets them)."""
        from hexa_offboard.fc_setup.px4 import airframe_parameters

        return {k: v for k, v in airframe_parameters(airframe).items() if k in {d.name for d in PARAMS_1_14}}

    def __init__(self, core, options):
        super().__init__(core, options)
        self.allocator = None
        self._allocator_key = None
        self._saturation = None
        self.counts["ignored_139"] = 0
        self.MESSAGE_HANDLERS = {
            "SET_ATTITUDE_TARGET": self.handle_attitude_target,
            "SET_ACTUATOR_CONTROL_TARGET": self._ignored_139,
        }
        self.COMMANDS = {mav.MAV_CMD_DO_SET_ACTUATOR: self.command_do_set_actuator}
        self.check_allocation_method()

    @staticmethod
    def refuse_allocation_method(m: int) -> str | None:
        if m == 0:
            return None
        return (
            f"CA_METHOD {m} (sequential desaturation{' via auto' if m == 2 else ''}) is not simulated: it removes "
            "saturation only along collective thrust and roll/pitch/yaw, never along x/y thrust, so an infeasible "
            "side force costs lift. Set CA_METHOD 0 (pseudo-inverse with clipping), as fc-setup does."
        )

    def check_allocation_method(self) -> None:
        why = self.refuse_allocation_method(int(self.params["CA_METHOD"]))
        if why:
            raise ConfigError(why, source=self.options.source, key="simulator.params.CA_METHOD")

    def param_refused(self, name: str, value: float) -> str | None:
        """A PARAM_SET the simulator cannot follow (answered with the old value and this text)."""
        return self.refuse_allocation_method(int(round(value))) if name == "CA_METHOD" else None

    def _ignored_139(self, core, link, msg) -> None:
        self.counts["ignored_139"] += 1  # removed from v1.14's receiver: no offboard_control_mode, no motors

    def _latch_actuator_set(self, values) -> None:
        for i, v in enumerate(values):
            if math.isfinite(v):  # the .hpp version: a non-finite value leaves that output unchanged
                self.actuator_set[i] = float(v)

    # -- commander ------------------------------------------------------------------------
    def mode_switch_allowed(self, now: float, mode) -> bool:
        if not self.armed:
            return True  # "Always allow mode change while disarmed"
        if mode == OFFBOARD:
            return self.offboard_available(now)
        return self.mode_can_run(mode)

    def navigation_state(self, now: float):
        if not self.armed:
            return self.user_mode, False  # no failsafe action while disarmed
        if self.user_mode != OFFBOARD or self.offboard_available(now):
            return self.user_mode, False
        action = OBL_ACTIONS[int(self.params["COM_OBL_RC_ACT"])]
        if action == "disarm":
            return "disarm", True
        # "Last, check can_run for intended mode": an action that cannot run becomes RTL ...
        if not self.mode_can_run(action):
            action = RTL
        # ... and getSelectedAction falls through to the next one that can
        k = FALL_THROUGH.index(action)
        while not self.mode_can_run(FALL_THROUGH[k]):
            k += 1
        return FALL_THROUGH[k], True

    # -- controllers -> motors ------------------------------------------------------------
    def _allocator_now(self) -> PseudoInverseAllocator:
        p = self.params
        count = int(p["CA_ROTOR_COUNT"])
        if p.version != self._allocator_key:
            self.check_allocation_method()
            B = effectiveness_from_params(p, count)
            rev = [(int(p["CA_R_REV"]) >> i) & 1 == 1 for i in range(count)]
            self.allocator = PseudoInverseAllocator(B, rev)
            self._allocator_key = p.version
        return self.allocator

    def drive(self, now: float, v) -> None:
        task = None if self.nav == OFFBOARD else self.own_task(now)
        if self.nav == OFFBOARD and self.ocm_kind == "body_rate":
            self.stack.attitude_enabled = False
        if not self.stack.run(v, task, self.landed, self._saturation):
            return
        alloc = self._allocator_now()
        control = np.array((*self.stack.torque, *self.stack.thrust_body))
        actuators = alloc.allocate(control)
        self._saturation = alloc.saturation(control, actuators)
        count = alloc.B.shape[1]
        out = motor_output(actuators, self.params["THR_MDL_FAC"], alloc.reversible)
        commands = np.full(v.n, math.nan)  # a motor PX4 does not know stays off
        commands[: min(count, v.n)] = out[: v.n]
        # Compared as bytes (every NaN here is the same quiet NaN): np.array_equal with
        # equal_nan took longer than the rest of the allocation, on every gyro sample.
        if commands.tobytes() != v.commands.tobytes():
            v.set_commands(commands)
