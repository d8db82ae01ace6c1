"""What the companion needs to know about ArduPilot (Copter 4.5+, FRAME_CLASS 16 with the
hexa-offboard Lua bridge; pure). The sources are in ArduPilot/ardupilot, the reasons in
docs/ardupilot.md ("The service's handshake").

* The companion's mode is GUIDED (custom mode 4), asked for with MAV_CMD_DO_SET_MODE (param1
  MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 4: GCS_Common.cpp _set_mode_common). No setpoint
  stream is needed first, and none is sent: the bridge refuses every packet until ArduPilot
  believes it is flying (require_flying), and once it does, idle (zero) commands would stop the
  motors in the air.
* After arming, ArduPilot takes off itself: GUIDED + MAV_CMD_NAV_TAKEOFF (param7 the height above
  home, metres: handle_MAV_CMD_NAV_TAKEOFF -> Mode::do_user_takeoff). Until a take-off, GUIDED
  stays "landed" (is_disarmed_or_landed -> ground idle, and the 6-DoF mixer outputs 0 at ground
  idle): a bridge engaged on the ground would hand back into zero thrust. The companion's mission
  starts from the hover that take-off ends in.
* After the companion's own landing, ArduPilot's GUIDED still holds its take-off target above
  the vehicle, so its land detector never fires and a plain GCS disarm is refused
  (AP_Arming_Copter::disarm: "do not allow disarm via mavlink if we think we are flying"): the
  disarm after a landing carries the force flag (param2 21196).
"""

from __future__ import annotations

from hexa_offboard.autopilots import HandshakePlan

# ArduCopter/mode.h enum class Number
COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 7: "CIRCLE",
                9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW",
                19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG",
                25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}
FORCE_DISARM = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2 that skips the checks

HANDSHAKE = HandshakePlan(name="ArduPilot", in_charge="GUIDED", stream_first=False, takeoff_first=True, force_disarm_landed=True)
