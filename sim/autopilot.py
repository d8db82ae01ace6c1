"""A PX4-like arming and flight-mode state machine (pure: every method takes `now`, simulated s).

Modes use PX4's custom_mode encoding: main mode in bits 16-23, AUTO's sub mode in bits 24-31.
The rules follow PX4's commander where it matters to an offboard client:

* OFFBOARD is entered only after actuator setpoints have streamed for OFFBOARD_WARMUP s with no
  gap over SETPOINT_GAP (i.e. faster than 2 Hz); otherwise the mode change is
  TEMPORARILY_REJECTED, as PX4 answers any refused mode transition.
* In OFFBOARD, COM_OF_LOSS_T s without a setpoint leaves OFFBOARD: armed, to the failsafe mode
  COM_OBL_ACT (AUTO.LAND by default) with a critical STATUSTEXT; disarmed, quietly to AUTO.LOITER.
* Landed for COM_DISARM_LAND s in AUTO.LAND, or armed on the ground outside OFFBOARD for
  COM_DISARM_PRFLT s, disarms automatically.
* Disarming in the air needs the force code 21196; arming needs the vehicle on the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from sim.params import ParamTable

# PX4 main modes (px4_custom_mode.h) and AUTO sub modes.
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED, MAIN_RATTITUDE = range(1, 9)
SUB_AUTO_READY, SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_MISSION, SUB_AUTO_RTL, SUB_AUTO_LAND = range(1, 7)
MANUAL_INPUT_MODES = (MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_ACRO, MAIN_STABILIZED, MAIN_RATTITUDE)

MODE_NAMES = {
    (MAIN_MANUAL, 0): "MANUAL",
    (MAIN_ALTCTL, 0): "ALTCTL",
    (MAIN_POSCTL, 0): "POSCTL",
    (MAIN_AUTO, SUB_AUTO_LOITER): "AUTO.LOITER",
    (MAIN_AUTO, SUB_AUTO_LAND): "AUTO.LAND",
    (MAIN_OFFBOARD, 0): "OFFBOARD",
}

FORCE_MAGIC = 21196  # param2 of ARM_DISARM that overrides the checks, as in PX4
OFFBOARD_WARMUP = 1.0  # s of setpoint streaming before OFFBOARD is accepted
SETPOINT_GAP = 0.5  # s; a longer gap restarts the warm-up (the stream must beat 2 Hz)


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


@dataclass(frozen=True)
class Notice:
    """A STATUSTEXT the autopilot wants sent."""

    severity: int
    text: str


class Autopilot:
    def __init__(self, params: ParamTable, n_motors: int):
        self.params = params
        self.n_motors = n_motors
        self.armed = False
        self.main_mode = MAIN_AUTO
        self.sub_mode = SUB_AUTO_LOITER
        self.failsafe = False
        self.armed_at = -math.inf
        self.landed_since: float | None = 0.0
        self._stream_start: float | None = None
        self._last_setpoint = -math.inf
        self.setpoint = np.full(n_motors, np.nan)  # latest offboard motor commands (NaN = stop)
        self.notices: list[Notice] = []

    # -- queries --------------------------------------------------------------------------
    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get((self.main_mode, self.sub_mode), f"{self.main_mode}.{self.sub_mode}")

    @property
    def custom_mode(self) -> int:
        return px4_custom_mode(self.main_mode, self.sub_mode)

    @property
    def in_offboard(self) -> bool:
        return self.main_mode == MAIN_OFFBOARD

    def base_mode(self) -> int:
        flags = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            flags |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        if self.main_mode in (MAIN_AUTO, MAIN_OFFBOARD):
            flags |= mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        return flags

    def system_status(self) -> int:
        if self.failsafe and self.armed:
            return mav.MAV_STATE_CRITICAL
        return mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY

    def stream_established(self, now: float) -> bool:
        return (
            self._stream_start is not None
            and now - self._last_setpoint <= SETPOINT_GAP
            and now - self._stream_start >= OFFBOARD_WARMUP - 1e-9
        )

    def setpoint_age(self, now: float) -> float:
        return now - self._last_setpoint

    def offboard_drives_motors(self) -> bool:
        return self.armed and self.in_offboard

    # -- inputs ---------------------------------------------------------------------------
    def on_setpoint(self, now: float, commands=None, replace_nan: bool = False) -> None:
        """Record one actuator setpoint (a stream sample). `commands` (N,) may be None (no change).

        With replace_nan, NaN entries leave that motor's command unchanged (MAV_CMD_DO_SET_ACTUATOR);
        otherwise NaN means stop (SET_ACTUATOR_CONTROL_TARGET).
        """
        if self._stream_start is None or now - self._last_setpoint > SETPOINT_GAP:
            self._stream_start = now
        self._last_setpoint = now
        if commands is not None:
            c = np.asarray(commands, dtype=float)
            if replace_nan:
                keep = np.isnan(c)
                c = np.where(keep, self.setpoint, c)
            self.setpoint = c.copy()

    def command_arm(self, now: float, param1: float, param2: float, landed: bool) -> int:
        if param1 not in (0.0, 1.0):
            return mav.MAV_RESULT_DENIED
        force = int(round(param2)) == FORCE_MAGIC
        if param1 == 1.0:
            if self.armed:
                return mav.MAV_RESULT_ACCEPTED
            if not force:
                if not landed:
                    return self._reject("Arming denied: vehicle not landed")
                if self.in_offboard and not self.stream_established(now):
                    return self._reject("Arming denied: no offboard signal")
            self.armed = True
            self.armed_at = now
            self.failsafe = False
            self.notices.append(Notice(mav.MAV_SEVERITY_INFO, "Armed by external command"))
            return mav.MAV_RESULT_ACCEPTED
        if not self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not landed and not force:
            return self._reject("Disarming denied: not landed")
        self._disarm("Disarmed by external command")
        return mav.MAV_RESULT_ACCEPTED

    def command_set_mode(self, now: float, base_mode: float, main: int, sub: int) -> int:
        if not int(base_mode) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_DENIED  # only PX4 custom modes are simulated
        if main == MAIN_OFFBOARD:
            if not self.stream_established(now):
                return self._reject("Offboard not available: no setpoint stream")
            self._enter(MAIN_OFFBOARD, 0)
            return mav.MAV_RESULT_ACCEPTED
        if main == MAIN_AUTO and sub in (SUB_AUTO_LOITER, SUB_AUTO_LAND):
            self._enter(MAIN_AUTO, sub)
            return mav.MAV_RESULT_ACCEPTED
        if main in MANUAL_INPUT_MODES:
            return self._reject("Mode denied: no manual control input (no RC)")
        return mav.MAV_RESULT_DENIED  # a mode this simulator does not fly (TAKEOFF, MISSION, RTL, ...)

    def set_mode_message(self, now: float, base_mode: int, custom_mode: int) -> int:
        main, sub = decode_custom_mode(custom_mode)
        return self.command_set_mode(now, base_mode, main, sub)

    # -- time -----------------------------------------------------------------------------
    def update(self, now: float, landed: bool) -> None:
        """Advance the timers: setpoint loss, automatic disarm."""
        if landed:
            if self.landed_since is None:
                self.landed_since = now
        else:
            self.landed_since = None

        if self.in_offboard and self.setpoint_age(now) > self.params["COM_OF_LOSS_T"]:
            if self.armed:
                hold = int(self.params["COM_OBL_ACT"]) == 1
                self.failsafe = True
                self._enter(MAIN_AUTO, SUB_AUTO_LOITER if hold else SUB_AUTO_LAND)
                self.notices.append(
                    Notice(
                        mav.MAV_SEVERITY_CRITICAL,
                        f"Failsafe: offboard lost >{self.params['COM_OF_LOSS_T']:g}s, "
                        + ("holding" if hold else "landing"),
                    )
                )
            else:
                self._enter(MAIN_AUTO, SUB_AUTO_LOITER)
                self.notices.append(Notice(mav.MAV_SEVERITY_WARNING, "Offboard signal lost, mode AUTO.LOITER"))

        if self.armed and landed and self.landed_since is not None:
            on_ground_for = now - max(self.landed_since, self.armed_at)
            if self.main_mode == MAIN_AUTO and self.sub_mode == SUB_AUTO_LAND:
                if on_ground_for >= self.params["COM_DISARM_LAND"]:
                    self._disarm("Landing detected, disarmed")
            elif not self.in_offboard and on_ground_for >= self.params["COM_DISARM_PRFLT"]:
                self._disarm("Disarmed: no takeoff after arming")

    def take_notices(self) -> list[Notice]:
        out, self.notices = self.notices, []
        return out

    # -- internals ------------------------------------------------------------------------
    def _enter(self, main: int, sub: int) -> None:
        if (main, sub) != (self.main_mode, self.sub_mode):
            self.main_mode, self.sub_mode = main, sub
            if main == MAIN_OFFBOARD:
                self.failsafe = False

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.failsafe = False
        self.setpoint = np.full(self.n_motors, np.nan)
        self.notices.append(Notice(mav.MAV_SEVERITY_INFO, text))

    def _reject(self, text: str) -> int:
        self.notices.append(Notice(mav.MAV_SEVERITY_CRITICAL, text))
        return mav.MAV_RESULT_TEMPORARILY_REJECTED
