"""Profile `ardupilot`: ArduCopter 4.5 with FRAME_CLASS 16 (AP_MotorsMatrix_6DoF_Scripting),
running the scripts `hexa-offboard fc-setup --fc ardupilot` generates in a real Lua 5.4
(sim/ardupilot/scripting.py): the frame script builds the 6-DoF mixer this profile's own
controller uses, the bridge script receives the service's SET_ACTUATOR_CONTROL_TARGET (#139) as
ArduPilot's mavlink_message_t and its SRV_Channels overrides are what the motors get until they
time out. docs/simulator.md ("ardupilot") cites the ArduPilot source of every rule.

* Identity: HEARTBEAT MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_TYPE from the frame script's
  Motors_6DoF:init (6 motors: HEXAROTOR; none: GENERIC, sent as QUADROTOR), base_mode as
  GCS_MAVLINK_Copter::base_mode(), custom_mode the Copter mode number, system_status from
  vehicle_system_status(); AUTOPILOT_VERSION 4.5.7.
* Modes (ArduCopter/mode.h): STABILIZE 0 (boot), GUIDED 4, LOITER 5, RTL 6, LAND 9, BRAKE 17;
  DO_SET_MODE / SET_MODE with the custom-mode flag; NAV_LAND, NAV_RETURN_TO_LAUNCH; GUIDED
  NAV_TAKEOFF. Arming from the GCS with ArduPilot's pre-arm checks that a simulator can model.
* Its own flying: AC_PosControl -> AC_AttitudeControl_Multi_6DoF -> the frame script's mixer
  (sim/autopilots/ardupilot_control.py), run on every main loop (SCHED_LOOP_RATE 400 Hz, rounded
  down to whole physics steps), also underneath the bridge's overrides: its targets and
  integrators are never told what the companion did (the hand-back is from that stale state).
* Land detector (land_detector.cpp), LAND's disarm, DISARM_DELAY, the GCS failsafe.
* Telemetry: every SRn_* stream rate of Copter is 0 (GCS_MAVLink_Parameters.cpp): only
  HEARTBEAT (and STATUSTEXT) until a client asks, with SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM.
"""

from __future__ import annotations

import math
import os

import numpy as np
from pymavlink.dialects.v20 import common as mav

from hexa_offboard.autopilots.ardupilot import COPTER_MODES
from sim.ardupilot.mixer import Mixer6DoF, pwm_from_angle, reversible_actuator, thrust_curve
from sim.ardupilot.scripting import ArduPilotScripting
from sim.autopilots.ardupilot_control import GRAVITY_MSS, AttitudeControl6DoF, PosControl, euler321, lowpass_alpha
from sim.autopilots.base import AutopilotProfile, Notice
from sim.config import STREAM_DEFAULTS_HZ
from sim.params import ParamDef

# ArduCopter/mode.h enum class Number
STABILIZE, ALT_HOLD, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 2, 4, 5, 6, 9, 17
MODE_NAMES = COPTER_MODES
FLOWN = (STABILIZE, GUIDED, LOITER, RTL, LAND, BRAKE)  # the modes this simulator flies
NEEDS_POSITION = (GUIDED, LOITER, RTL, BRAKE)  # Mode::requires_GPS()
AUTOPILOT_MODES = (GUIDED, RTL, LAND, BRAKE)  # Mode::is_autopilot() (BRAKE: inferred)
ARMABLE = (STABILIZE, GUIDED, LOITER)  # Mode::allows_arming (GUIDED: from the GCS)
FORCE_MAGIC = (21196, 2989)  # ARM_DISARM param2 that skips the checks (2989: older code)
MOTOR1_FUNCTION = 33
ESC_PWM = (1000.0, 1500.0, 2000.0)  # the simulated 3D ESCs' calibration (fc-setup's SERVOn range)
LAND_DETECTOR_TRIGGER_SEC, LAND_DETECTOR_MAYBE_TRIGGER_SEC = 1.0, 0.2  # ArduCopter/config.h
LAND_DETECTOR_ACCEL_MAX, LAND_DETECTOR_ACCEL_LPF_CUTOFF = 1.0, 1.0  # m/s^2, Hz
LAND_DETECTOR_VEL_Z_MAX = 1.0  # m/s (descent_rate_low)
LAND_CHECK_LARGE_ANGLE_DEG, LAND_CHECK_ANGLE_ERROR_DEG, LAND_CHECK_ACCEL_MOVING = 15.0, 30.0, 3.0  # land_detector.cpp
FS_GCS_ACTIONS = {1: RTL, 3: RTL, 4: LAND, 5: LAND, 6: RTL, 7: BRAKE}  # SmartRTL / DO_LAND_START not simulated: their fallbacks
OFFICIAL = mav.FIRMWARE_VERSION_TYPE_OFFICIAL
MAV_TYPES = {3: mav.MAV_TYPE_TRICOPTER, 4: mav.MAV_TYPE_QUADROTOR, 6: mav.MAV_TYPE_HEXAROTOR, 8: mav.MAV_TYPE_OCTOROTOR,
             10: mav.MAV_TYPE_DECAROTOR, 12: mav.MAV_TYPE_DODECAROTOR}
# REQUEST_DATA_STREAM groups (GCS_MAVLink_Parameters.cpp STREAM_*_msgs) -> the simulator's streams in them
DATA_STREAMS = {
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS",),
    mav.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
    mav.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mav.MAV_DATA_STREAM_RAW_SENSORS: ("RAW_IMU", "SCALED_PRESSURE"),
    mav.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW", "RC_CHANNELS"),
    mav.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    mav.MAV_DATA_STREAM_EXTRA3: ("BATTERY_STATUS", "SYSTEM_TIME", "VIBRATION"),
}


def _p(name, default, lo, hi, text, integer=False):
    return ParamDef(name, float(default), float(lo), float(hi), text, integer)


def _servo_params():
    out = []
    for n in range(1, 17):
        out += [
            _p(f"SERVO{n}_FUNCTION", 0, -1, 194, f"output {n} function (33..40 Motor1..8)", True),
            _p(f"SERVO{n}_MIN", 1100, 500, 2200, f"us, output {n} minimum", True),
            _p(f"SERVO{n}_TRIM", 1500, 500, 2200, f"us, output {n} trim", True),
            _p(f"SERVO{n}_MAX", 1900, 800, 2200, f"us, output {n} maximum", True),
        ]
    return tuple(out)


# ArduPilot's names and defaults; "(default inferred)" where the default was not read.
PARAMS = (
    _p("FRAME_CLASS", 0, 0, 17, "16: 6DoF scripting (the only class simulated); read at boot", True),
    _p("SCR_ENABLE", 0, 0, 1, "run the Lua scripts; read at boot (default inferred)", True),
    _p("SCR_HEAP_SIZE", 102400, 1024, 1048576, "bytes for all scripts (not enforced here; board default inferred)", True),
    _p("SCR_VM_I_COUNT", 10000, 1000, 1000000, "VM instructions per script run", True),
    _p("SYSID_THISMAV", 1, 1, 255, "this vehicle's system id (the simulator's system_id wins: set to it at boot)", True),
    _p("SYSID_MYGCS", 255, 1, 255, "the ground station whose heartbeats the GCS failsafe watches", True),
    *_servo_params(),
    _p("MOT_PWM_MIN", 1000, 0, 2000, "us, the mixer's PWM range (add_motor copies it to the motor outputs; default inferred)", True),
    _p("MOT_PWM_MAX", 2000, 0, 2000, "us (default inferred)", True),
    _p("MOT_PWM_TYPE", 0, 0, 8, "0 normal PWM (the only type simulated)", True),
    _p("MOT_THST_EXPO", 0.65, -1.0, 1.0, "thrust curve (Thrust_Linearization)"),
    _p("MOT_SPIN_MIN", 0.15, 0.0, 0.3, "one-way motors: bottom of the thrust range"),
    _p("MOT_SPIN_MAX", 0.95, 0.9, 1.0, "top of the output range; reversible motors span +-MOT_SPIN_MAX"),
    _p("MOT_THST_HOVER", 0.35, 0.125, 0.6875, "throttle that holds the weight (MOT_HOVER_LEARN is not simulated: set it)"),
    _p("MOT_HOVER_LEARN", 2, 0, 2, "0 off, 1 learn, 2 learn and save (learning simulated, saving not)", True),
    _p("MOT_YAW_HEADROOM", 200, 0, 1000, "the 6DoF mixer's reversal dead zone x0.001 (default inferred)", True),
    _p("MOT_SPOOL_TIME", 0.5, 0.05, 2.0, "s of spool-down before LAND disarms"),
    _p("DISARM_DELAY", 10, 0, 127, "s landed before the automatic disarm (0: never)", True),
    _p("ARMING_CHECK", 1, 0, 1048575, "pre-arm checks: 1 all, 0 none, else a bitmask (bit 6: RC)", True),
    _p("FS_THR_ENABLE", 1, 0, 7, "RC failsafe; the simulated vehicle has no RC receiver, so non-zero fails the pre-arm check", True),
    _p("FS_THR_VALUE", 975, 910, 1100, "us, throttle PWM below which the RC is lost", True),
    _p("FS_GCS_ENABLE", 0, 0, 7, "GCS failsafe: 0 off, 1 RTL, 3 SmartRTL/RTL, 4 SmartRTL/Land, 5 Land, 6 DO_LAND_START/RTL, 7 Brake/Land", True),
    _p("FS_GCS_TIMEOUT", 5, 2, 120, "s without SYSID_MYGCS heartbeats"),
    _p("FS_OPTIONS", 16, 0, 63, "bit 3 continue landing, bit 4 continue in pilot modes on GCS failsafe", True),
    _p("ANGLE_MAX", 3000, 1000, 8000, "cdeg, lean limit of the position controller's acceleration", True),
    _p("WPNAV_SPEED", 1000, 20, 2000, "cm/s horizontal (RTL's return)"),
    _p("WPNAV_SPEED_UP", 250, 10, 1000, "cm/s climb (take-off, RTL)"),
    _p("WPNAV_SPEED_DN", 150, 10, 500, "cm/s descent"),
    _p("WPNAV_ACCEL", 250, 50, 500, "cm/s^2 horizontal"),
    _p("WPNAV_ACCEL_Z", 100, 50, 500, "cm/s^2 vertical"),
    _p("LAND_SPEED", 50, 30, 200, "cm/s descent below LAND_ALT_LOW", True),
    _p("LAND_SPEED_HIGH", 0, 0, 2500, "cm/s descent above LAND_ALT_LOW (0: WPNAV_SPEED_DN)", True),
    _p("LAND_ALT_LOW", 1000, 100, 10000, "cm", True),
    _p("RTL_ALT", 1500, 200, 300000, "cm above home", True),
    _p("RTL_LOIT_TIME", 5000, 0, 60000, "ms above home before landing", True),
    _p("PSC_POSXY_P", 1.0, 0.5, 2.0, "horizontal position P"),
    _p("PSC_VELXY_P", 2.0, 0.1, 6.0, "horizontal velocity P"),
    _p("PSC_VELXY_I", 1.0, 0.02, 1.0, "horizontal velocity I"),
    _p("PSC_VELXY_D", 0.5, 0.0, 1.0, "horizontal velocity D"),
    _p("PSC_VELXY_IMAX", 1000, 0, 4500, "cm/s^2"),
    _p("PSC_POSZ_P", 1.0, 1.0, 3.0, "altitude P"),
    _p("PSC_VELZ_P", 5.0, 1.0, 8.0, "climb rate P"),
    _p("PSC_ACCZ_P", 0.5, 0.2, 1.5, "vertical acceleration P (throttle x1000 per cm/s^2)"),
    _p("PSC_ACCZ_I", 1.0, 0.0, 3.0, "vertical acceleration I"),
    _p("PSC_ACCZ_D", 0.0, 0.0, 0.4, "vertical acceleration D"),
    _p("PSC_ACCZ_IMAX", 800, 0, 1000, "d% of throttle"),
    _p("ATC_ANG_RLL_P", 4.5, 3.0, 12.0, "roll angle P"),
    _p("ATC_ANG_PIT_P", 4.5, 3.0, 12.0, "pitch angle P"),
    _p("ATC_ANG_YAW_P", 4.5, 3.0, 12.0, "yaw angle P"),
    *(
        _p(f"ATC_RAT_{ax}_{k}", v, 0.0, hi, f"{ax.lower()} rate {k}")
        for ax, gains in (("RLL", (0.135, 0.135, 0.0036, 0.5)), ("PIT", (0.135, 0.135, 0.0036, 0.5)), ("YAW", (0.18, 0.018, 0.0, 0.5)))
        for k, v, hi in zip(("P", "I", "D", "IMAX"), gains, (1.0, 2.0, 0.05, 1.0))
    ),
)


def _esc_command(pwm) -> float:
    """The reversible ESC: 1000..1500..2000 us -> -1..0..1 (NaN: no signal, motor stopped)."""
    if pwm is None:
        return math.nan
    lo, trim, hi = ESC_PWM
    if pwm >= trim:
        return min(1.0, (pwm - trim) / (hi - trim))
    return max(-1.0, (pwm - trim) / (trim - lo))


class _ParamView:
    """The scripting runtime's view of the simulator's parameter table (param:get, add_motor's
    defaults): live, so a PARAM_SET is what the next param:get returns."""

    def __init__(self, table):
        self.table = table

    def get(self, name, default=None):
        return self.table[name] if name in self.table else default

    def __getitem__(self, name):
        return self.table[name]

    def __setitem__(self, name, value):
        self.table.set(name, value)

    def __contains__(self, name):
        return name in self.table

    def setdefault(self, name, value):
        return self.get(name, value)


def _scripts_for(options) -> list:
    """(file name, text) of the scripts on the simulated SD card: a folder's *.lua (sorted, as
    load_all_scripts_in_dir reads them), or what fc-setup generates for this configuration."""
    setting = getattr(options, "ardupilot_scripts", "fc-setup")
    if setting and setting != "fc-setup":
        out = []
        for f in sorted(os.listdir(setting)):
            if f.endswith(".lua") and not f.startswith("."):
                with open(os.path.join(setting, f), encoding="utf-8") as fh:
                    out.append((f, fh.read()))
        return out
    from hexa_offboard.fc_setup import ardupilot as fc

    files = fc.generate(_deployment_or_airframe(options))
    return [(rel.split("/", 1)[1], text) for rel, text in sorted(files.items()) if rel.startswith("scripts/")]


def _deployment_or_airframe(options):
    """The deployment this simulator section belongs to (fc-setup's options from its link and
    control sections), else just the airframe (fc-setup's defaults)."""
    src = getattr(options, "source", "")
    if src and os.path.isfile(src):
        from hexa_offboard.yamlcheck import load_yaml_file

        data = load_yaml_file(src)
        if isinstance(data, dict) and "simulator" in data and "link" in data:
            from hexa_offboard.config import load_deployment

            return load_deployment(src)
    return options.airframe


class ArduCopter(AutopilotProfile):
    name = "ardupilot"
    # AP_FWVersion: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE
    FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | OFFICIAL
    MAV_AUTOPILOT = mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    PARAM_DEFS = PARAMS
    # Copter's SRn_* defaults are all 0 (GCS_MAVLink_Parameters.cpp, APM_BUILD_COPTER_OR_HELI):
    # nothing but the 1 Hz HEARTBEAT until a client asks
    STREAMS_HZ = {name: (1.0 if name == "HEARTBEAT" else 0.0) for name in STREAM_DEFAULTS_HZ}

    @classmethod
    def stream_set(cls, kind: str) -> dict:
        return dict(cls.STREAMS_HZ)  # the GCS link too: a ground station asks (REQUEST_DATA_STREAM)
    LOOP_RATE = 400.0  # SCHED_LOOP_RATE

    def message_interval(self, interval_us: float) -> float:
        """GCS_MAVLINK::set_message_interval (libraries/GCS_MAVLink/GCS_Common.cpp): whole
        milliseconds (under 1000 us 1 ms, over 60 s 60 s), ACCEPTED; set_ap_message_interval
        then applies cap_message_interval, "It can't be greater than 0.8 * SCHED_LOOP_RATE":
        an interval under the loop period / 800 becomes that, truncated to whole milliseconds
        (3 ms at 400 Hz, so no stream above 333 Hz). Read in stored copies of the file; newer
        releases are reported to answer DENIED instead, which was not read."""
        if interval_us < 1000:
            interval_ms = 1
        elif interval_us > 60_000_000:
            interval_ms = 60_000
        else:
            interval_ms = int(interval_us // 1000)
        loop_us = 1e6 / self.LOOP_RATE
        if interval_ms * 800 < loop_us:
            interval_ms = int(loop_us / 800.0)
        return interval_ms * 1e-3

    @classmethod
    def initial_params(cls, airframe) -> dict:
        """What fc-setup's hexa_offboard.param sets for the airframe (its default bridge options)."""
        from hexa_offboard.fc_setup import ardupilot as fc

        names = {d.name for d in PARAMS}
        return {k: float(v) for k, v, _ in fc.parameters(airframe, fc.BridgeOptions()) if k in names}

    def __init__(self, core, options):
        self.core = core
        self.params = p = core.params
        self.options = options
        self.n = core.vehicle.n
        self.notices: list = []
        p.set("SYSID_THISMAV", core.cfg.system_id)
        self.armed = False
        self.mode = STABILIZE
        self.land_complete = True
        self.land_complete_maybe = True
        self.failsafe_gcs = False
        self.home = None
        self.pos = PosControl()
        self.att = AttitudeControl6DoF()
        self._configured = None
        self.mixer = None
        self.limits = None  # the mixer's limit flags of the last loop
        self.throttle_out = 0.0
        self.hover = p["MOT_THST_HOVER"]  # learned in flight (MOT_HOVER_LEARN)
        self.mix_min = True  # attitude_control->is_throttle_mix_min()
        self.spool_unlimited = False
        self._land_count = 0
        self._accel_ef = [0.0, 0.0, 0.0]  # land_accel_ef_filter (1 Hz)
        self._disarm_at = None  # LAND: disarm once spooled down
        self._landed_since = None  # auto_disarm_check
        self._every = max(1, int(math.ceil(1.0 / (self.LOOP_RATE * core.dt) - 1e-9)))
        self.loop_dt = self._every * core.dt
        self._k = 0
        self.task: dict = {}  # the mode's own state
        self.gcs_last_seen = None
        self._next_fs = 0.0
        self._applied = None
        self._outmap = (None, ((), ()))
        self.counts = {"script_messages": 0, "ignored_setpoints": 0}
        self._extra = (-math.inf, {})
        # the scripting runtime, on this vehicle's parameters and outputs
        rt = ArduPilotScripting(
            {}, system_id=core.cfg.system_id, component_id=core.cfg.component_id, loop_rate_hz=self.LOOP_RATE,
            vm_i_count=int(p["SCR_VM_I_COUNT"]), num_gcs=max(1, len(core.links)),
        )
        rt.params = _ParamView(p)
        rt.mode_allowed = lambda mode: self.set_mode(mode, "script")
        self.scripting = rt
        self._chan = {name: i for i, name in enumerate(core.links)}
        self.scripts = []
        if int(p["SCR_ENABLE"]) == 1:
            for name, text in _scripts_for(options):
                rt.load(name, text)
                self.scripts.append(name)
        self.MESSAGE_HANDLERS = {
            "SET_ACTUATOR_CONTROL_TARGET": self._to_scripts,
            "HEARTBEAT": self._heartbeat,
            "REQUEST_DATA_STREAM": self._request_data_stream,
            "SET_ATTITUDE_TARGET": self._ignored,
            "SET_POSITION_TARGET_LOCAL_NED": self._ignored,
        }
        self.COMMANDS = {
            mav.MAV_CMD_NAV_TAKEOFF: self.command_takeoff,
            mav.MAV_CMD_NAV_LAND: lambda prm: self._mode_result(LAND),
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda prm: self._mode_result(RTL),
        }

    # -- identity -------------------------------------------------------------------------
    @property
    def MAV_TYPE(self) -> int:  # noqa: N802 (the heartbeat field's name, as in base.py)
        t = self.scripting.mav_type  # Motors_6DoF:init's _mav_type (GCS_Copter::frame_type)
        return t if t else mav.MAV_TYPE_QUADROTOR  # GENERIC is sent as QUADROTOR

    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, str(self.mode))

    @property
    def custom_mode(self) -> int:
        return self.mode

    @property
    def failsafe(self) -> bool:
        return self.failsafe_gcs

    def base_mode(self) -> int:
        """GCS_MAVLINK_Copter::base_mode(): STABILIZE_ENABLED, GUIDED_ENABLED while the NE position
        controller runs, MANUAL_INPUT_ENABLED, SAFETY_ARMED, CUSTOM_MODE_ENABLED."""
        flags = mav.MAV_MODE_FLAG_STABILIZE_ENABLED | mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.pos.is_active_xy(self.core.time):
            flags |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            flags |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def system_status(self) -> int:
        """vehicle_system_status(): CRITICAL with a failsafe, STANDBY while landed, else ACTIVE."""
        if self.failsafe_gcs:
            return mav.MAV_STATE_CRITICAL
        if self.land_complete:
            return mav.MAV_STATE_STANDBY
        return mav.MAV_STATE_ACTIVE

    def landed_state(self) -> int:
        if self.land_complete:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if self.mode == LAND or (self.mode == RTL and self.task.get("phase") == "land"):
            return mav.MAV_LANDED_STATE_LANDING
        if self.mode == GUIDED and self.task.get("takeoff") and not self.task.get("complete"):
            return mav.MAV_LANDED_STATE_TAKEOFF
        return mav.MAV_LANDED_STATE_IN_AIR

    def snapshot_extra(self) -> dict:
        """For observers (the simulator's Snapshot.autopilot): the bridge's refusal counts and
        state, script errors, the Lua delivery counts (about 25 us of Lua reads)."""
        t, cached = self._extra
        now = self.core.time
        if now == t:
            return cached
        rt = self.scripting
        out = {"mode": self.mode_name, "land_complete": self.land_complete, "script_errors": [e[2] for e in rt.errors],
               "delivery": dict(rt.delivery), "overrides": len(rt.active_overrides(self._now_ms())), "mode_changes": len(rt.mode_changes)}
        if "hexa_offboard_bridge.lua" in rt.scripts:
            try:
                out["bridge"] = rt.bridge_counts()
            except Exception:  # the script stopped before defining its counters
                out["bridge"] = {}
        self._extra = (now, out)
        return out

    # -- messages ---------------------------------------------------------------------------
    def _now_ms(self) -> int:
        return int(round(self.core.time * 1000.0))

    def _to_scripts(self, core, link, msg) -> None:
        """The message as GCS_MAVLINK hands it to scripting (AP_Scripting::handle_message): the
        runtime parses the frame again, routes it and queues the mavlink_message_t bytes."""
        rt = self.scripting
        rt.run_until(self._now_ms())
        rt.deliver(bytes(msg.get_msgbuf()), self._chan.get(link.name, 0))
        self.counts["script_messages"] += 1

    def _ignored(self, core, link, msg) -> None:
        self.counts["ignored_setpoints"] += 1  # GUIDED's attitude/position targets are not simulated

    def _heartbeat(self, core, link, msg) -> None:
        """GCS_MAVLINK::handle_heartbeat: a heartbeat from SYSID_MYGCS is the GCS seen."""
        if msg.get_srcSystem() == int(self.params["SYSID_MYGCS"]):
            self.gcs_last_seen = core.time

    def _request_data_stream(self, core, link, msg) -> None:
        """handle_request_data_stream: the group's rate on this link (0 / stop: off)."""
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        groups = DATA_STREAMS.keys() if msg.req_stream_id == mav.MAV_DATA_STREAM_ALL else [msg.req_stream_id]
        for g in groups:
            for name in DATA_STREAMS.get(g, ()):
                if name in link.interval:
                    link.set_interval(name, 1.0 / rate if rate > 0 else math.inf, core.time)

    # -- commands ---------------------------------------------------------------------------
    def command_arm(self, now: float, param1: float, param2: float) -> int:
        """handle_command_component_arm_disarm -> AP_Arming_Copter arm / disarm."""
        force = int(round(param2)) in FORCE_MAGIC
        if param1 == 1.0:
            if self.armed:
                return mav.MAV_RESULT_ACCEPTED
            why = self._arming_refusal(force)
            if why:
                self.notices.append(Notice(mav.MAV_SEVERITY_CRITICAL, why))
                return mav.MAV_RESULT_FAILED
            self._arm(now)
            return mav.MAV_RESULT_ACCEPTED
        if param1 == 0.0:
            if not self.armed:
                return mav.MAV_RESULT_ACCEPTED
            if not force and not self.land_complete:
                return mav.MAV_RESULT_FAILED  # "do not allow disarm via mavlink if we think we are flying"
            self.disarm()
            return mav.MAV_RESULT_ACCEPTED
        return mav.MAV_RESULT_UNSUPPORTED

    def _arming_refusal(self, force: bool) -> str | None:
        rt = self.scripting
        if not rt.motors_initialised or int(self.params["FRAME_CLASS"]) != 16:
            return "PreArm: check firmware or FRAME_CLASS"  # motor_checks: mandatory
        if self.mode not in ARMABLE:
            return "Arm: Mode not armable"
        if self.mode in NEEDS_POSITION and not self.options.global_position:
            return "PreArm: Need Position Estimate"
        if force:
            return None
        checks = int(self.params["ARMING_CHECK"])
        if rt.errors:
            return "PreArm: Scripting: " + rt.errors[-1][2][:30]
        if checks != 0 and self.failsafe_gcs:
            return "PreArm: GCS failsafe on"  # AP_Arming_Copter.cpp gcs_failsafe_check (in the all-checks chain)
        rc = checks == 1 or checks & 64
        if rc and int(self.params["FS_THR_ENABLE"]) != 0 and 0 < self.params["FS_THR_VALUE"]:
            return "PreArm: Throttle below Failsafe"  # no RC receiver: the throttle input reads 0
        return None

    def _arm(self, now: float) -> None:
        self.armed = True
        v = self.core.vehicle
        self.home = np.array(v.state.p, dtype=float)
        self._landed_since = now
        self.att.reset_rate_integrators()
        self.pos.accel_z.reset()
        self.att.throttle_in = 0.0

    def disarm(self) -> None:
        self.armed = False
        self.spool_unlimited = False
        self._disarm_at = None
        self.task.pop("takeoff", None)
        self.att.reset_rate_integrators()

    def command_set_mode(self, now: float, base_mode: float, main: int, sub: int) -> int:
        """_set_mode_common: only custom modes (param2 the Copter mode number)."""
        if not int(base_mode) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_DENIED
        return self._mode_result(main)

    def set_mode_message(self, now: float, base_mode: int, custom_mode: int) -> int:
        return self.command_set_mode(now, base_mode, custom_mode, 0)

    def _mode_result(self, mode: int) -> int:
        return mav.MAV_RESULT_ACCEPTED if self.set_mode(mode, "gcs") else mav.MAV_RESULT_FAILED

    def set_mode(self, mode: int, why: str = "") -> bool:
        """Copter::set_mode: the same mode is accepted without init; a mode that needs a
        position it has not got, or one this simulator does not fly, is refused."""
        mode = int(mode)
        if mode == self.mode:
            return True
        if mode not in FLOWN:
            self.notices.append(Notice(mav.MAV_SEVERITY_WARNING, f"Mode change to {MODE_NAMES.get(mode, mode)} failed"))
            return False
        if mode in NEEDS_POSITION and not self.options.global_position:
            self.notices.append(Notice(mav.MAV_SEVERITY_WARNING, f"Mode change to {MODE_NAMES[mode]} failed: requires position"))
            return False
        self.mode = mode
        self._init_mode()
        return True

    def command_takeoff(self, prm) -> int:
        """handle_MAV_CMD_NAV_TAKEOFF -> Mode::do_user_takeoff (param7: metres above home):
        armed, landed, a mode with a user take-off (GUIDED here), upwards."""
        alt = prm[6]
        if not (self.armed and self.land_complete and self.mode == GUIDED and math.isfinite(alt) and alt > 0.0):
            return mav.MAV_RESULT_FAILED
        p = self.core.vehicle.state.p
        self.task = {"takeoff": True, "complete": False, "alt_z": float(self.home[2] - alt), "xy": (float(p[0]), float(p[1])),
                     "vz": 0.0, "ramping": True}
        self.spool_unlimited = True
        return mav.MAV_RESULT_ACCEPTED

    # -- the modes ------------------------------------------------------------------------
    def _state(self):
        v = self.core.vehicle
        st = v.state
        R = st.R
        vel = R @ st.v
        return st, R, vel

    def _init_mode(self) -> None:
        """Each mode's init(): the NE targets from the present state; the altitude target only
        if the vertical controller is not running already (ModeLand/ModeLoiter::init: `if
        (!pos_control->is_active_z()) init_z_controller()`), so a running one keeps its stale
        target and integrators; GUIDED re-initialises both (velaccel_control_start)."""
        st, R, vel = self._state()
        now = self.core.time
        pc = self.pos
        hover = self.hover
        self.task = {}
        self._disarm_at = None
        pos = st.p
        if self.mode == GUIDED:
            pc.init_xy(pos, vel)
            pc.init_z(pos[2], vel[2], self.att.throttle_in, hover)
            pc.vel_desired[:] = [0.0, 0.0, 0.0]
            return
        if self.mode in (LOITER, LAND, BRAKE, RTL):
            if self.mode != LAND or self.options.global_position:
                pc.init_xy(pos, vel)
                if self.mode == BRAKE:
                    old = pc.accel_xy_max
                    pc.accel_xy_max = 7.5  # BRAKE_MODE_DECEL_RATE 750 cm/s^2
                    pc.pos_target[0], pc.pos_target[1] = pc.stopping_point_xy(pos, vel)
                    pc.accel_xy_max = old
                else:
                    pc.pos_target[0], pc.pos_target[1] = pc.stopping_point_xy(pos, vel)
                pc.vel_desired[0] = pc.vel_desired[1] = 0.0
            if not pc.is_active_z(now):
                pc.init_z(pos[2], vel[2], self.att.throttle_in, hover)
            pc.vel_desired[2] = 0.0
        if self.mode == RTL:
            self.task = {"phase": "climb", "t": now}

    def _run_mode(self, now: float, st, R, vel, dt: float) -> None:
        """The mode's run(): targets -> controllers -> throttle, thrust vector, attitude target."""
        pc, att = self.pos, self.att
        p = self.params
        hover = self.hover
        yaw = math.atan2(R[1][0], R[0][0])
        heading = self.task.setdefault("heading", yaw)
        mode = self.mode
        landed = self.land_complete
        if not self.armed:
            self._ground_handling(st, vel, dt, heading)
            return
        if mode == STABILIZE:  # no RC: the pilot's throttle is 0, sticks centred (inferred)
            att.level(heading)
            self.throttle_out = att.set_throttle_out(0.0, R)
            self.spool_unlimited = not landed
            return
        if mode == GUIDED:
            tk = self.task
            if tk.get("takeoff"):
                if self._takeoff_run(now, st, R, vel, dt, heading):
                    return
            elif landed:
                self._ground_handling(st, vel, dt, heading)
                return
        elif landed:
            self._ground_handling(st, vel, dt, heading)
            if mode == LAND and self._disarm_at is None:
                self._disarm_at = now + p["MOT_SPOOL_TIME"]  # spooling down to GROUND_IDLE, then disarm
            return
        elif mode == LAND or (mode == RTL and self._rtl_phase(now, st) == "land"):
            self._land_vertical(now, st, dt)
        elif mode == RTL:
            pass  # targets moved by _rtl_phase
        self.spool_unlimited = True
        pc.update_xy(now, st.p, vel, dt)
        accel_up = self._accel_up(R)
        lim = self.limits
        limit = bool(lim is not None and (lim.throttle_lower or lim.throttle_upper))
        thr = pc.update_z(now, st.p[2], vel[2], accel_up, hover, dt, limit)
        att.thrust_vector((pc.accel_target[0], pc.accel_target[1], -GRAVITY_MSS), heading)
        self.throttle_out = att.set_throttle_out(thr, R)

    def _accel_up(self, R) -> float:
        v = self.core.vehicle
        sf = v.specific_force
        a_ned_z = R[2][0] * sf[0] + R[2][1] * sf[1] + R[2][2] * sf[2] + 9.81
        return -a_ned_z

    def _ground_handling(self, st, vel, dt: float, heading: float) -> None:
        """Mode::make_safe_ground_handling: ground idle (the 6DoF mixer outputs 0), targets and
        integrators relaxed to the present (relax_z_controller(0): throttle decays to 0)."""
        pc, att = self.pos, self.att
        self.spool_unlimited = False
        pc.init_xy(st.p, vel)
        if self.mode in NEEDS_POSITION or (self.mode == LAND and self.options.global_position):
            pc.last_xy = self.core.time  # update_xy_controller runs: the NE controller counts as active
        pc.pos_target[2] = float(st.p[2])
        pc.vel_desired[2] = 0.0
        pc.accel_z.reset(-self.hover * 1000.0)
        att.level(heading)
        att.reset_rate_integrators()
        self.throttle_out = att.set_throttle_out(0.0, st.R)

    def _takeoff_run(self, now, st, R, vel, dt, heading) -> bool:
        """GUIDED's TakeOff submode (auto_takeoff): while landed the throttle ramps up (1/TKOFF_SLEW_TIME,
        2 s) until the vehicle accelerates up at half WPNAV_ACCEL_Z or the throttle reaches 90 %;
        then the altitude target climbs at WPNAV_SPEED_UP, accelerating at WPNAV_ACCEL_Z (a
        trapezoid instead of ArduPilot's jerk-limited shaping), the position held where it began."""
        tk, pc, att = self.task, self.pos, self.att
        hover = self.hover
        self.spool_unlimited = True
        if self.land_complete:
            thr = min(1.0, att.throttle_in + dt / 2.0)
            att.level(heading)
            self.throttle_out = att.set_throttle_out(thr, R)
            pc.init_z(st.p[2], vel[2], thr, hover)
            pc.init_xy(st.p, vel)
            pc.last_xy = pc.last_z = now
            if thr >= 0.9 or self._accel_up(R) >= 0.5 * pc.accel_z_max or -vel[2] > 0.1:
                self.land_complete = False
                self.land_complete_maybe = False
                self.notices.append(Notice(mav.MAV_SEVERITY_INFO, "Takeoff"))  # inferred text
            return True
        pc.pos_target[0], pc.pos_target[1] = tk["xy"]
        if not tk["complete"]:
            remaining = pc.pos_target[2] - tk["alt_z"]  # NED: positive while below the target altitude
            vz = tk["vz"]
            v_stop = math.sqrt(max(0.0, 2.0 * pc.accel_z_max * remaining))
            vz = min(pc.speed_up, v_stop, vz + pc.accel_z_max * dt)
            step = min(vz * dt, remaining)
            pc.pos_target[2] -= step
            pc.vel_desired[2] = -vz if step < remaining else 0.0
            tk["vz"] = vz
            if remaining - step <= 1e-4:
                pc.pos_target[2] = tk["alt_z"]
                pc.vel_desired[2] = 0.0
                tk["complete"] = True
        return False

    def _land_vertical(self, now, st, dt) -> None:
        """land_run_vertical_control: descend at LAND_SPEED below LAND_ALT_LOW, else at up to
        LAND_SPEED_HIGH (or WPNAV_SPEED_DN) towards it; the target moves from wherever the
        vertical controller had it (land_at_climb_rate)."""
        p, pc = self.params, self.pos
        height = (self.home[2] - st.p[2]) if self.home is not None else -st.p[2]
        alt_low = max(p["LAND_ALT_LOW"], 100.0) / 100.0
        land = p["LAND_SPEED"] / 100.0
        high = p["LAND_SPEED_HIGH"] / 100.0 if p["LAND_SPEED_HIGH"] > 0 else pc.speed_dn
        high = max(high, land)
        from sim.autopilots.ardupilot_control import sqrt_controller

        climb = sqrt_controller(alt_low - height, pc.pos_z_p, pc.accel_z_max, dt)
        climb = max(-high, min(-land, climb))
        pc.pos_target[2] -= climb * dt
        pc.pos_target[2] = min(pc.pos_target[2], float(st.p[2]) + 1.0)  # keep the target near the vehicle (leash)
        pc.vel_desired[2] = -climb

    def _rtl_phase(self, now, st) -> str:
        """RTL simplified: climb to RTL_ALT above home (or stay higher), fly home at WPNAV_SPEED,
        wait RTL_LOIT_TIME, land (RTL_ALT_FINAL 0)."""
        tk, pc, p = self.task, self.pos, self.params
        home = self.home if self.home is not None else np.zeros(3)
        phase = tk.get("phase", "climb")
        if phase == "climb":
            target_z = min(float(st.p[2]), float(home[2]) - p["RTL_ALT"] / 100.0)
            tk.setdefault("z", target_z)
            pc.pos_target[2] = max(pc.pos_target[2] - pc.speed_up * self.loop_dt, tk["z"])
            if abs(st.p[2] - tk["z"]) < 0.5:
                phase = "return"
        if phase == "return":
            d = np.array([home[0] - pc.pos_target[0], home[1] - pc.pos_target[1]])
            dist = float(np.hypot(*d))
            step = pc.speed_xy * self.loop_dt
            if dist <= step:
                pc.pos_target[0], pc.pos_target[1] = float(home[0]), float(home[1])
                if math.hypot(st.p[0] - home[0], st.p[1] - home[1]) < 2.0:
                    phase, tk["t"] = "loiter", now
            else:
                pc.pos_target[0] += d[0] / dist * step
                pc.pos_target[1] += d[1] / dist * step
        if phase == "loiter" and now - tk["t"] >= p["RTL_LOIT_TIME"] / 1000.0:
            phase = "land"
        tk["phase"] = phase
        return phase

    # -- time -----------------------------------------------------------------------------
    def step(self, now: float) -> None:
        k = self._k
        self._k += 1
        rt = self.scripting
        rt.armed, rt.mode, rt.likely_flying = self.armed, self.mode, not self.land_complete
        now_ms = int(round(now * 1000.0))
        rt.run_until(now_ms)
        if self.mixer is None and rt.motors_initialised:
            self._build_mixer()
        if k % self._every == 0:
            self._main_loop(now)
        self._outputs(now_ms)

    def _build_mixer(self) -> None:
        mf = self.scripting.motor_factors
        order = sorted(mf)
        factors = [[mf[i][a] for a in ("roll", "pitch", "yaw", "throttle", "forward", "right")] for i in order]
        self.mixer = Mixer6DoF(factors, [mf[i]["reversible"] for i in order], self.params["MOT_YAW_HEADROOM"])
        self._motor_nums = order
        self._outmap = (None, ((), ()))

    def _main_loop(self, now: float) -> None:
        p = self.params
        if p.version != self._configured:
            g = {name: p[name] for name in p.names()}
            self.pos.configure(g)
            self.att.configure(g)
            self.hover = p["MOT_THST_HOVER"]
            self._configured = p.version
        dt = self.loop_dt
        st, R, vel = self._state()
        Rl = R.tolist()
        self._failsafe_gcs(now)
        self._run_mode(now, st, Rl, vel.tolist(), dt)
        lim = self.limits
        (roll, pitch, yaw), r_meas, p_meas = self.att.rate_run(Rl, st.omega, dt, bool(lim is not None and lim.rpy))
        self._mix(roll, pitch, yaw, r_meas, p_meas)
        self._land_detector(now, R, vel)
        self._learn_hover(R, vel, dt)
        self._auto_disarm(now)

    def _learn_hover(self, R, vel, dt: float) -> None:
        """Copter::update_throttle_hover (MOT_HOVER_LEARN 1/2): in a level hover of a mode with
        automatic throttle, MOT_THST_HOVER follows ArduPilot's own throttle with a 10 s time constant
        (AP_MOTORS_THST_HOVER_TC); its own throttle, not the bridge's: under an override it learns
        what its stale controller wants. The learned value is the profile's `hover` (not written back
to the parameter, which a PARAM_SET still resets it to)."""
        p = self.params
        if int(p["MOT_HOVER_LEARN"]) == 0 or not self.armed or self.land_complete or self.mode == STABILIZE:
            return
        if self.pos.vel_desired[2] != 0.0 or abs(float(vel[2])) >= 0.6:
            return
        roll, pitch, _ = euler321(R.tolist())
        thr = self.throttle_out
        if thr <= 0.0 or abs(roll) >= math.radians(5.0) or abs(pitch) >= math.radians(5.0):
            return
        hover = self.hover + (thr - self.hover) * (dt / (dt + 10.0))
        self.hover = min(max(hover, 0.125), 0.6875)

    def _mix(self, roll, pitch, yaw, r_meas, p_meas) -> None:
        """output_armed_stabilizing + output_to_motors: SHUT_DOWN / GROUND_IDLE give every motor
        0 ("we don't know which way motors should be spinning"), else the mixer; -> PWM."""
        rt, mixer = self.scripting, self.mixer
        if mixer is None:
            return
        att = self.att
        out, self.limits = mixer.mix(roll, pitch, yaw, self.throttle_out, att.forward, att.lateral, r_meas, p_meas)
        running = self.armed and self.spool_unlimited
        p = self.params
        expo, spin_max, spin_min = p["MOT_THST_EXPO"], p["MOT_SPIN_MAX"], p["MOT_SPIN_MIN"]
        for j, chan, lo, trim, hi in self._output_map()[1]:
            if mixer.reversible[j]:
                a = reversible_actuator(float(out[j]), expo, spin_max) if running else 0.0
                rt.mixer_pwm[chan] = pwm_from_angle(a * 4500.0, lo, trim, hi)
            else:
                a = spin_min + (spin_max - spin_min) * thrust_curve(max(0.0, float(out[j])), expo) if running else 0.0
                rt.mixer_pwm[chan] = int(lo + a * (hi - lo)) if self.armed else int(lo)

    def _output_map(self):
        """(output of each vehicle motor, [(mixer row, output, SERVOn_MIN, TRIM, MAX)]) for the
        present parameters (SERVOn_FUNCTION says which output drives which motor)."""
        p = self.params
        if self._outmap[0] != p.version:
            rt = self.scripting
            chans = [rt.motor_channel(i) for i in range(self.n)]
            rows = []
            for j, num in enumerate(getattr(self, "_motor_nums", ())):
                chan = rt.motor_channel(num)
                if chan is not None:
                    n = chan + 1
                    rows.append((j, chan, p[f"SERVO{n}_MIN"], p[f"SERVO{n}_TRIM"], p[f"SERVO{n}_MAX"]))
            self._outmap = (p.version, (chans, rows))
        return self._outmap[1]

    def _outputs(self, now_ms: int) -> None:
        """What each motor gets: a running override, else the mixer's PWM; through the ESC."""
        rt = self.scripting
        cmds = [_esc_command(None if chan is None else rt.output_pwm(chan, now_ms)) for chan in self._output_map()[0]]
        key = tuple(cmds)
        if key != self._applied:
            self._applied = key
            self.core.vehicle.set_commands(np.array(cmds))

    def _land_detector(self, now: float, R, vel) -> None:
        """update_land_detector / update_throttle_mix (land_detector.cpp)."""
        v = self.core.vehicle
        dt = self.loop_dt
        sf = v.specific_force
        acc = R @ np.asarray(sf) + np.array([0.0, 0.0, 9.81])  # earth-frame kinematic acceleration
        a = lowpass_alpha(LAND_DETECTOR_ACCEL_LPF_CUTOFF, dt)
        self._accel_ef = [f + a * (float(x) - f) for f, x in zip(self._accel_ef, acc)]
        accel_len = math.sqrt(sum(x * x for x in self._accel_ef))
        lim = self.limits
        # throttle mix
        if not self.armed or self.land_complete or self.mode == STABILIZE:
            self.mix_min = True
        else:
            err = math.degrees(math.acos(max(-1.0, min(1.0, R[2, 2]))))
            descent_demanded = self.pos.vel_desired[2] > 0.0
            self.mix_min = not (err > LAND_CHECK_ANGLE_ERROR_DEG or accel_len > LAND_CHECK_ACCEL_MOVING or not descent_demanded)
        if not self.armed:
            self._set_land_complete(True)
        elif self.land_complete:
            taking_off = self.mode == GUIDED and self.task.get("takeoff")
            if not taking_off and self.spool_unlimited and self.throttle_out > max(0.0, self.hover / 2.0):
                self._set_land_complete(False)  # "this should never happen": take-off not detected by the mode
        else:
            at_lower = bool(lim is not None and lim.throttle_lower) and self.mix_min
            if at_lower and accel_len <= LAND_DETECTOR_ACCEL_MAX and abs(float(vel[2])) < LAND_DETECTOR_VEL_Z_MAX:
                self._land_count += 1
                if self._land_count >= LAND_DETECTOR_TRIGGER_SEC * self.LOOP_RATE:
                    self._set_land_complete(True)
            else:
                self._land_count = 0
        self.land_complete_maybe = self.land_complete or self._land_count >= LAND_DETECTOR_MAYBE_TRIGGER_SEC * self.LOOP_RATE

    def _set_land_complete(self, b: bool) -> None:
        if self.land_complete == b:
            return
        self._land_count = 0
        self.land_complete = b
        self._landed_since = self.core.time if b else None

    def _auto_disarm(self, now: float) -> None:
        """motors.cpp auto_disarm_check (DISARM_DELAY s landed with the motors idle) and LAND's
        disarm once the land detector has fired (mode_land.cpp)."""
        if not self.armed:
            return
        if self._disarm_at is not None and now >= self._disarm_at - 1e-9:
            self.disarm()
            return
        delay = self.params["DISARM_DELAY"]
        if not self.land_complete:  # no RC: the throttle input is always "low" (ap.throttle_zero)
            self._landed_since = now
            return
        if delay > 0 and now - self._landed_since >= delay - 1e-9:
            self.disarm()

    def _failsafe_gcs(self, now: float) -> None:
        """failsafe_gcs_check / failsafe_gcs_on_event (events.cpp), checked at 10 Hz (inferred)."""
        if now < self._next_fs:
            return
        self._next_fs = now + 0.1
        p = self.params
        enabled = int(p["FS_GCS_ENABLE"])
        if enabled == 0 or self.gcs_last_seen is None:
            return
        lost = now - self.gcs_last_seen > p["FS_GCS_TIMEOUT"]
        if not lost:
            if self.failsafe_gcs:
                self.failsafe_gcs = False
                self.notices.append(Notice(mav.MAV_SEVERITY_CRITICAL, "GCS Failsafe Cleared"))
            return
        if self.failsafe_gcs:
            return
        self.failsafe_gcs = True
        self.notices.append(Notice(mav.MAV_SEVERITY_CRITICAL, "GCS Failsafe"))
        if not self.armed:
            return
        if self.land_complete:
            self.disarm()
            return
        opts = int(p["FS_OPTIONS"])
        if self.mode == LAND and opts & 8:
            return
        if opts & 16 and self.mode not in AUTOPILOT_MODES:
            return
        action = FS_GCS_ACTIONS.get(enabled)
        if action is not None and not self.set_mode(action, "gcs failsafe"):
            self.set_mode(LAND, "gcs failsafe")
