"""Autopilot knowledge on the companion's side of the wire (pure), one module per autopilot,
and the one rule that joins them to the deployment: which output stage reaches the motors of
which flight controller (FLIGHT-CONTROLLERS.md and docs/service.md give the sources).

`output_verdict(autopilot, version, output)` -> (refusal or None, warnings). The service asks
for AUTOPILOT_VERSION once it hears the flight controller and applies the verdict before it
streams a single setpoint: a deployment whose commands would reach no motor (per-motor
commands to PX4 v1.14, which removed the message) or would fly without side force (attitude
+ thrust to ArduPilot's 6-DoF frame) never gets to OFFBOARD.
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
NAMES = {MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot", MAV_AUTOPILOT_PX4: "PX4"}


def decode_version(flight_sw_version: int) -> tuple[int, int, int]:
    """AUTOPILOT_VERSION.flight_sw_version -> (major, minor, patch): byte 3, 2, 1 (byte 0 is the
    release type), as PX4 (src/lib/version) and ArduPilot (AP_Common/AP_FWVersion) pack it."""
    v = int(flight_sw_version)
    return (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF


def describe(autopilot: int | None, version: tuple | None) -> str:
    name = NAMES.get(autopilot, f"autopilot type {autopilot}" if autopilot is not None else "an unknown autopilot")
    return name if version is None else f"{name} v{version[0]}.{version[1]}.{version[2]}"


def output_verdict(autopilot: int | None, version: tuple | None, output: str) -> tuple[str | None, list[str]]:
    """(reason to refuse or None, warnings) for commanding `autopilot` at `version` with `output`."""
    fc = describe(autopilot, version)
    warnings: list[str] = []
    if autopilot == MAV_AUTOPILOT_PX4:
        if output == "motors":
            if version is not None and version[:2] >= (1, 14):
                return (
                    f"{fc} has no per-motor MAVLink stream (SET_ACTUATOR_CONTROL_TARGET was removed in v1.14): "
                    "nothing would reach the motors; use control.output: attitude_thrust (docs/service.md)",
                    warnings,
                )
            warnings.append(
                f"per-motor commands to {fc}: #139 needs a pass-through mixer, and PX4's own failsafe then "
                "drives motors 1-4 with roll/pitch/yaw/thrust: there is no safe fallback (docs/service.md)"
                + ("" if version is not None else "; the version is unknown, so v1.14+ (no #139 at all) cannot be ruled out")
            )
        elif version is not None and version[:2] < (1, 14):
            warnings.append(f"attitude + 3-D thrust was checked against PX4 v1.14+ sources only; {fc} is older")
        return None, warnings
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        if output == "attitude_thrust":
            return (
                f"{fc}: SET_ATTITUDE_TARGET gives no side force on the 6-DoF frame (input_quaternion is not "
                "implemented for AC_AttitudeControl_Multi_6DoF); use control.output: motors with the Lua bridge "
                "(hexa-offboard fc-setup --fc ardupilot)",
                warnings,
            )
        return None, warnings
    return None, [f"{fc}: no compatibility rules for it; the commands may reach no motor"]


# DO_SET_MODE parameters (param1 base mode, param2, param3) of the mode the companion commands in
# (`offboard`) and of the hand-over modes: PX4 custom main/sub modes (px4_custom_mode.h: OFFBOARD
# 6, AUTO 4, sub LOITER 3, LAND 6); ArduPilot Copter mode numbers (ArduCopter/mode.h: GUIDED 4,
# LOITER 5, LAND 9) in param2.
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
_HANDOVER = {
    (MAV_AUTOPILOT_PX4, "offboard"): (6.0, 0.0),
    (MAV_AUTOPILOT_PX4, "land"): (4.0, 6.0),
    (MAV_AUTOPILOT_PX4, "hold"): (4.0, 3.0),
    (MAV_AUTOPILOT_ARDUPILOTMEGA, "offboard"): (4.0, 0.0),
    (MAV_AUTOPILOT_ARDUPILOTMEGA, "land"): (9.0, 0.0),
    (MAV_AUTOPILOT_ARDUPILOTMEGA, "hold"): (5.0, 0.0),
}


@dataclass(frozen=True)
class HandshakePlan:
    """How the service takes charge of one autopilot's vehicle and gives it back; the state
    machine (service.py) follows it and asks no autopilot questions of its own.

    stream_first   stream idle setpoints before asking for the companion's mode (PX4: OFFBOARD
                   is refused without a setpoint stream), and while the handshake lasts
    takeoff_first  after arming, the autopilot takes off itself (MAV_CMD_NAV_TAKEOFF to the
                   mission's take-off height) and the companion starts from that hover
    force_disarm_landed  after the companion's own landing the disarm carries the force flag
                   (the autopilot's land detector never saw the landing it did not fly)
    """

    name: str
    in_charge: str  # the companion's mode, in the autopilot's words
    stream_first: bool = True
    takeoff_first: bool = False
    force_disarm_landed: bool = False
    takeoff_tolerance_m: float = 0.1  # take-off done: within this (or 10 %) of the height ...
    takeoff_settled_m_s: float = 0.15  # ... and climbing or sinking slower than this

    def takeoff_reached(self, height_m: float, climb_m_s: float, target_m: float) -> bool:
        """The autopilot's take-off has brought the vehicle to the mission's height, settled."""
        tol = max(self.takeoff_tolerance_m, 0.1 * target_m)
        return abs(height_m - target_m) <= tol and abs(climb_m_s) <= self.takeoff_settled_m_s


def handshake_plan(autopilot: int | None) -> HandshakePlan:
    """The plan for an autopilot (PX4's for one without rules of its own)."""
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        from hexa_offboard.autopilots.ardupilot import HANDSHAKE
    else:
        from hexa_offboard.autopilots.px4 import HANDSHAKE
    return HANDSHAKE


def mode_command(autopilot: int | None, name: str) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE params 1-3 for the companion's mode (`offboard`) or a hand-over mode
    (`land` | `hold`); PX4's for an autopilot without rules of its own (the one the simulator and
    most companions speak)."""
    key = (autopilot if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA else MAV_AUTOPILOT_PX4, name)
    main, sub = _HANDOVER[key]
    return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), main, sub
