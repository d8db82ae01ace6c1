"""Profile `px4-1.13`: PX4 v1.13 with SYS_CTRL_ALLOC 0 and a group-0 pass-through mixer
(`M: 1` / `S: 0 <i> 10000 10000 0 -10000 10000` per motor), the only way #139 reached motors.

* SET_ACTUATOR_CONTROL_TARGET (mavlink_receiver.cpp, v1.13): dropped entirely when the firmware
  is built with the lockstep scheduler (PX4 SITL; `px4_lockstep_scheduler: true`), and unless
  MAV_FWDEXTSP; otherwise publishes offboard_control_mode (actuator, PR #18581) in any mode and,
  in OFFBOARD only, actuator_controls_<group> (groups 0-3, unvalidated). Group 0 through the
  pass-through: controls[i] drives motor i+1, -1..1 spanning the output range (clamped by the
  mixer; NaN: output disarmed, inferred).
* SET_ATTITUDE_TARGET publishes offboard_control_mode (attitude) as in v1.14, and in OFFBOARD the
  attitude setpoint; PX4's attitude and rate controllers then publish actuator_controls_0.
* MAV_CMD_DO_SET_ACTUATOR: params 1-3 to control group 3 (aux 1-3), mixed to no motor; no answer.
* Every mode PX4 flies itself (its offboard-loss failsafe included) runs mc_rate_control, whose
  roll, pitch, yaw and thrust are actuator_controls_0[0..3]: through the pass-through they become
  the commands of motors 1-4, motors 5-6 get controls[4], [5] = 0 (inferred from the mixer's
  semantics; it crashes the vehicle, and this profile does exactly that).
* Offboard loss (Commander v1.13 set_offboard_loss_nav_state, without RC): COM_OBL_ACT 0 Land,
  1 Hold, 2 Return (each falling through to the next when it lacks a global position), else
  Descend; 3 Terminate; 4 Lockdown. OFFBOARD is entered only with a fresh stream, armed or not
  (main_state_transition: "need offboard signal").
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from sim.autopilots.px4_common import COMMON_PARAMS, DESCEND, LAND, LOITER, OFFBOARD, RTL, TERMINATION, PX4Profile, _p

PARAMS_1_13 = COMMON_PARAMS + (
    _p("COM_OBL_ACT", 0, 0, 4, "offboard loss without RC: 0 Land, 1 Hold, 2 Return, 3 Terminate, 4 Lockdown", True),
    _p("COM_OBL_RC_ACT", 0, 0, 7, "offboard loss with RC (never here: no RC is simulated)", True),
    _p("SYS_CTRL_ALLOC", 0, 0, 0, "0: mixer files (the pass-through); the dynamic allocation of 1.13 is not simulated", True),
)

# set_offboard_loss_nav_state (state_machine_helper.cpp): Return falls to Hold, Hold to Land,
# each needing a global position (Return also home); else Descend (local altitude: always here).
OBL_CHAIN = {2: (RTL, LOITER, LAND), 1: (LOITER, LAND), 0: (LAND,)}


class PX4v113(PX4Profile):
    name = "px4-1.13"
    FLIGHT_SW_VERSION = (1 << 24) | (13 << 16) | (3 << 8) | mav.FIRMWARE_VERSION_TYPE_OFFICIAL
    PARAM_DEFS = PARAMS_1_13
    # Commander v1.13 lists DO_SET_ACTUATOR among the commands "handled by other parts of the
    # system" and does not answer it; whether the receiver did is not read: no answer (not kinder)
    DO_SET_ACTUATOR_ACK = None

    def __init__(self, core, options):
        super().__init__(core, options)
        self.controls = np.zeros(8)  # actuator_controls_0 as the companion last published it
        self.counts.update(lockstep_dropped=0, other_groups=0)
        self.one_way = bool(np.all(core.vehicle.airframe.thrust_min >= 0.0))
        self._applied = (None, None)  # (controls, vehicle commands) the pass-through last produced
        self.MESSAGE_HANDLERS = {
            "SET_ACTUATOR_CONTROL_TARGET": self.handle_actuator_control_target,
            "SET_ATTITUDE_TARGET": self.handle_attitude_target,
        }
        self.COMMANDS = {mav.MAV_CMD_DO_SET_ACTUATOR: self.command_do_set_actuator}

    def handle_actuator_control_target(self, core, link, msg) -> None:
        if self.options.lockstep_scheduler:
            self.counts["lockstep_dropped"] += 1  # "SET_ACTUATOR_CONTROL_TARGET not supported with lockstep enabled"
            return
        if not self.forward_setpoints():
            self.counts["ignored_setpoints"] += 1
            return
        self.publish_ocm(core.time, "actuator")
        if not self.in_offboard:
            return
        if msg.group_mlx == 0:
            self.controls = np.array(msg.controls, dtype=float)
        elif msg.group_mlx in (1, 2, 3):
            self.counts["other_groups"] += 1  # published, but no motor is mixed from it

    def _latch_actuator_set(self, values) -> None:
        # v1.13's receiver put params 1-3 on control group 3 (aux 1-3, PR #16758), which the
        # group-0 pass-through does not mix to any motor
        self.actuator_set = [float(v) for v in values[:3]] + [math.nan] * 3

    def mode_switch_allowed(self, now: float, mode) -> bool:
        if mode == OFFBOARD:
            return self.offboard_available(now)  # main_state_transition: denied while the signal is lost
        return self.mode_can_run(mode)

    def mode_can_run(self, mode) -> bool:
        """v1.13 wants a global position for Land too (and home for Return)."""
        if mode == LAND:
            return self.options.global_position
        return super().mode_can_run(mode)

    def navigation_state(self, now: float):
        self.lockdown = False
        if not self.armed or self.user_mode != OFFBOARD or self.offboard_available(now):
            return self.user_mode, False
        act = int(self.params["COM_OBL_ACT"])
        if act == 3:
            return TERMINATION, True  # armed.force_failsafe
        if act == 4:
            self.lockdown = True  # armed.lockdown: outputs off, nav_state stays OFFBOARD
            return OFFBOARD, True
        for mode in OBL_CHAIN[act]:
            if self.mode_can_run(mode):
                return mode, True
        return DESCEND, True

    def _pass_through(self, controls) -> np.ndarray:
        """The simple mixer: output = clamp(control, -1, 1); -1..1 spans the output's range, so a
        one-way ESC's 0..1 command is (c + 1) / 2 (inferred: mixer_module's linear mapping)."""
        c = [min(max(float(u), -1.0), 1.0) for u in controls[: self.n]]  # (a NaN stays NaN, as np.clip kept it)
        c += [0.0] * (self.n - len(c))
        return np.array([(u + 1.0) / 2.0 for u in c] if self.one_way else c)

    def drive(self, now: float, v) -> None:
        if self.lockdown:
            if not np.all(np.isnan(v.commands)):
                v.stop_motors()
            return
        if self.nav == OFFBOARD and self.ocm_kind == "actuator" and not self.failsafe:
            if self._applied[0] is self.controls and self._applied[1] is v.commands:
                return  # these controls are on the motors already (each message is a new array)
            commands = self._pass_through(self.controls)  # all controllers off: the companion's group 0
            v.set_commands(commands)
            self._applied = (self.controls, v.commands)
            return
        else:
            task = None if self.nav == OFFBOARD else self.own_task(now)
            if self.nav == OFFBOARD and self.ocm_kind == "body_rate":
                self.stack.attitude_enabled = False
            if not self.stack.run(v, task, self.landed):
                return
            s = self.stack
            thrust = -s.thrust_body[2] if math.isfinite(s.thrust_body[2]) else 0.0  # legacy mixers: x/y thrust dropped
            gear = -1.0 if self.nav in (LAND, DESCEND) else 0.0  # INDEX_LANDING_GEAR: Land puts the gear down
            controls = [s.torque[0], s.torque[1], s.torque[2], thrust, 0.0, 0.0, 0.0, gear]
            commands = self._pass_through(controls)
        if not np.array_equal(commands, v.commands, equal_nan=True):
            v.set_commands(commands)
