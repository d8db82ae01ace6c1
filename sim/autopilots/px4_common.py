"""What the simulated PX4 v1.13 and v1.14 share: custom modes, the commander's arming and mode
rules, the offboard stream bookkeeping, the land detector, the HEARTBEAT fields, and PX4's own
flight controller (flight task -> PositionControl -> thrustToAttitude -> AttitudeControl ->
RateControl, each at its own rate). The two profiles differ in what they accept from a companion,
in how the offboard loss is handled and in what stands between the rate controller and the motors
(v1.14: the control allocator; v1.13: the group-0 pass-through mixer). Every rule cites its PX4
source in docs/simulator.md.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from hexa_offboard.mavlink.codec import decode_attitude_target
from hexa_offboard.se3 import quat_from_rot_flat, rot_to_quat
from sim.autopilots.base import AutopilotProfile, Notice
from sim.autopilots.px4_control import (
    AttitudeControl,
    PositionControl,
    RateControl,
    thrust_to_attitude,
    yaw_of,
)
from sim.params import ParamDef

# px4_custom_mode.h: main modes and AUTO sub modes.
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED, MAIN_RATTITUDE = range(1, 9)
SUB_AUTO_READY, SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_MISSION, SUB_AUTO_RTL, SUB_AUTO_LAND = range(1, 7)

# Navigation states the simulator flies (vehicle_status NAVIGATION_STATE_*), as (main, sub).
OFFBOARD = (MAIN_OFFBOARD, 0)
LOITER = (MAIN_AUTO, SUB_AUTO_LOITER)
LAND = (MAIN_AUTO, SUB_AUTO_LAND)
RTL = (MAIN_AUTO, SUB_AUTO_RTL)
POSCTL = (MAIN_POSCTL, 0)
ALTCTL = (MAIN_ALTCTL, 0)
STAB = (MAIN_STABILIZED, 0)
TERMINATION = ("termination",)  # reports MANUAL (1) as its custom mode (HEARTBEAT.hpp)
DESCEND = ("descend",)  # reports AUTO.LAND (4/6)
MANUAL_MODES = {(MAIN_MANUAL, 0), ALTCTL, POSCTL, (MAIN_ACRO, 0), STAB, (MAIN_RATTITUDE, 0)}

MODE_NAMES = {
    (MAIN_MANUAL, 0): "MANUAL", ALTCTL: "ALTCTL", POSCTL: "POSCTL", STAB: "STABILIZED",
    LOITER: "AUTO.LOITER", LAND: "AUTO.LAND", RTL: "AUTO.RTL", OFFBOARD: "OFFBOARD",
    TERMINATION: "TERMINATION", DESCEND: "DESCEND",
}  # fmt: skip

# mavlink_main.cpp configure_streams_to_default, the streams the simulator has (read in a copy
# of the v1.13 era, the switch with ACTUATOR_CONTROL_TARGET0, and in main's tables of 2026):
# MAVLINK_MODE_ONBOARD (a companion's link) and MAVLINK_MODE_NORMAL (a ground station's). PX4
# sends GPS_RAW_INT on the onboard link at unlimited_rate, i.e. on every GPS update: GPS_HZ
# here (unverified). HEARTBEAT is not a configured stream (PX4 sends it at 1 Hz on every link);
# ACTUATOR_OUTPUT_STATUS is the simulator's addition (PX4 has the stream, off by default).
GPS_HZ = 5.0
PX4_STREAMS = {
    "onboard": {
        "HEARTBEAT": 1.0, "TIMESYNC": 10.0, "HIGHRES_IMU": 50.0, "LOCAL_POSITION_NED": 30.0, "ATTITUDE": 100.0,
        "ALTITUDE": 10.0, "ODOMETRY": 30.0, "ATTITUDE_QUATERNION": 50.0, "BATTERY_STATUS": 0.5,
        "EXTENDED_SYS_STATE": 5.0, "GLOBAL_POSITION_INT": 50.0, "GPS_RAW_INT": GPS_HZ, "HOME_POSITION": 0.5,
        "SYS_STATUS": 5.0, "VFR_HUD": 10.0, "ACTUATOR_OUTPUT_STATUS": 10.0,
    },
    "normal": {
        "HEARTBEAT": 1.0, "ALTITUDE": 1.0, "ATTITUDE": 15.0, "BATTERY_STATUS": 0.5, "EXTENDED_SYS_STATE": 1.0,
        "GLOBAL_POSITION_INT": 5.0, "GPS_RAW_INT": 1.0, "HOME_POSITION": 0.5, "LOCAL_POSITION_NED": 1.0,
        "SYS_STATUS": 1.0, "VFR_HUD": 4.0, "ACTUATOR_OUTPUT_STATUS": 2.0,
    },
}  # fmt: skip

FORCE_MAGIC = 21196  # param2 of ARM_DISARM that overrides the checks
COMMANDER_PERIOD = 0.1  # s: the health and failsafe checks run at 10 Hz (inferred)


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def _p(name, default, lo, hi, text, integer=False):
    return ParamDef(name, float(default), float(lo), float(hi), text, integer)


# Parameters both versions have, with PX4's defaults (read in copies of the *_params.c / yaml
# files: mc_pos_control, mc_att_control, mc_rate_control, land_detector, rtl, commander, sensors).
# "unverified" marks a default not read (docs/simulator.md): as a parameter it can be set.
COMMON_PARAMS = (
    _p("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s without offboard_control_mode before the offboard-loss failsafe"),
    _p("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s landed before the automatic disarm (<= 0: never)"),
    _p("COM_DISARM_PRFLT", 10.0, -1.0, 120.0, "s armed on the ground without take-off before disarming (<= 0: never)"),
    _p("MAV_FWDEXTSP", 1, 0, 1, "forward external setpoint messages (0: setpoints are ignored)", True),
    _p("MAV_TYPE", 13, 0, 50, "MAV_TYPE in the heartbeat and for the scalar thrust of SET_ATTITUDE_TARGET (13 hexarotor)", True),
    _p("MC_ROLL_P", 6.5, 0.0, 12.0, "roll attitude P, rad/s per rad (main: 4.0; v1.14 default unverified)"),
    _p("MC_PITCH_P", 6.5, 0.0, 12.0, "pitch attitude P, rad/s per rad (main: 4.0; v1.14 default unverified)"),
    _p("MC_YAW_P", 2.8, 0.0, 5.0, "yaw attitude P, rad/s per rad"),
    _p("MC_YAW_WEIGHT", 0.4, 0.0, 1.0, "yaw weight of the attitude error"),
    _p("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, "deg/s"),
    _p("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, "deg/s"),
    _p("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "deg/s"),
    *(
        _p(f"MC_{axis}RATE_{name}", default, lo, hi, f"{axis.lower()} rate {text}{note}")
        for axis, gains, note in (
            ("ROLL", (0.15, 0.2, 0.003), ""),
            ("PITCH", (0.15, 0.2, 0.003), " (P, I, limit unverified: symmetric with roll)"),
            ("YAW", (0.2, 0.1, 0.0), ""),
        )
        for name, default, lo, hi, text in (
            ("P", gains[0], 0.0, 1.0, "P (normalised torque per rad/s)"), ("I", gains[1], 0.0, 10.0, "I"),
            ("D", gains[2], 0.0, 0.1, "D"), ("FF", 0.0, 0.0, 1.0, "feed-forward"), ("K", 1.0, 0.01, 5.0, "gain multiplier"),
        )
    ),
    *(_p(f"MC_{lim}_INT_LIM", 0.3, 0.0, 1.0, "rate integrator limit") for lim in ("RR", "PR", "YR")),
    _p("IMU_GYRO_RATEMAX", 400, 100, 2000, "Hz of the rate loop", True),
    _p("IMU_INTEG_RATE", 200, 100, 1000, "Hz of the attitude estimate, so of the attitude loop (unverified default)", True),
    _p("EKF2_PREDICT_US", 10000, 1000, 20000, "us between EKF updates (whole IMU samples): the local and global position and odometry are new this often", True),
    _p("MPC_XY_P", 0.95, 0.0, 2.0, "horizontal position P, 1/s"),
    _p("MPC_Z_P", 1.0, 0.0, 2.0, "vertical position P, 1/s"),
    _p("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "horizontal velocity P, m/s^2 per m/s"),
    _p("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "horizontal velocity I"),
    _p("MPC_XY_VEL_D_ACC", 0.2, 0.0, 2.0, "horizontal velocity D"),
    _p("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "vertical velocity P"),
    _p("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "vertical velocity I"),
    _p("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "vertical velocity D"),
    _p("MPC_VELD_LP", 5.0, 0.0, 10.0, "Hz, low-pass of the velocity derivative (the D term's input)"),
    _p("MPC_THR_HOVER", 0.5, 0.0, 0.8, "normalised thrust that holds the weight (no hover-thrust estimator is simulated)"),
    _p("MPC_THR_MIN", 0.12, 0.05, 1.0, "minimum collective thrust in the air"),
    _p("MPC_THR_MAX", 1.0, 0.0, 1.0, "maximum collective thrust"),
    _p("MPC_THR_XY_MARG", 0.3, 0.0, 0.5, "horizontal thrust margin"),
    _p("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "deg, maximum tilt in the air"),
    _p("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s"),
    _p("MPC_XY_CRUISE", 5.0, 3.0, 20.0, "m/s horizontal speed of Return"),
    _p("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s"),
    _p("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s"),
    _p("MPC_Z_V_AUTO_UP", 3.0, 0.5, 8.0, "m/s climb of Return"),
    _p("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4.0, "m/s descent above MPC_LAND_ALT1"),
    _p("MPC_LAND_SPEED", 0.7, 0.1, 3.0, "m/s descent below MPC_LAND_ALT2 (PX4's minimum is 0.6)"),
    _p("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "m: above, land at MPC_Z_V_AUTO_DN"),
    _p("MPC_LAND_ALT2", 5.0, 0.0, 122.0, "m: below, land at MPC_LAND_SPEED"),
    _p("LNDMC_TRIG_TIME", 1.0, 0.1, 10.0, "s through ground contact, maybe landed, landed (the stages are not simulated)"),
    _p("LNDMC_Z_VEL_MAX", 0.25, 0.0, 10.0, "m/s, vertical speed below which it may be landed"),
    _p("LNDMC_XY_VEL_MAX", 1.5, 0.0, 10.0, "m/s, horizontal speed below which it may be landed"),
    _p("LNDMC_ROT_MAX", 20.0, 0.0, 360.0, "deg/s, body rate below which it may be landed"),
    _p("RTL_RETURN_ALT", 60.0, 0.0, 150.0, "m above home at which Return flies back"),
    _p("RTL_DESCEND_ALT", 30.0, 2.0, 100.0, "m above home at which Return waits before landing"),
    _p("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "s of waiting at RTL_DESCEND_ALT (-1: never land)"),
    _p("NAV_ACC_RAD", 2.0, 0.05, 200.0, "m, acceptance radius of Return's home point (unverified)"),
)


class Px4FlightStack:
    """PX4's own multicopter controllers, run each at its own rate in physics steps:
    mc_pos_control (100 Hz, inferred: it runs on vehicle_local_position), mc_att_control (on every
    attitude estimate, IMU_INTEG_RATE), mc_rate_control (on every gyro sample, IMU_GYRO_RATEMAX),
    each rounded down to a whole number of physics steps (never faster than PX4)."""

    POSITION_RATE = 100.0

    def __init__(self, params, physics_dt: float):
        self.params = params
        self.dt = physics_dt
        self.pos = PositionControl()
        self.att = AttitudeControl()
        self.rate = RateControl()
        self.step_count = 0
        self.rates_sp = (0.0, 0.0, 0.0)
        self.thrust_body = (0.0, 0.0, 0.0)
        self.torque = (0.0, 0.0, 0.0)
        self.attitude_enabled = True
        self._prev_omega = (0.0, 0.0, 0.0)
        self._accel_lpf = (0.0, 0.0, 0.0)
        self._prev_vel = None
        self._vel_dot = np.zeros(3)
        self._configured = None
        self.configure()

    def _every(self, hz: float) -> int:
        return max(1, int(math.ceil(1.0 / (hz * self.dt) - 1e-9)))

    def configure(self) -> None:
        """Gains, limits and loop rates from the parameters (again after any PARAM_SET)."""
        p = self.params
        self._configured = p.version
        self.att.set_gains([p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]], p["MC_YAW_WEIGHT"],
                           np.radians([p["MC_ROLLRATE_MAX"], p["MC_PITCHRATE_MAX"], p["MC_YAWRATE_MAX"]]))
        axes = ("ROLLRATE", "PITCHRATE", "YAWRATE")
        self.rate.set_gains([p[f"MC_{a}_P"] for a in axes], [p[f"MC_{a}_I"] for a in axes], [p[f"MC_{a}_D"] for a in axes],
                            [p[f"MC_{a}_FF"] for a in axes], [p[f"MC_{a}_K"] for a in axes],
                            [p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"]])
        pc = self.pos
        pc.gain_pos_p = np.array([p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]])
        pc.gain_vel_p = np.array([p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"]])
        pc.gain_vel_i = np.array([p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"]])
        pc.gain_vel_d = np.array([p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"]])
        pc.lim_vel_horizontal = p["MPC_XY_VEL_MAX"]
        pc.lim_vel_up, pc.lim_vel_down = p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
        pc.lim_thr_min, pc.lim_thr_max = p["MPC_THR_MIN"], p["MPC_THR_MAX"]
        pc.lim_thr_xy_margin = p["MPC_THR_XY_MARG"]
        pc.lim_tilt = math.radians(p["MPC_TILTMAX_AIR"])
        pc.hover_thrust = p["MPC_THR_HOVER"]
        self.att_every = self._every(p["IMU_INTEG_RATE"])
        self.rate_every = self._every(p["IMU_GYRO_RATEMAX"])
        self.pos_every = self._every(self.POSITION_RATE)
        self.rate_dt = self.rate_every * self.dt
        self.dgyro_alpha = 1.0 - math.exp(-2.0 * math.pi * 30.0 * self.rate_dt)  # D-term low-pass (IMU_DGYRO_CUTOFF, unverified 30 Hz)

    def attitude_every(self) -> int:
        """Physics steps between attitude estimates (IMU_INTEG_RATE), as the parameters now say."""
        if self.params.version != self._configured:
            self.configure()
        return self.att_every

    def reset(self) -> None:
        """Disarmed: integrators reset (mc_rate_control resets while disarmed)."""
        self.rate.reset_integral()
        self.pos.reset_integral()
        self.torque = (0.0, 0.0, 0.0)

    def set_attitude_setpoint(self, q, thrust_body, yawspeed=math.nan) -> None:
        self.att.set_setpoint(q, yawspeed)
        self.thrust_body = tuple(float(t) for t in thrust_body)
        self.attitude_enabled = True

    def set_rates_setpoint(self, rates, thrust_body) -> None:
        self.rates_sp = tuple(float(r) for r in rates)
        self.thrust_body = tuple(float(t) for t in thrust_body)
        self.attitude_enabled = False

    def run(self, vehicle, task, landed: bool, allocator_saturation=None) -> bool:
        """One physics step of `vehicle` (sim.vehicle.Vehicle): the loops due now. `task` (or
        None: the companion's setpoints) gives the position-control setpoints. True when the
        rate loop ran (new torque)."""
        if self.params.version != self._configured:
            self.configure()
        k = self.step_count
        self.step_count += 1
        R_flat, omega = vehicle.attitude_flat()
        q = None  # the attitude as a quaternion, made only on the steps a loop needs it
        if task is not None and k % self.pos_every == 0:
            q = quat_from_rot_flat(R_flat)
            state = vehicle.state
            vel = state.R @ state.v
            if self._prev_vel is not None:
                dt = self.pos_every * self.dt
                a = 1.0 - math.exp(-2.0 * math.pi * self.params["MPC_VELD_LP"] * dt)
                self._vel_dot = self._vel_dot + a * ((vel - self._prev_vel) / dt - self._vel_dot)
            self._prev_vel = vel
            task.run(self, state, q, landed, self.pos_every * self.dt)
        # (after the task: its attitude set-point re-enables the attitude loop on the step a PX4
        # mode takes over from body-rate OFFBOARD)
        if self.attitude_enabled and k % self.att_every == 0:
            self.rates_sp = self.att.update(q if q is not None else quat_from_rot_flat(R_flat))
        if k % self.rate_every != 0:
            return False
        # In Python floats, axis by axis: this runs on every gyro sample.
        dt, alpha = self.rate_dt, self.dgyro_alpha
        self._accel_lpf = tuple(lpf + alpha * ((w - w0) / dt - lpf) for w, w0, lpf in zip(omega, self._prev_omega, self._accel_lpf))
        self._prev_omega = omega
        if allocator_saturation is not None:
            self.rate.set_saturation(*allocator_saturation)
        rates_sp = [sp if math.isfinite(sp) else w for sp, w in zip(self.rates_sp, omega)]  # NaN rate: hold the current one
        torque = self.rate.update(omega, rates_sp, self._accel_lpf, dt, landed)
        self.torque = tuple(t if math.isfinite(t) else 0.0 for t in torque)
        return True


class FlightTask:
    """What PX4 flies in a mode it controls itself (its flight tasks / navigator), reduced to
    the setpoints PositionControl gets. Latched when the mode begins."""

    def __init__(self, mode, state, now: float, home, params):
        self.mode = mode
        self.t0 = now
        self.p0 = np.array(state.p, dtype=float)
        q = rot_to_quat(state.R)
        self.yaw = yaw_of(q)
        self.home = np.zeros(3) if home is None else np.array(home, dtype=float)
        self.params = params
        self.phase = "climb"  # Return's phases: climb, return, descend, wait, land
        self.phase_t = now
        self.return_z = self.p0[2]
        self.now = now

    def land_speed(self, height: float) -> float:
        """FlightTaskAuto::_prepareLandSetpoints: math::gradual(dist_to_ground, ALT2, ALT1, LAND_SPEED, Z_V_AUTO_DN)."""
        p = self.params
        lo, hi, v_lo, v_hi = p["MPC_LAND_ALT2"], p["MPC_LAND_ALT1"], p["MPC_LAND_SPEED"], p["MPC_Z_V_AUTO_DN"]
        if height <= lo or hi <= lo:
            return v_lo
        if height >= hi:
            return v_hi
        return v_lo + (height - lo) / (hi - lo) * (v_hi - v_lo)

    def run(self, stack, state, q, landed: bool, dt: float) -> None:
        nan = math.nan
        p = self.params
        pos = np.array(state.p, dtype=float)
        vel = state.R @ state.v
        pc = stack.pos
        pc.lim_vel_horizontal, pc.lim_vel_up = p["MPC_XY_VEL_MAX"], p["MPC_Z_VEL_MAX_UP"]
        acc_sp = np.full(3, nan)
        vel_sp = np.full(3, nan)
        yaw = self.yaw
        if self.mode == STAB:
            # Stabilized without RC: level, heading held, thrust of a centred stick = hover (inferred)
            stack.set_attitude_setpoint(thrust_to_attitude([0.0, 0.0, -p["MPC_THR_HOVER"]], yaw)[0], [0.0, 0.0, -p["MPC_THR_HOVER"]])
            return
        if self.mode in (LOITER, POSCTL):
            pos_sp, vel_sp = self.p0.copy(), np.zeros(3)
        elif self.mode == ALTCTL:
            pos_sp = np.array([nan, nan, self.p0[2]])
            acc_sp = np.array([0.0, 0.0, nan])  # centred sticks: no tilt, the vehicle drifts
        elif self.mode == DESCEND:  # no position: level, descend at MPC_LAND_SPEED (FlightTaskDescend)
            pos_sp = np.full(3, nan)
            vel_sp = np.array([nan, nan, p["MPC_LAND_SPEED"]])
            acc_sp = np.array([0.0, 0.0, nan])
        elif self.mode == LAND or (self.mode == RTL and self.phase == "land"):
            xy = self.p0 if self.mode == LAND else self.home
            pos_sp = np.array([xy[0], xy[1], nan])
            vel_sp = np.array([nan, nan, self.land_speed(-pos[2] + self.home[2])])
        else:  # RTL: climb, return, descend, wait, land (navigator's RTL, without its altitude cone)
            pos_sp = self._rtl(pos)
            pc.lim_vel_horizontal, pc.lim_vel_up = p["MPC_XY_CRUISE"], p["MPC_Z_V_AUTO_UP"]
        if landed:
            stack.reset()
            stack.set_attitude_setpoint(thrust_to_attitude([0.0, 0.0, 0.0], yaw)[0], [0.0, 0.0, 0.0])
            return
        thr = pc.update(pos, vel, stack._vel_dot, pos_sp, vel_sp, acc_sp, dt)
        qd, tb = thrust_to_attitude(thr, yaw)
        stack.set_attitude_setpoint(qd, tb)

    def _rtl(self, pos) -> np.ndarray:
        """Return: climb to RTL_RETURN_ALT above home (or stay higher), fly home, descend to
        RTL_DESCEND_ALT, wait RTL_LAND_DELAY (-1: for ever), then land. The altitude cone
        (RTL_CONE_ANG) and the navigator's smoothing are not simulated."""
        p, home = self.params, self.home
        if self.phase == "climb":
            self.return_z = min(self.p0[2], home[2] - p["RTL_RETURN_ALT"])
            if pos[2] > self.return_z + 0.5:
                return np.array([self.p0[0], self.p0[1], self.return_z])
            self.phase = "return"
        if self.phase == "return":
            if math.hypot(pos[0] - home[0], pos[1] - home[1]) > p["NAV_ACC_RAD"]:
                return np.array([home[0], home[1], self.return_z])
            self.phase = "descend"
        descend_z = max(self.return_z, home[2] - p["RTL_DESCEND_ALT"])
        if self.phase == "descend" and pos[2] >= descend_z - 0.5:
            self.phase, self.phase_t = "wait", self.now
        delay = p["RTL_LAND_DELAY"]
        if self.phase == "wait" and delay >= 0.0 and self.now - self.phase_t >= delay:
            self.phase = "land"
        return np.array([home[0], home[1], descend_z])


class PX4Profile(AutopilotProfile):
    """The commander: arming, modes (user intention vs navigation state), offboard bookkeeping,
    failsafe timing, land detector, automatic disarm; and the HEARTBEAT fields."""

    MAV_AUTOPILOT = mav.MAV_AUTOPILOT_PX4

    @property
    def MAV_TYPE(self) -> int:  # noqa: N802 (the heartbeat field's name, as in base.py)
        return int(self.params["MAV_TYPE"])

    STREAMS = PX4_STREAMS  # per link kind; a version that differs overrides it

    @classmethod
    def stream_set(cls, kind: str) -> dict:
        return dict(cls.STREAMS[kind])

    def __init__(self, core, options):
        self.core = core
        self.params = core.params
        self.options = options
        self.n = core.vehicle.n
        self.armed = False
        self.user_mode = LOITER  # boots disarmed in AUTO.LOITER (inferred)
        self.nav = LOITER
        self.failsafe = False
        self.armed_at = -math.inf
        self.notices: list = []
        self.ocm_time = -math.inf  # last offboard_control_mode
        self.ocm_kind = None  # "attitude", "body_rate", "actuator"
        # Commander sets home on the ground once it has a global position, and again at arming
        self.home = np.array(core.vehicle.state.p, dtype=float) if options.global_position else None
        self.stack = Px4FlightStack(self.params, core.dt)
        self.task = None
        self.contact_since = 0.0
        self.landed = True
        self.landed_since = 0.0
        self._next_commander = 0.0
        self.actuator_set = [math.nan] * 6  # FunctionActuatorSet's latched values
        self.lockdown = False  # v1.13 COM_OBL_ACT 4: outputs off, nav_state unchanged
        self._flew = False  # in the air since arming (COM_DISARM_LAND rather than COM_DISARM_PRFLT)
        self.counts = {"actuator_set": 0, "ignored_setpoints": 0}

    # -- identity -------------------------------------------------------------------------
    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get(self.nav, str(self.nav))

    @property
    def custom_mode(self) -> int:
        if self.nav == TERMINATION:
            return px4_custom_mode(MAIN_MANUAL)
        if self.nav == DESCEND:
            return px4_custom_mode(*LAND)
        return px4_custom_mode(*self.nav)

    @property
    def in_offboard(self) -> bool:
        return self.nav == OFFBOARD

    def base_mode(self) -> int:
        """HEARTBEAT.hpp from vehicle_control_mode (control_mode.cpp per nav_state)."""
        flags = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            flags |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        if self.nav in MANUAL_MODES:
            flags |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif self.nav in (LOITER, LAND, RTL, DESCEND):
            flags |= mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif self.nav == OFFBOARD and self.ocm_kind == "attitude":
            flags |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED  # attitude control on; body_rate / actuator: none
        return flags

    def system_status(self) -> int:
        if self.nav == TERMINATION:
            return mav.MAV_STATE_FLIGHT_TERMINATION
        if self.armed:
            return mav.MAV_STATE_CRITICAL if self.failsafe else mav.MAV_STATE_ACTIVE
        return mav.MAV_STATE_STANDBY

    def landed_state(self) -> int:
        if self.landed:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if self.armed and (self.nav in (LAND, DESCEND) or (self.nav == RTL and self.task is not None and self.task.phase == "land")):
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    # -- offboard stream ------------------------------------------------------------------
    def offboard_available(self, now: float) -> bool:
        """offboardCheck.cpp: the latest offboard_control_mode is younger than COM_OF_LOSS_T."""
        return self.ocm_kind is not None and now < self.ocm_time + self.params["COM_OF_LOSS_T"]

    def publish_ocm(self, now: float, kind: str) -> None:
        self.ocm_time = now
        self.ocm_kind = kind

    def forward_setpoints(self) -> bool:
        return self.params["MAV_FWDEXTSP"] >= 0.5

    def handle_attitude_target(self, core, link, msg) -> None:
        """mavlink_receiver.cpp handle_message_set_attitude_target (thrust_body from the frame)."""
        if not self.forward_setpoints():
            self.counts["ignored_setpoints"] += 1
            return
        f = decode_attitude_target(msg)
        mask = f["type_mask"]
        attitude = not mask & 128
        body_rates = not mask & 1 and not mask & 2
        thrust_body_set = bool(mask & 32)
        thrust = (0.0, 0.0, 0.0)
        if thrust_body_set and attitude:
            thrust = f["thrust_body"]
        elif not mask & 64 and int(self.params["MAV_TYPE"]) in (2, 4, 13, 14, 15, 3, 19, 20, 21, 22, 23, 24, 25):
            thrust = (0.0, 0.0, -f["thrust"])  # fill_thrust: multicopter types; MAV_TYPE_GENERIC fills nothing
        now = core.time
        if attitude:
            self.publish_ocm(now, "attitude")
            if self.in_offboard:
                yawrate = math.nan if mask & 4 else f["body_rates"][2]
                self.stack.set_attitude_setpoint(f["q"], thrust, yawrate)
        elif body_rates:
            self.publish_ocm(now, "body_rate")
            if self.in_offboard:
                rates = [math.nan if mask & bit else r for bit, r in zip((1, 2, 4), f["body_rates"])]
                self.stack.set_rates_setpoint(rates, thrust)

    # The uORB topic behind each stream the service reads: the stream's send() returns false
    # unless the topic has updated since its last send (`if (_att_sub.update(&att))` in
    # src/modules/mavlink/streams/ATTITUDE_QUATERNION.hpp and ATTITUDE.hpp, `_lpos_sub` in
    # LOCAL_POSITION_NED.hpp, `_vehicle_odometry_sub` in ODOMETRY.hpp), and MavlinkStream::update
    # (mavlink_stream.cpp) then tries again on its next loop without counting a send.
    ATTITUDE_TOPIC_STREAMS = ("ATTITUDE_QUATERNION", "ATTITUDE")
    EKF_TOPIC_STREAMS = ("LOCAL_POSITION_NED", "ODOMETRY", "GLOBAL_POSITION_INT")

    def stream_sample_steps(self) -> dict:
        """src/modules/ekf2/EKF2.cpp publishes vehicle_attitude on every IMU sample
        (IMU_INTEG_RATE) and vehicle_local_position, vehicle_odometry and
        vehicle_global_position only when _ekf.update() has run, every EKF2_PREDICT_US ("Actual
        filter update will be an integer multiple of IMU update", the parameter's description;
        rounding to the nearest whole sample is inferred). So at PX4's defaults, attitude is new
        at 200 Hz and position at 100 Hz, however fast the companion asks for them."""
        att = self.stack.attitude_every()
        ekf = att * max(1, round(self.params["EKF2_PREDICT_US"] * 1e-6 / (att * self.core.dt)))
        return {**dict.fromkeys(self.ATTITUDE_TOPIC_STREAMS, att), **dict.fromkeys(self.EKF_TOPIC_STREAMS, ekf)}

    def prearm_ok(self, now: float) -> bool:
        """SYS_STATUS.hpp: PREARM_CHECK is healthy when health_report.can_arm_mode_flags has the
        current mode: the arming rules of command_arm that do not depend on the moment (no RC:
        no manual mode; OFFBOARD needs the offboard signal; Hold and Return a global position)."""
        mode = self.user_mode
        if mode in MANUAL_MODES:
            return False
        if mode == OFFBOARD:
            return self.offboard_available(now)
        return self.mode_can_run(mode)

    # -- commands ---------------------------------------------------------------------------
    def command_arm(self, now: float, param1: float, param2: float) -> int:
        landed = self.core.vehicle.landed
        if param1 not in (0.0, 1.0):
            return mav.MAV_RESULT_DENIED
        force = int(round(param2)) == FORCE_MAGIC
        if param1 == 1.0:
            if self.armed:
                return mav.MAV_RESULT_ACCEPTED
            if not force:
                if not landed:
                    return self._reject("Arming denied: vehicle not landed")
                if self.user_mode == OFFBOARD and not self.offboard_available(now):
                    return self._reject("Arming denied: No offboard signal")
                if self.user_mode in MANUAL_MODES:
                    return self._reject("Arming denied: No manual control input")
            self.armed = True
            self.armed_at = now
            self.failsafe = False
            self.home = np.array(self.core.vehicle.state.p, dtype=float)
            self.stack.reset()
            self.notices.append(Notice(mav.MAV_SEVERITY_INFO, "Armed by external command"))
            self._update_nav(now)
            return mav.MAV_RESULT_ACCEPTED
        if not self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not landed and not force:
            return self._reject("Disarming denied: not landed")
        self.disarm("Disarmed by external command")
        return mav.MAV_RESULT_ACCEPTED

    def mode_can_run(self, mode) -> bool:
        """mode_requirements.cpp: Hold and Return need a global position (and Return a home)."""
        if mode in (LOITER, RTL):
            return self.options.global_position and (mode != RTL or self.home is not None)
        return True

    def command_set_mode(self, now: float, base_mode: float, main: int, sub: int) -> int:
        if not int(base_mode) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_DENIED  # only PX4 custom modes are simulated
        if main == MAIN_AUTO and sub in (SUB_AUTO_LOITER, SUB_AUTO_LAND, SUB_AUTO_RTL):
            mode = (MAIN_AUTO, sub)
        elif main == MAIN_OFFBOARD:
            mode = OFFBOARD
        elif (main, 0) in MANUAL_MODES:
            return self._reject("Mode denied: No manual control input")
        else:
            return mav.MAV_RESULT_DENIED  # a mode this simulator does not fly (TAKEOFF, MISSION, ...)
        if not self.mode_switch_allowed(now, mode):
            return self._reject(f"Mode change to {MODE_NAMES[mode]} denied")
        self.user_mode = mode
        self._update_nav(now)
        return mav.MAV_RESULT_ACCEPTED

    def mode_switch_allowed(self, now: float, mode) -> bool:  # overridden per version
        raise NotImplementedError

    def set_mode_message(self, now: float, base_mode: int, custom_mode: int) -> int:
        main, sub = decode_custom_mode(custom_mode)
        return self.command_set_mode(now, base_mode, main, sub)

    DO_SET_ACTUATOR_ACK: int | None = mav.MAV_RESULT_ACCEPTED

    def command_do_set_actuator(self, p) -> int | None:
        """FunctionActuatorSet: params 1-6 latched for set 0 (no timeout); they drive only outputs
        configured as Offboard Actuator Set 1-6, never a motor here: no OFFBOARD, no flight. The
        answer is the commander's (DO_SET_ACTUATOR_ACK; None: none)."""
        self.counts["actuator_set"] += 1
        if math.isfinite(p[6]) and int(math.floor(p[6] + 0.5)) == 0:  # only set 0 (actuators 1-6)
            self._latch_actuator_set(p[:6])
        return self.DO_SET_ACTUATOR_ACK

    def _latch_actuator_set(self, values) -> None:
        raise NotImplementedError

    # -- time -----------------------------------------------------------------------------
    def step(self, now: float) -> None:
        v = self.core.vehicle
        self._land_detector(now, v)
        if now + 1e-12 >= self._next_commander:
            self._next_commander = now + COMMANDER_PERIOD
            self._update_nav(now)
            self._auto_disarm(now)
        if not self.armed or self.nav == TERMINATION:
            if not np.all(np.isnan(v.commands)):
                v.stop_motors()
            self.stack.reset()
            return
        self.drive(now, v)

    def _land_detector(self, now: float, v) -> None:
        """MC land detector, simplified: the ground contact (the simulated one, not PX4's thrust
        and acceleration tests) with LNDMC_*_MAX met for LNDMC_TRIG_TIME."""
        p = self.params
        still = False
        if v.landed:  # (in the air nothing else needs checking)
            vel = v.velocity_world()
            still = (abs(float(vel[2])) < p["LNDMC_Z_VEL_MAX"] and math.hypot(vel[0], vel[1]) < p["LNDMC_XY_VEL_MAX"]
                     and float(np.max(np.abs(v.state.omega))) < math.radians(p["LNDMC_ROT_MAX"]))
        if still:
            if self.contact_since is None:
                self.contact_since = now
            if not self.landed and now - self.contact_since >= self.params["LNDMC_TRIG_TIME"] - 1e-9:
                self.landed, self.landed_since = True, now
        else:
            self.contact_since = None
            self.landed = False
            self.landed_since = None

    def _auto_disarm(self, now: float) -> None:
        if not (self.armed and self.landed and self.landed_since is not None):
            return
        on_ground = now - max(self.landed_since, self.armed_at)
        took_off = self._flew
        limit = self.params["COM_DISARM_LAND"] if took_off else self.params["COM_DISARM_PRFLT"]
        if limit > 0.0 and on_ground >= limit - 1e-9:
            self.disarm("Landing detected, disarmed" if took_off else "Disarmed: no takeoff after arming")

    def _update_nav(self, now: float) -> None:
        if not self.landed:
            self._flew = self._flew or self.armed
        nav, failsafe = self.navigation_state(now)
        if nav == "disarm":
            self.disarm("Failsafe: offboard lost, disarming")
            nav, failsafe = self.user_mode, False
        if failsafe and not self.failsafe:
            what = "lockdown" if self.lockdown else MODE_NAMES.get(nav, nav)
            self.notices.append(Notice(mav.MAV_SEVERITY_CRITICAL, f"Failsafe activated: offboard lost, {what}"))
        elif self.failsafe and not failsafe and self.armed:
            self.notices.append(Notice(mav.MAV_SEVERITY_INFO, "Failsafe cleared"))
        if nav != self.nav:
            self.nav = nav
            self.task = None
        self.failsafe = failsafe

    def navigation_state(self, now: float):  # overridden per version: (nav_state, failsafe)
        raise NotImplementedError

    def own_task(self, now: float):
        """The flight task of the current navigation state (latched on entry)."""
        if self.task is None or self.task.mode != self.nav:
            self.task = FlightTask(self.nav, self.core.vehicle.state, now, self.home, self.params)
        self.task.now = now
        return self.task

    def disarm(self, text: str) -> None:
        self.armed = False
        self.failsafe = False
        self.task = None
        self._flew = False
        self.stack.reset()
        self.notices.append(Notice(mav.MAV_SEVERITY_INFO, text))

    def _reject(self, text: str) -> int:
        self.notices.append(Notice(mav.MAV_SEVERITY_CRITICAL, text))
        return mav.MAV_RESULT_TEMPORARILY_REJECTED

    def drive(self, now: float, v) -> None:  # overridden per version: controllers -> motors
        raise NotImplementedError
