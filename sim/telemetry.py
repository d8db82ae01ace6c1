"""Telemetry messages from the simulated truth (plus seeded sensor noise), stamped with simulated time.

Conventions on the wire, as PX4 sends them: world NED, body FRD, quaternion (w, x, y, z) FRD->NED
(through hexa_offboard.se3.rot_to_quat only), ODOMETRY velocity in body FRD. The global messages
(GLOBAL_POSITION_INT, GPS_RAW_INT, HOME_POSITION, ALTITUDE, VFR_HUD) place the local NED origin at
`simulator.home` (WGS-84 latitude, longitude, altitude above mean sea level) with PX4's azimuthal
equidistant map projection (lib/geo MapProjection). Each builder's PX4 source: docs/simulator.md
("Telemetry").
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from hexa_offboard.se3 import rot_to_quat

# Earth's field at a mid latitude, NED, gauss (what HIGHRES_IMU's magnetometer reads when level).
MAG_NED = np.array([0.21, 0.0, 0.43])
SEA_LEVEL_HPA = 1013.25
TEMPERATURE_C = 20.0
EARTH_RADIUS = 6371000.0  # m, CONSTANTS_RADIUS_OF_EARTH of PX4's lib/geo
GPS_EPH_M, GPS_EPV_M, GPS_SATELLITES = 0.8, 1.2, 12  # a good 3-D fix (stated, not measured)

SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
)  # no MAV_SYS_STATUS_GEOFENCE: the simulated PX4 has no fence (SYS_STATUS.hpp never fills it)

# HIGHRES_IMU fields_updated: acc, gyro, mag, abs pressure, pressure alt, temperature.
IMU_FIELDS = 0x1FFF & ~0x400  # all but differential pressure

STREAM_IDS = {
    "HEARTBEAT": mav.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": mav.MAVLINK_MSG_ID_SYS_STATUS,
    "EXTENDED_SYS_STATE": mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "ATTITUDE_QUATERNION": mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "LOCAL_POSITION_NED": mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "ODOMETRY": mav.MAVLINK_MSG_ID_ODOMETRY,
    "HIGHRES_IMU": mav.MAVLINK_MSG_ID_HIGHRES_IMU,
    "ACTUATOR_OUTPUT_STATUS": mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
    "ATTITUDE": mav.MAVLINK_MSG_ID_ATTITUDE,
    "GLOBAL_POSITION_INT": mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "GPS_RAW_INT": mav.MAVLINK_MSG_ID_GPS_RAW_INT,
    "HOME_POSITION": mav.MAVLINK_MSG_ID_HOME_POSITION,
    "VFR_HUD": mav.MAVLINK_MSG_ID_VFR_HUD,
    "ALTITUDE": mav.MAVLINK_MSG_ID_ALTITUDE,
    "BATTERY_STATUS": mav.MAVLINK_MSG_ID_BATTERY_STATUS,
    "TIMESYNC": mav.MAVLINK_MSG_ID_TIMESYNC,
}
STREAM_NAMES = {v: k for k, v in STREAM_IDS.items()}


def _ms(t: float) -> int:
    return int(round(t * 1000.0)) & 0xFFFFFFFF  # round: t is a sum of steps, 0.0199999...


def _us(t: float) -> int:
    return int(round(t * 1e6))


def heartbeat(core, m):
    ap = core.autopilot
    return m.heartbeat_encode(ap.MAV_TYPE, ap.MAV_AUTOPILOT, ap.base_mode(), ap.custom_mode, ap.system_status(), 3)


def sys_status(core, m):
    """SYS_STATUS.hpp: the sensors present, enabled and healthy, PREARM_CHECK healthy when the
    current mode could be armed (health_report.can_arm_mode_flags), the pack's voltage (mV),
    current (cA) and remaining charge (%, rounded up)."""
    c = core.counters
    drop = int(10000 * c.rx_lost / max(1, c.rx_lost + c.rx_messages))
    # fillOutComponent: present as the health report has it, healthy unless it reports an error
    # (so an absent GPS still reads healthy), enabled if present
    sensors = SENSORS if core.cfg.global_position else SENSORS & ~mav.MAV_SYS_STATUS_SENSOR_GPS
    health = SENSORS | (mav.MAV_SYS_STATUS_PREARM_CHECK if core.autopilot.prearm_ok(core.time) else 0)
    v = core.vehicle
    current = -1 if math.isnan(v.battery_current) else int(round(v.battery_current * 100.0))
    remaining = -1 if math.isnan(v.battery_remaining) else int(math.ceil(v.battery_remaining))
    return m.sys_status_encode(
        sensors, sensors, health, int(min(1000, core.load * 1000)), _mv(v.battery_voltage), min(current, 32767), remaining,
        min(drop, 10000), min(c.rx_malformed, 65535), 0, 0, 0, 0,
    )


def _mv(volts: float) -> int:
    return 65535 if not math.isfinite(volts) else max(0, min(65534, int(round(volts * 1000.0))))


# -- the global frame: local NED about the configured home ---------------------------------


def local_to_global(home, north: float, east: float) -> tuple[float, float]:
    """PX4's MapProjection::reproject (azimuthal equidistant about `home`): (lat, lon) in degrees."""
    lat0, lon0 = math.radians(home.lat_deg), math.radians(home.lon_deg)
    x, y = north / EARTH_RADIUS, east / EARTH_RADIUS
    c = math.hypot(x, y)
    if c == 0.0:
        return home.lat_deg, home.lon_deg
    sin_c, cos_c = math.sin(c), math.cos(c)
    sin_lat0, cos_lat0 = math.sin(lat0), math.cos(lat0)
    lat = math.asin(cos_c * sin_lat0 + x * sin_c * cos_lat0 / c)
    lon = lon0 + math.atan2(y * sin_c, c * cos_lat0 * cos_c - x * sin_lat0 * sin_c)
    return math.degrees(lat), math.degrees(lon)


def _global(core, p):
    """(lat 1e7, lon 1e7, alt AMSL mm) of a local NED position."""
    home = core.cfg.home
    lat, lon = local_to_global(home, float(p[0]), float(p[1]))
    return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((home.alt_m - float(p[2])) * 1000.0))


def _home_local(core):
    home = getattr(core.autopilot, "home", None)
    return np.zeros(3) if home is None else np.asarray(home, dtype=float)


def _yaw(R) -> float:
    return math.atan2(R[1, 0], R[0, 0])


def attitude(core, m):
    """ATTITUDE: roll, pitch, yaw (ZYX Euler of the FRD->NED rotation) and the body rates."""
    _, R, omega = _measured(core)
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    return m.attitude_encode(_ms(core.time), roll, pitch, _yaw(R), *omega.tolist())


def _noisy_fix(core):
    """(p NED, v NED, (lat, lon, alt)) with the configured position and velocity noise, drawn in
    that order: what both global messages report."""
    s = core.vehicle.state
    n = core.noise
    p = n.vec(s.p, n.noise.position)
    V = n.vec(s.R @ s.v, n.noise.velocity)
    return p, V, _global(core, p)


def global_position_int(core, m):
    """GLOBAL_POSITION_INT.hpp: lat/lon 1e7 deg, alt AMSL and relative to home (mm), NED velocity
    (cm/s), heading (cdeg). Only with a global position (the stream sends on a vehicle_global_position
    update, which the estimator publishes only with one): none indoors."""
    if not core.cfg.global_position:
        return None
    s = core.vehicle.state
    p, V, (lat, lon, alt) = _noisy_fix(core)
    rel = int(round((_home_local(core)[2] - float(p[2])) * 1000.0))
    hdg = int(round(math.degrees(_yaw(s.R)) * 100.0)) % 36000
    vel = [max(-32768, min(32767, int(round(x * 100.0)))) for x in V.tolist()]
    return m.global_position_int_encode(_ms(core.time), lat, lon, alt, rel, *vel, hdg)


def gps_raw_int(core, m):
    """GPS_RAW_INT: a 3-D fix at the vehicle's position (GNSS noise is the configured position
    noise), eph/epv in cm, ground speed (cm/s), course over ground (cdeg); none without a GPS
    (`global_position` false: no sensor_gps to send)."""
    if not core.cfg.global_position:
        return None
    p, V, (lat, lon, alt) = _noisy_fix(core)
    speed = math.hypot(float(V[0]), float(V[1]))
    cog = int(round(math.degrees(math.atan2(float(V[1]), float(V[0]))) * 100.0)) % 36000 if speed > 0.1 else 65535
    return m.gps_raw_int_encode(
        _us(core.time), mav.GPS_FIX_TYPE_3D_FIX, lat, lon, alt, int(GPS_EPH_M * 100), int(GPS_EPV_M * 100),
        int(round(speed * 100.0)), cog, GPS_SATELLITES,
    )


def home_position(core, m):
    """HOME_POSITION.hpp: the home (where the autopilot last set it: boot or arming) in both frames;
    nothing while no home is set (the stream sends only a home with valid_hpos)."""
    if getattr(core.autopilot, "home", None) is None or not core.cfg.global_position:
        return None
    h = _home_local(core)
    lat, lon, alt = _global(core, h)
    return m.home_position_encode(lat, lon, alt, *h.tolist(), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, _us(core.time))


def vfr_hud(core, m):
    """VFR_HUD.hpp on a multicopter without an airspeed sensor: airspeed NaN (no sensor source),
    ground speed, heading (deg), throttle (%; PX4's is |vehicle_thrust_setpoint|, here the mean
    motor command, 0 disarmed), alt AMSL, climb rate."""
    s = core.vehicle.state
    V = s.R @ s.v
    speed = math.hypot(float(V[0]), float(V[1]))
    heading = int(round(math.degrees(_yaw(s.R)))) % 360
    cmds = np.nan_to_num(np.abs(core.vehicle.commands), nan=0.0)
    throttle = min(100, int(round(100.0 * float(np.mean(cmds))))) if core.autopilot.armed else 0
    alt = core.cfg.home.alt_m - float(s.p[2])
    return m.vfr_hud_encode(math.nan, speed, heading, throttle, alt, -float(V[2]))


def altitude(core, m):
    """ALTITUDE.hpp: monotonic and AMSL altitude, local (up), relative to home; no terrain."""
    z = float(core.vehicle.state.p[2])
    amsl = core.cfg.home.alt_m - z
    return m.altitude_encode(_us(core.time), amsl, amsl, -z, _home_local(core)[2] - z, math.nan, math.nan)


def battery_status(core, m):
    """BATTERY_STATUS.hpp from the physics battery: per-cell voltages (mV) of the first cells, the
    rest UINT16_MAX; current (cA), consumed (mAh), energy (hJ), remaining (%); -1 / NaN where the
    battery is not simulated."""
    v = core.vehicle
    cells = int(v.battery_cells)
    per_cell = v.battery_voltage / cells if cells > 0 else math.nan
    volts = [_mv(per_cell)] * min(cells, 10) + [65535] * (10 - min(cells, 10))
    current = -1 if math.isnan(v.battery_current) else int(round(v.battery_current * 100.0))
    consumed = -1 if math.isnan(v.battery_consumed_mah) else int(round(v.battery_consumed_mah))
    energy = -1 if math.isnan(v.battery_energy_j) else int(round(v.battery_energy_j / 100.0))
    remaining = -1 if math.isnan(v.battery_remaining) else int(math.ceil(v.battery_remaining))
    return m.battery_status_encode(
        0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 32767, volts, min(current, 32767), consumed,
        energy, remaining,
    )


def timesync(core, m):
    """The TIMESYNC stream (onboard links): a request, tc1 = 0, ts1 = our time in ns."""
    return m.timesync_encode(0, max(1, int(core.time * 1e9)))


def extended_sys_state(core, m):
    return m.extended_sys_state_encode(mav.MAV_VTOL_STATE_UNDEFINED, core.autopilot.landed_state())


def _measured(core):
    s = core.vehicle.state
    n = core.noise
    R = n.rotation(s.R)
    omega = n.vec(s.omega, n.noise.gyro)
    return s, R, omega


def attitude_quaternion(core, m):
    _, R, omega = _measured(core)
    q = rot_to_quat(R)
    return m.attitude_quaternion_encode(_ms(core.time), *q.tolist(), *omega.tolist(), [0.0, 0.0, 0.0, 0.0])


def local_position_ned(core, m):
    s = core.vehicle.state
    n = core.noise
    p = n.vec(s.p, n.noise.position)
    V = n.vec(s.R @ s.v, n.noise.velocity)
    return m.local_position_ned_encode(_ms(core.time), *p.tolist(), *V.tolist())


def odometry(core, m):
    s, R, omega = _measured(core)
    n = core.noise
    p = n.vec(s.p, n.noise.position)
    v_body = n.vec(s.v, n.noise.velocity)
    q = rot_to_quat(R)
    unknown = [math.nan] + [0.0] * 20  # MAVLink: NaN in the first element = covariance unknown
    return m.odometry_encode(
        _us(core.time), mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD, *p.tolist(), q.tolist(),
        *v_body.tolist(), *omega.tolist(), unknown, unknown, core.odometry_resets,
        mav.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100,
    )


def highres_imu(core, m):
    s = core.vehicle.state
    n = core.noise
    acc = n.vec(core.vehicle.specific_force, n.noise.accel)
    gyro = n.vec(s.omega, n.noise.gyro)
    mag = s.R.T @ MAG_NED
    alt = -float(s.p[2])
    pressure = SEA_LEVEL_HPA * (1.0 - 2.25577e-5 * alt) ** 5.25588  # ISA troposphere
    return m.highres_imu_encode(
        _us(core.time), *acc.tolist(), *gyro.tolist(), *mag.tolist(), pressure, 0.0, alt, TEMPERATURE_C, IMU_FIELDS, 0
    )


def actuator_output_status(core, m):
    v = core.vehicle
    out = [0.0] * 32
    active = 0
    for i, c in enumerate(v.commands[:32]):
        if not math.isnan(c) and not v.failed[i]:
            out[i] = float(c)
            active |= 1 << i
    return m.actuator_output_status_encode(_us(core.time), active, out)


BUILDERS = {
    "HEARTBEAT": heartbeat,
    "SYS_STATUS": sys_status,
    "EXTENDED_SYS_STATE": extended_sys_state,
    "ATTITUDE_QUATERNION": attitude_quaternion,
    "LOCAL_POSITION_NED": local_position_ned,
    "ODOMETRY": odometry,
    "HIGHRES_IMU": highres_imu,
    "ACTUATOR_OUTPUT_STATUS": actuator_output_status,
    "ATTITUDE": attitude,
    "GLOBAL_POSITION_INT": global_position_int,
    "GPS_RAW_INT": gps_raw_int,
    "HOME_POSITION": home_position,
    "VFR_HUD": vfr_hud,
    "ALTITUDE": altitude,
    "BATTERY_STATUS": battery_status,
    "TIMESYNC": timesync,
}

CAPABILITIES = (
    mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mav.MAV_PROTOCOL_CAPABILITY_FTP  # answered: every request gets a NAK (protocol._ftp)
)  # no MISSION_*, no SET_POSITION_TARGET_*: not simulated


def autopilot_version(core, m):
    sysid = core.cfg.system_id
    return m.autopilot_version_encode(
        getattr(core.autopilot, "CAPABILITIES", CAPABILITIES), core.autopilot.FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x48584F4600000000 | sysid, [0] * 18
    )

