"""Deployment YAML -> validated, typed, frozen configuration for the offboard service.

Every key is declared once, in the tables below (`hexa_offboard.schema`): its kind, default,
bounds or choices and one doc line. From that declaration come the readers, the unknown-key
check, the record classes (LinkConfig, TelemetryConfig, ...), the state machine's
`MachineConfig` and its defaults, the telemetry decoder's defaults, and the key table of
docs/service.md (`python -m hexa_offboard.config --write`; a test fails when the
committed table differs). Adding a key is one line in its group; a key the state machine uses
says `machine="field_name"`.

A deployment (config/sitl.yaml, config/px4_serial_example.yaml) has the top-level sections
`airframe` (a path relative to the YAML's folder, or an inline airframe), `link`, `telemetry`,
`control`, `handshake`, `mission`, `failsafe`, `verdict`, `logging`; `simulator` belongs to the loopback
simulator and is skipped here. Everything else is checked strictly: an unknown key, a wrong type,
a value out of range, a missing or unreadable file, or an airframe that is not fully actuated is
a ConfigError (exit code 2) naming the file, the key and the reason.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys

import numpy as np

from hexa_offboard.airframe import Airframe, airframe_from_section, load_airframe
from hexa_offboard.errors import AirframeError, ConfigError
from hexa_offboard.mavlink.endpoint import Endpoint, is_loopback, listens_on_every_interface, parse_connection, resolved_host
from hexa_offboard.outputs import OUTPUTS
from hexa_offboard.schema import DocTable, Group, Key, Same
from hexa_offboard.setpoints import SETPOINTS
from hexa_offboard.signing import SIGNING_KEYS, signing_from_section
from hexa_offboard.yamlcheck import Section, load_yaml_file

MIN_CLEARANCE_M = 0.3  # lowest point of a mission above the take-off point
TELEMETRY_SOURCES = ("attitude_position", "odometry")
ACTUATOR_MESSAGES = ("set_actuator_control_target",)  # the one per-motor message there is
REFUSED_ACTUATOR_MESSAGES = {
    "do_set_actuator": "do_set_actuator is not a way to fly: MAV_CMD_DO_SET_ACTUATOR cannot enter or hold OFFBOARD, latches its "
    "values with no timeout and reaches only 'Offboard Actuator Set' outputs, not motors (PX4 "
    "FunctionActuatorSet.hpp); on PX4 v1.14+ use control.output: attitude_thrust (docs/service.md)",
}
TRAJECTORY_TYPES = ("hover", "paper", "waypoints", "contact")
STOP_OR_DESCEND = ("stop", "descend")


# ------------------------------------------------------------------------ custom readers


def _read_airframe(sec: Section, name: str, values: dict, ctx: dict) -> Airframe:
    value = sec.raw(name)
    if isinstance(value, str):
        path = value if os.path.isabs(value) else os.path.join(ctx["base_dir"], value)
        try:
            airframe = load_airframe(path)
        except ConfigError as exc:
            if exc.key is None and exc.source == path:  # the file itself: name the key that points at it
                raise ConfigError(f"{path}: {exc.reason}", source=sec.source, key=name) from None
            raise
    elif isinstance(value, dict):
        airframe = airframe_from_section(Section(value, sec.source, sec.key(name)))
    else:
        raise sec.error(name, "expected a path to an airframe YAML or an airframe mapping")
    try:
        airframe.require_fully_actuated()
    except AirframeError as exc:
        where = f"{exc.source}: " if exc.source and exc.source != sec.source else ""
        raise AirframeError(where + exc.reason, source=sec.source, key=sec.key(name)) from None
    return airframe


def _read_connection(sec: Section, name: str, values: dict, ctx: dict) -> Endpoint:
    return parse_connection(sec.raw(name), source=sec.source, key=sec.key(name))


def _read_signing(sec: Section, name: str, values: dict, ctx: dict):
    return signing_from_section(sec.section(name, {}), ctx["base_dir"])


def _read_gains(sec: Section, name: str, values: dict, ctx: dict):
    from hexa_offboard.control import gains_from_section

    return gains_from_section(sec.section(name))


def _read_attitude(sec: Section, name: str, values: dict, ctx: dict) -> tuple:
    return tuple(math.radians(a) for a in sec.vector(name, 3, [0.0, 0.0, 0.0]))


def _read_points(sec: Section, name: str, values: dict, ctx: dict) -> tuple:
    points = tuple(WAYPOINT.read(w, ctx) for w in sec.list_of_sections(name))
    if not points:
        raise sec.error(name, "the list is empty")
    return points


# ------------------------------------------------------------------------ cross-field checks


def _check_telemetry(v, where, ctx):
    if v["max_state_age_s"] < 1.5 / v["rate_hz"]:
        raise where("max_state_age_s", f"{v['max_state_age_s']:g} s is shorter than 1.5 telemetry periods at {v['rate_hz']:g} Hz: most states would be refused")


def _check_actuator(v, where, ctx):
    from hexa_offboard.mavlink.codec import SACT_CHANNELS

    if ctx["airframe"].n_rotors > SACT_CHANNELS:
        raise where("message", f"{v['message']} carries {SACT_CHANNELS} motors; the airframe has {ctx['airframe'].n_rotors}")


def _check_gains(v, where, ctx):
    from hexa_offboard.gaincheck import check_gains

    report = check_gains(ctx["airframe"], v["gains"], v["rate_hz"], v["gravity_m_s2"])
    if report.refusals:
        raise where("gains", "these gains cannot fly this airframe: " + "; ".join(report.refusals) + " (hexa-offboard check shows the figures)")


def _check_waypoint(v, where, ctx):
    if -v["position_m"][2] < MIN_CLEARANCE_M:
        raise where("position_m", f"must be at least {MIN_CLEARANCE_M} m above the take-off point (NED: z <= -{MIN_CLEARANCE_M})")


def _check_contact(v, where, ctx):
    if ctx["control"].output != "motors":
        raise where("type", "a contact mission flies control.output: motors (px4-1.13 #139 or the ArduPilot bridge): the "
                    "wrench observer needs the torque the rotors apply, which PX4 v1.14's own rate loop decides on the "
                    "attitude_thrust path (docs/interaction.md, \"Which output\")")
    n = np.array(v["surface_normal"])
    if not np.linalg.norm(n) > 1e-9:
        raise where("surface_normal", "must be a non-zero vector")
    n = n / np.linalg.norm(n)
    if n[2] > 0.0:
        raise where("surface_normal", "points down (NED +z): the tool would push up into a ceiling, which this mission does not fly")
    from hexa_offboard.mission import contact_poses

    stand = contact_poses(v["surface_point_m"], n, v["attitude_deg"], v["standoff_m"], ctx["control"].interaction.tool_tip_m)
    if -stand[2, 3] < MIN_CLEARANCE_M:
        raise where("surface_point_m", f"the stand-off pose is {-stand[2, 3]:.2f} m above the take-off point: it must be at least {MIN_CLEARANCE_M} m up")


def _check_trajectory(v, where, ctx):
    if v["type"] == "contact":
        return _check_contact(v, where, ctx)
    if v["type"] != "paper":
        return
    duration, ramp, radius, height = v["duration_s"], v["ramp_s"], v["radius_m"], ctx["takeoff.height_m"]
    if 2.0 * ramp > duration:
        raise where("ramp_s", f"two ramps ({2 * ramp:g} s) do not fit in duration_s {duration:g}")
    if height - radius < MIN_CLEARANCE_M:
        # the paper's circle climbs and sinks by r_d about the start point
        raise where("radius_m", f"the path goes {radius:g} m below the start; with mission.takeoff.height_m {height:g} it would pass within {MIN_CLEARANCE_M} m of the ground")


def _check_failsafe(v, where, ctx):
    max_age = ctx["telemetry"].max_state_age_s
    if v["telemetry_timeout_s"] <= max_age:
        raise where("telemetry_timeout_s", f"must be longer than telemetry.max_state_age_s ({max_age:g} s)")
    if v["telemetry_lost_s"] < v["telemetry_timeout_s"]:
        raise where("telemetry_lost_s", f"must be at least telemetry_timeout_s ({v['telemetry_timeout_s']:g} s)")


# ------------------------------------------------------------------------ the declaration

WAYPOINT = Group("Waypoint", "points", (
    Key.vector("position_m", 3, field="position", doc="NED offset from the take-off point, m (at least 0.3 m up)"),
    Key.custom("attitude_deg", _read_attitude, [0.0, 0.0, 0.0], field="attitude", shown_type="3 numbers", doc="roll, pitch, yaw (deg; NED, ZYX); the record holds radians"),
    Key.number("transit_s", gt=0.0, le=600.0, doc="time to reach it from the previous pose"),
    Key.number("hold_s", 0.0, ge=0.0, le=3600.0, doc="time held there"),
), checks=(_check_waypoint,))

LINK = Group("LinkConfig", "link", (
    Key.custom("connection", _read_connection, field="endpoint", shown_type="string", doc="`udpin:HOST:PORT` (listen; replies go to the FC's address), `udpout:HOST:PORT`, `tcp:HOST:PORT` (reconnects), `DEVICE,BAUD` (serial, raw termios: no pyserial needed)"),
    Key.integer("system_id", 1, ge=1, le=255, doc="our system id"),
    Key.integer("component_id", 191, ge=1, le=255, doc="our component id (MAV_COMP_ID_ONBOARD_COMPUTER)"),
    Key.id("fc_system_id", 1, doc="the flight controller's system id; null = the first autopilot heard. Everything from other ids is ignored (counted `foreign`)"),
    Key.integer("fc_component_id", 1, ge=1, le=255, doc="the flight controller's component id"),
    Key.number("fc_timeout_s", 10.0, gt=0.0, le=3600.0, machine="fc_timeout_s", doc="first heartbeat, and first usable telemetry after it, must arrive within this"),
    Key.number("heartbeat_timeout_s", 3.0, ge=1.5, le=60.0, machine="heartbeat_timeout_s", doc="heartbeats missing this long: FC lost"),
    Key.custom("signing", _read_signing, None, items=SIGNING_KEYS, shown_default="off", shown_type="section", doc="MAVLink 2 signing (hexa_offboard/signing.py): the keys below"),
))

TELEMETRY = Group("TelemetryConfig", "telemetry", (
    Key.string("source", "attitude_position", choices=TELEMETRY_SOURCES, doc="ATTITUDE_QUATERNION + LOCAL_POSITION_NED, or ODOMETRY (pose frame LOCAL_NED/LOCAL_FRD, velocity frame BODY_FRD (PX4) or LOCAL_NED)"),
    Key.number("rate_hz", 250.0, ge=10.0, le=1000.0, doc="asked for with MAV_CMD_SET_MESSAGE_INTERVAL"),
    Key.boolean("request_rates", True, doc="false: use the FC's configured rates"),
    Key.number("max_state_age_s", 0.05, gt=0.0, le=1.0, machine="max_state_age_s", doc="never command from an older state (must be >= 1.5 telemetry periods)"),
    Key.number("max_skew_s", 0.05, gt=0.0, le=1.0, doc="attitude and position further apart than this are not combined"),
), checks=(_check_telemetry,))

ACTUATOR = Group("ActuatorConfig", "actuator", (
    Key.string("message", "set_actuator_control_target", choices=ACTUATOR_MESSAGES, refused=REFUSED_ACTUATOR_MESSAGES, doc="the per-motor message of control.output motors (#139: PX4 <= 1.13 pass-through mixer, or the ArduPilot Lua bridge); `do_set_actuator` is refused with the reason"),
    Key.integer("group", 0, ge=0, le=255, doc="SET_ACTUATOR_CONTROL_TARGET.group_mlx"),
    Key.id("target_system", None, shown_default="the FC's", doc="where the actuator messages go"),
    Key.id("target_component", None, shown_default="the FC's", doc="where the actuator messages go"),
), checks=(_check_actuator,))

ATTITUDE_THRUST = Group("AttitudeThrustConfig", "attitude_thrust", (
    Key.boolean("lead", True, doc="lead the attitude setpoint by the reference's rate over PX4's P gain, so PX4's attitude loop (which takes no roll/pitch rate feed-forward) does not lag a turning reference"),
    Key.vector("attitude_p", 3, [6.5, 6.5, 2.8], gt=0.0, le=50.0, doc="PX4's MC_ROLL_P, MC_PITCH_P, MC_YAW_P on the flight controller (fc-setup writes these), rad/s per rad"),
    Key.vector("rate_max_deg_s", 3, [220.0, 220.0, 200.0], gt=0.0, le=1800.0, doc="PX4's MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX (fc-setup writes these); check warns when the mission turns faster"),
))

INTERACTION = Group("InteractionConfig", "interaction", (
    Key.vector("tool_tip_m", 3, [0.0, 0.0, 0.0], doc="the tool tip, body FRD, m: the point that touches the surface"),
    Key.number("observer_bandwidth_rad_s", 25.0, gt=0.0, le=200.0, doc="K of the momentum observer: the estimate is the external wrench through 1/(1 + s/K)"),
    Key.number("motor_time_constant_s", 0.02, ge=0.0, le=1.0, doc="the motors' first-order lag the observer models (the simulator's motor_time_constant: by default the airframe's hardware.motor.time_constant)"),
    Key.number("admittance_damping_n_s_m", 6.0, gt=0.0, le=1000.0, doc="D_a: the reference moves along the normal at (F_est - F_ref) / D_a"),
    Key.number("approach_speed_m_s", 0.05, gt=0.0, le=1.0, doc="speed of the tool tip towards the surface from the stand-off pose; also the admittance's speed limit"),
    Key.number("force_ramp_s", 1.0, gt=0.0, le=60.0, doc="the force reference rises (and falls) over this, minimum jerk"),
    Key.number("force_limit_n", 5.0, gt=0.0, le=50.0, doc="the largest normal force ever commanded"),
    Key.number("torque_limit_nm", 1.5, gt=0.0, le=50.0, doc="the largest external-torque compensation"),
    Key.number("detect_n", 0.5, gt=0.0, le=50.0, doc="contact: the estimated normal force above this ..."),
    Key.number("detect_s", 0.02, ge=0.0, le=5.0, doc="... for this long"),
    Key.number("lost_n", 0.4, gt=0.0, le=50.0, doc="contact lost: the estimated normal force below this ..."),
    Key.number("lost_s", 0.04, ge=0.0, le=5.0, doc="... for this long (after the force ramp): feed-forward dropped, retreat to the stand-off pose"),
    Key.number("retreat_s", 1.5, gt=0.0, le=60.0, doc="the retreat to the stand-off pose takes this"),
    Key.number("max_travel_m", 0.5, gt=0.0, le=5.0, doc="the approach gives up after this travel without contact"),
))

CONTROL = Group("ControlConfig", "control", (
    Key.number("rate_hz", 250.0, ge=10.0, le=1000.0, doc="the fixed control rate"),
    Key.custom("gains", _read_gains, shown_type="section", doc="`kp1` (number, 3 diagonal values or 3x3), `kp2` > 0, `kd` (6 diagonal values or 6x6 on [omega_e; v_e]); all required"),
    Key.number("gravity_m_s2", 9.81, gt=0.0, le=30.0, field="gravity", doc="along NED +z"),
    ACTUATOR,
    ATTITUDE_THRUST,
    INTERACTION,
    Key.string("output", "motors", choices=OUTPUTS, machine="output", doc="what a control step becomes on the wire (hexa_offboard/outputs.py): per-motor commands, or attitude + 3-D thrust_body (PX4 v1.14+); checked against the flight controller's firmware before any setpoint"),
    Key.integer("cpu_wake_latency_us", None, ge=0, le=1_000_000, doc="while the service runs, hold this Linux PM QoS request on /dev/cpu_dma_latency: no CPU enters an idle state slower to leave (hexa_offboard/cpulatency.py; 0: idle CPUs poll). Less CPU a tick, more power; needs write access to the node, flies without it otherwise; null: no request"),
), checks=(_check_gains,))

HANDSHAKE = Group("HandshakeConfig", "handshake", (
    Key.boolean("auto_offboard", False, machine="auto_offboard", doc="ask for OFFBOARD ourselves (simulator only)"),
    Key.boolean("auto_arm", False, machine="auto_arm", doc="arm ourselves (simulator only)"),
    Key.number("stream_before_offboard_s", 1.0, ge=0.5, le=60.0, machine="stream_before_offboard_s", doc="idle setpoints streamed before asking for OFFBOARD"),
    Key.number("retry_s", 0.5, gt=0.0, le=10.0, machine="handshake_retry_s", doc="period of the OFFBOARD and arm requests"),
    Key.number("timeout_s", 10.0, gt=0.0, le=600.0, machine="handshake_timeout_s", doc="how long OFFBOARD and arming may take"),
    Key.boolean("disarm_when_done", Same("auto_arm"), machine="disarm_when_done", doc="disarm after landing"),
))

TRAJECTORY = Group("TrajectoryConfig", "trajectory", (
    Key.string("type", "hover", choices=TRAJECTORY_TYPES, doc="hold the start pose, the paper's Section V reference, or waypoints"),
    Key.number("duration_s", 10.0, gt=0.0, le=3600.0, when=("type", ("hover", "paper")), off=0.0, doc="length (paper: including both ramps)"),
    Key.number("ramp_s", 2.0, gt=0.0, le=60.0, when=("type", ("paper",)), off=0.0, doc="speed ramps at both ends"),
    Key.number("radius_m", 1.0, gt=0.0, le=50.0, when=("type", ("paper",)), off=0.0, doc="r_d; the path dips radius_m below the start, which must stay 0.3 m above the ground"),
    Key.number("omega_rad_s", 0.6, gt=0.0, le=10.0, when=("type", ("paper",)), off=0.0, doc="w_d"),
    Key.number("attitude_scale", 1.0, gt=0.0, le=10.0, when=("type", ("paper",)), off=0.0, doc="scale of d(omega_D)/dt"),
    Key.custom("points", _read_points, when=("type", ("waypoints",)), off=(), field="waypoints", items=WAYPOINT, many=True, shown_type="list", doc="the waypoints, each reached by a pose transition and held"),
    Key.vector("surface_point_m", 3, when=("type", ("contact",)), off=(0.0, 0.0, 0.0), doc="contact: a point on the surface, NED offset from the take-off point, m"),
    Key.vector("surface_normal", 3, when=("type", ("contact",)), off=(0.0, 0.0, -1.0), doc="contact: the surface's normal out of it (towards the vehicle), NED; normalised"),
    Key.custom("attitude_deg", _read_attitude, [0.0, 0.0, 0.0], when=("type", ("contact",)), off=(0.0, 0.0, 0.0), field="attitude", shown_type="3 numbers", doc="contact: roll, pitch, yaw (deg; NED, ZYX) held from the approach to the retract"),
    Key.number("standoff_m", 0.15, gt=0.0, le=5.0, when=("type", ("contact",)), off=0.0, doc="contact: the tool tip's distance from the surface where the approach starts (the last free-flight pose)"),
    Key.number("transit_s", 4.0, gt=0.0, le=600.0, when=("type", ("contact",)), off=0.0, doc="contact: time from the start pose to the stand-off pose"),
    Key.number("force_n", 2.0, gt=0.0, le=50.0, when=("type", ("contact",)), off=0.0, doc="contact: the normal force to hold, N (clipped to control.interaction.force_limit_n)"),
    Key.number("hold_s", 5.0, gt=0.0, le=3600.0, when=("type", ("contact",)), off=0.0, doc="contact: how long the force is held once reached (after force_ramp_s)"),
    Key.number("retract_s", 3.0, gt=0.0, le=600.0, when=("type", ("contact",)), off=0.0, doc="contact: time from the stand-off pose back to the start pose"),
), checks=(_check_trajectory,))

MISSION = Group("MissionConfig", "mission", (
    Key.number("takeoff.height_m", 1.5, ge=MIN_CLEARANCE_M, le=100.0, field="takeoff_height_m", machine="takeoff_height_m", doc="take-off to this height above the take-off point (ArduPilot: its own NAV_TAKEOFF climbs there)"),
    Key.number("takeoff.duration_s", 3.0, gt=0.0, le=120.0, field="takeoff_duration_s", doc="in this time (minimum jerk)"),
    TRAJECTORY,
    Key.number("land.stop_s", 1.5, gt=0.0, le=30.0, field="stop_s", doc="an interrupted mission slows to rest over this"),
    Key.number("land.level_s", 2.0, gt=0.0, le=30.0, field="level_s", doc="the attitude levels in this"),
    Key.number("land.speed_m_s", 0.5, gt=0.0, le=5.0, field="land_speed_m_s", doc="peak descent speed"),
    Key.number("land.sink_m", 0.1, ge=0.0, le=1.0, field="sink_m", doc="the landing reference ends this far below the take-off point"),
    Key.number("land.settle_s", 1.0, ge=0.0, le=30.0, field="settle_s", doc="landed once within the tolerance for this long"),
    Key.number("land.touchdown_tolerance_m", 0.08, gt=0.0, le=1.0, field="touchdown_tolerance_m", doc="of the take-off height"),
))

FAILSAFE = Group("FailsafeConfig", "failsafe", (
    Key.number("telemetry_timeout_s", 0.5, gt=0.0, le=60.0, machine="telemetry_timeout_s", doc="no telemetry this long: the on_telemetry_loss action (> max_state_age_s)"),
    Key.number("telemetry_lost_s", 2.0, gt=0.0, le=600.0, machine="telemetry_lost_s", doc="a descent gives up after this (>= telemetry_timeout_s)"),
    Key.string("on_telemetry_loss", "stop", choices=STOP_OR_DESCEND, machine="on_telemetry_loss", doc="stop streaming, or fly a controlled descent"),
    Key.string("on_fc_lost", "stop", choices=STOP_OR_DESCEND, machine="on_fc_lost", doc="the same when the heartbeat is lost"),
    Key.string("on_signal", "land", choices=("land", "stop"), machine="on_signal", doc="SIGINT/SIGTERM: land first, or stop streaming"),
    Key.number("land_timeout_s", 30.0, gt=0.0, le=3600.0, machine="land_timeout_s", doc="a landing that does not finish: stop streaming, exit 1"),
    Key.string("handover", "land", choices=("land", "hold"), machine="handover", doc="stopping while flying, the service asks the flight controller for this mode (PX4 AUTO.LAND / AUTO.LOITER, ArduPilot LAND / LOITER) until its heartbeat shows it, instead of going silent"),
    Key.number("handover_timeout_s", 3.0, gt=0.0, le=60.0, machine="handover_timeout_s", doc="how long to ask for the hand-over mode, or for a disarm after landing or after a failed handshake"),
    Key.number("landed_disarm_wait_s", 1.0, gt=0.0, le=60.0, machine="landed_disarm_wait_s", doc="landed, but still armed this long after the disarm request (or the disarm refused): hand over to LAND as well, whose own landing disarms"),
), checks=(_check_failsafe,))

def _check_verdict(v, where, ctx):
    speed = ctx["mission"].land_speed_m_s
    if speed >= v["max_touchdown_speed_m_s"]:
        raise where("max_touchdown_speed_m_s", f"{v['max_touchdown_speed_m_s']:g} m/s is not above mission.land.speed_m_s ({speed:g} m/s): every landing would be judged hard")


VERDICT = Group("VerdictConfig", "verdict", (
    Key.number("max_position_error_m", 1.0, gt=0.0, le=1000.0, doc="a controlled tick further than this from the reference makes the flight not ok (exit 1)"),
    Key.number("max_attitude_error_deg", 30.0, gt=0.0, le=180.0, doc="the same for the attitude error"),
    Key.number("max_saturated_fraction", 0.25, ge=0.0, le=1.0, doc="the share of controlled ticks with a rotor at its thrust limit above which the flight is not ok"),
    Key.number("max_touchdown_speed_m_s", 1.0, gt=0.0, le=20.0, doc="downward speed (the flight controller's estimate) at the first contact with the take-off height; above mission.land.speed_m_s"),
), checks=(_check_verdict,))

LOGGING = Group("LoggingConfig", "logging", (
    Key.string("dir", "logs", nonempty=True, doc="relative to the working directory"),
    Key.boolean("flight_log", True, doc="write flight.csv"),
    Key.boolean("tlog", True, doc="write flight.tlog"),
    Key.number("flush_interval_s", 0.2, gt=0.0, le=60.0, doc="files are flushed this often"),
    Key.number("status_interval_s", 1.0, gt=0.0, le=3600.0, doc="the status line is printed this often"),
))

DEPLOYMENT = Group("Deployment", "", (
    Key.custom("airframe", _read_airframe, shown_type="path or mapping", doc="path (relative to the YAML's folder) or inline airframe; must be fully actuated (rank 6)"),
    Key.ignored("simulator", "the simulator's (docs/simulator.md); `check` validates it with the simulator's reader"),
    LINK, TELEMETRY, CONTROL, HANDSHAKE, MISSION, SETPOINTS, FAILSAFE, VERDICT, LOGGING,
), extra=(("source", str, dataclasses.MISSING),))

DEFAULTS = DEPLOYMENT.defaults()  # dotted key -> default, for the modules that need one

LinkConfig, TelemetryConfig, ActuatorConfig, ControlConfig = LINK.record, TELEMETRY.record, ACTUATOR.record, CONTROL.record
AttitudeThrustConfig, InteractionConfig = ATTITUDE_THRUST.record, INTERACTION.record
HandshakeConfig, TrajectoryConfig, MissionConfig, Waypoint = HANDSHAKE.record, TRAJECTORY.record, MISSION.record, WAYPOINT.record
FailsafeConfig, VerdictConfig, LoggingConfig, Deployment = FAILSAFE.record, VERDICT.record, LOGGING.record, DEPLOYMENT.record
for _group in (WAYPOINT, LINK, TELEMETRY, ACTUATOR, ATTITUDE_THRUST, CONTROL, HANDSHAKE, TRAJECTORY, MISSION, FAILSAFE, VERDICT, LOGGING, DEPLOYMENT):
    _group.record.__module__ = __name__


def _machine_keys():
    """(field, dotted key, attribute path in a Deployment) of every key marked `machine=`."""
    return [(k.machine, path, attrs) for path, k, attrs in DEPLOYMENT.keys() if isinstance(k, Key) and k.machine]


# The state machine's view of a deployment: one field per `machine=` key, the same defaults,
# plus `intervals`, the (message id, Hz) requests machine_config() derives from `telemetry`, and
# `version_wait_s`, how long the machine waits for AUTOPILOT_VERSION (no key sets it).
MachineConfig = dataclasses.make_dataclass(
    "MachineConfig",
    [(name, type(DEFAULTS[path]), dataclasses.field(default=DEFAULTS[path])) for name, path, _ in _machine_keys()]
    + [("intervals", tuple, dataclasses.field(default=())),
       # not deployment keys: the machine's own constant, and what machine_config() derives
       ("version_wait_s", float, dataclasses.field(default=3.0))],  # AUTOPILOT_VERSION wait, then go on
    frozen=True,
)
MachineConfig.__module__ = __name__


# --------------------------------------------------------------------------------- load


def load_deployment(path) -> Deployment:
    path = os.fspath(path)
    top = Section(load_yaml_file(path), path)
    return DEPLOYMENT.read(top, {"base_dir": os.path.dirname(os.path.abspath(path))}, source=path)


def machine_config(d: Deployment) -> MachineConfig:
    """The state machine's view of a deployment (every `machine=` key, by its declaration)."""
    from hexa_offboard.mavlink.codec import telemetry_message_ids

    values = {}
    for name, _, attrs in _machine_keys():
        v = d
        for a in attrs:
            v = getattr(v, a)
        values[name] = v
    intervals = ()
    if d.telemetry.request_rates:
        intervals = tuple((mid, d.telemetry.rate_hz) for mid in telemetry_message_ids(d.telemetry.source))
    return MachineConfig(**values, intervals=intervals)


def link_warnings(dep) -> list[str]:
    """What `check` and `run` both say about the link (judged on the resolved address)."""

    ep = dep.link.endpoint
    out = []
    if (dep.handshake.auto_offboard or dep.handshake.auto_arm) and not is_loopback(ep):
        out.append("handshake.auto_offboard/auto_arm are on for a link that is not loopback: on a real vehicle keep them off and let the pilot switch")
    if dep.setpoints.enabled:
        host = dep.setpoints.listen.rsplit(":", 1)[0].strip("[]")
        if host not in ("127.0.0.1", "::1", "localhost"):
            out.append(f"setpoints.listen {dep.setpoints.listen} is not loopback: any host that reaches it can steer the vehicle")
    if listens_on_every_interface(ep):
        out.append(
            f"link {ep.text} listens on every interface (it resolves to {resolved_host(ep)}): anyone on any network "
            "the companion is on can reach the service; bind to the flight controller's interface only (docs/deploy.md)"
        )
    return out


def gravity_vector(d: Deployment) -> np.ndarray:
    return np.array([0.0, 0.0, d.control.gravity])


# --------------------------------------------------------------------------------- docs

DOC_TABLE = DocTable(
    DEPLOYMENT,
    os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "service.md"),
    "<!-- BEGIN deployment keys: generated by `python -m hexa_offboard.config --write` -->",
    "<!-- END deployment keys -->",
)

if __name__ == "__main__":
    sys.exit(DOC_TABLE.main(sys.argv[1:], "python -m hexa_offboard.config"))
