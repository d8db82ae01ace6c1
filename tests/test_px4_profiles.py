"""The PX4 profiles' rules at the simulator's pure core (no sockets; explicit simulated time):
the allocator's normalisation against an independent computation, the attitude law's signs,
the heartbeat flags, the commander's offboard, mode and arming answers, the failsafe choice."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from hexa_offboard.airframe import load_airframe
from hexa_offboard.autopilots import px4 as service_px4
from hexa_offboard.errors import ConfigError
from sim.autopilots import profile_class
from sim.autopilots.px4_1_14 import PX4v114
from sim.autopilots.px4_allocation import PseudoInverseAllocator, effectiveness_from_params, motor_output
from sim.autopilots.px4_common import DESCEND, LAND, LOITER, OFFBOARD, POSCTL, RTL, TERMINATION, FlightTask, decode_custom_mode
from sim.autopilots.px4_control import AttitudeControl, PositionControl, dcm, thrust_to_attitude
from sim.client import loopback_config
from sim.core import SimCore
from sim.params import ParamTable
from px4_helpers import AIRFRAME, CoreClient, level_offboard_armed, roll_pitch_deg, truth

ARM, MODE = mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE


@pytest.fixture(scope="module")
def airframe():
    return load_airframe(AIRFRAME)


def ca_params(airframe):
    return ParamTable(PX4v114.PARAM_DEFS, PX4v114.initial_params(airframe))


# -- control allocation -------------------------------------------------------------------------


def test_effectiveness_from_ca_params_is_the_airframes_matrix(airframe):
    B = effectiveness_from_params(ca_params(airframe), airframe.n_rotors)
    # CT = thrust_max, KM = -km: PX4's column per unit output is ours per newton times thrust_max
    np.testing.assert_allclose(B, airframe.effectiveness * airframe.thrust_max, atol=1e-9)


def test_thrust_normalisation_matches_an_independent_computation(airframe):
    p = ca_params(airframe)
    alloc = PseudoInverseAllocator(effectiveness_from_params(p, 6), [True] * 6)
    np.testing.assert_allclose(alloc.scale[3:], service_px4.thrust_scale(service_px4.rotor_parameters(airframe)), rtol=1e-12)
    # roll/pitch: the pinv column's norm over half the rotors that act on that axis (rotors 1 and
    # 4 of this hexagon sit on the x axis with axes in the y-z plane: no roll from them), yaw: the
    # largest entry
    mix = np.linalg.pinv(alloc.B)
    acting = np.abs(mix) > 1e-3
    assert acting[:, 0].sum() == 4 and acting[:, 1].sum() == 6
    roll = math.sqrt(np.sum(mix[:, 0] ** 2) / (4 / 2))
    pitch = math.sqrt(np.sum(mix[:, 1] ** 2) / (6 / 2))
    assert alloc.scale[0] == alloc.scale[1] == pytest.approx(max(roll, pitch), rel=1e-12)
    assert alloc.scale[2] == pytest.approx(mix[:, 2].max(), rel=1e-12)
    # the meaning: a normalised thrust c on one axis alone is the force c / scale (N) on that axis
    for axis in range(3):
        c = np.zeros(6)
        c[3 + axis] = -0.3 if axis == 2 else 0.05
        wrench = alloc.B @ alloc.allocate(c)
        expected = np.zeros(6)
        expected[3 + axis] = c[3 + axis] / alloc.scale[3 + axis]
        np.testing.assert_allclose(wrench, expected, atol=2e-3 * abs(expected[3 + axis]))


def test_a_flat_quad_x_gets_the_textbook_scales():
    """Four upright rotors at (+-a, +-a): roll/pitch scale sqrt(4 (1/(4 a ct))^2 / 2), thrust z
    the mean |1/(4 ct)|, no x/y thrust (they take z's scale)."""
    a, ct, km = 0.2, 10.0, 0.05
    spins = [1, 1, -1, -1]
    pos = [(a, a), (-a, -a), (a, -a), (-a, a)]
    values = {"CA_ROTOR_COUNT": 4}
    for i, ((x, y), s) in enumerate(zip(pos, spins)):
        values.update({f"CA_ROTOR{i}_PX": x, f"CA_ROTOR{i}_PY": y, f"CA_ROTOR{i}_CT": ct, f"CA_ROTOR{i}_KM": km * s})
    p = ParamTable(PX4v114.PARAM_DEFS, values)
    alloc = PseudoInverseAllocator(effectiveness_from_params(p, 4), [False] * 4)
    assert alloc.scale[0] == pytest.approx(math.sqrt(4 * (1 / (4 * a * ct)) ** 2 / 2), rel=1e-9)
    assert alloc.scale[5] == pytest.approx(1 / (4 * ct), rel=1e-9)
    assert alloc.scale[3] == alloc.scale[4] == alloc.scale[5]
    # one-way motors: a push-down request is clipped at 0
    assert np.all(alloc.allocate([0, 0, 0, 0, 0, 0.5]) == 0.0)


def test_thr_mdl_fac_inverts_the_thrust_curve_and_a_one_way_motor_never_reverses():
    u = np.array([0.25, -0.25, 0.0, 1.0])
    np.testing.assert_allclose(motor_output(u, 1.0, [True] * 4), [0.5, -0.5, 0.0, 1.0])
    np.testing.assert_allclose(motor_output(u, 0.0, [True] * 4), u)
    f = 0.6
    x = motor_output([0.3], f, [True])[0]
    assert f * x * x + (1 - f) * x == pytest.approx(0.3)
    out = motor_output([-0.2, 0.2], 1.0, [False, False])
    assert math.isnan(out[0]) and out[1] == pytest.approx(math.sqrt(0.2))


def test_sequential_desaturation_is_refused_with_the_reason():
    with pytest.raises(ConfigError, match="CA_METHOD 2 .*x/y thrust"):
        SimCore(loopback_config(14540, autopilot="px4-1.14", params={"CA_METHOD": 2}))
    c = CoreClient(autopilot="px4-1.14")
    c.send(c.pack(c.mav.param_set_encode(1, 1, b"CA_METHOD", 1.0, mav.MAV_PARAM_TYPE_REAL32)))
    c.run(0.01)
    assert c.core.params["CA_METHOD"] == 0 and c.core.counters.rx_rejected == 1


# -- control laws -------------------------------------------------------------------------------


def _q(roll=0.0, pitch=0.0, yaw=0.0):
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_attitude_error_gives_a_rate_towards_the_setpoint_with_the_true_gain(axis):
    att = AttitudeControl()
    att.set_gains([6.5, 6.5, 2.8], 0.4, np.radians([220, 220, 200]))
    angle = math.radians(2.0)
    att.set_setpoint(_q(*[angle if k == axis else 0.0 for k in range(3)]))
    rate = att.update(_q())
    # small angle: rate = P * angle on that axis (yaw: MC_YAW_P, the weight compensated), nothing else
    assert rate[axis] == pytest.approx([6.5, 6.5, 2.8][axis] * angle, rel=0.02)
    assert np.allclose(np.delete(rate, axis), 0.0, atol=1e-9)


def test_rate_limits_and_yaw_feed_forward():
    att = AttitudeControl()
    att.set_gains([6.5, 6.5, 2.8], 0.4, np.radians([220, 220, 200]))
    att.set_setpoint(_q(roll=math.radians(170)), yawspeed_sp=0.5)
    rate = att.update(_q())
    assert abs(rate[0]) == pytest.approx(math.radians(220))
    att.set_setpoint(_q(), yawspeed_sp=0.5)
    assert att.update(_q()) == pytest.approx([0.0, 0.0, 0.5])


def test_the_attitude_loop_takes_over_on_the_first_step_of_a_px4_mode_after_body_rate_offboard():
    """Body-rate OFFBOARD switches PX4's attitude loop off; the first position-task step of one of
    its own modes sets an attitude set-point, and the attitude loop runs on that same step (both
    are due together at 1 kHz): no stale companion rate is flown for another attitude period."""
    c = CoreClient(dt=0.001)
    stack = c.ap.stack
    stack.set_rates_setpoint([0.5, 0.0, 0.0], [0.0, 0.0, -0.5])
    assert not stack.attitude_enabled
    task = FlightTask(LOITER, c.core.vehicle.state, c.t, None, c.core.params)
    every = math.lcm(stack.pos_every, stack.att_every)
    stack.step_count += -stack.step_count % every  # a step where both loops are due
    stack.run(c.core.vehicle, task, False)
    assert stack.attitude_enabled
    assert stack.rates_sp != (0.5, 0.0, 0.0) and max(map(abs, stack.rates_sp)) < 0.05  # level, holding: ~0


def test_thrust_to_attitude_tilts_into_the_thrust_and_keeps_z_only_body_thrust():
    q, tb = thrust_to_attitude([0.1, 0.0, -0.5], yaw_sp=0.0)  # NED: push north (and up)
    R = dcm(q)
    np.testing.assert_allclose(R[:, 2], -np.array([0.1, 0, -0.5]) / np.linalg.norm([0.1, 0, -0.5]), atol=1e-12)
    assert roll_pitch_deg(R)[1] < -5.0  # nose down to accelerate north
    assert tb[0] == tb[1] == 0.0 and tb[2] == pytest.approx(-math.hypot(0.1, 0.5))


def test_position_control_holds_weight_with_hover_thrust_and_pushes_towards_the_setpoint():
    pc = PositionControl()
    pc.hover_thrust = 0.3
    z = np.zeros(3)
    thr = pc.update(z, z, z, z, np.zeros(3), np.full(3, math.nan), 0.01)
    np.testing.assert_allclose(thr, [0, 0, -0.3], atol=1e-12)
    thr = pc.update(z, z, z, np.array([1.0, 0.0, -1.0]), np.full(3, math.nan), np.full(3, math.nan), 0.01)
    assert thr[0] > 0.0 and thr[2] < -0.3  # north and up


# -- the commander ------------------------------------------------------------------------------


def test_1_14_offboard_arming_and_mode_answers():
    c = CoreClient(autopilot="px4-1.14")
    # disarmed: the switch is always accepted, no stream needed; arming is then refused
    assert c.command(MODE, 1, 6) == mav.MAV_RESULT_ACCEPTED and c.ap.nav == OFFBOARD
    assert c.command(ARM, 1) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert "Arming denied: No offboard signal" in c.statustexts()
    assert c.ap.base_mode() == 1  # OFFBOARD without an offboard_control_mode: no control flags
    c.send(c.attitude())  # one attitude setpoint is a fresh offboard_control_mode
    assert c.command(ARM, 1) == mav.MAV_RESULT_ACCEPTED and c.ap.armed
    assert c.ap.base_mode() == 145 and c.ap.system_status() == mav.MAV_STATE_ACTIVE
    c.run(0.9)
    assert c.command(MODE, 1, 4, 3) == mav.MAV_RESULT_ACCEPTED  # AUTO.LOITER: armed, can run (global position)
    assert c.ap.base_mode() == 157 and decode_custom_mode(c.ap.custom_mode) == (4, 3)
    c.run(1.1)
    # armed, no stream for longer than COM_OF_LOSS_T: TEMPORARILY_REJECTED
    assert c.command(MODE, 1, 6) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.command(MODE, 1, 3) == mav.MAV_RESULT_TEMPORARILY_REJECTED  # POSCTL needs RC
    assert c.command(MODE, 0, 6) == mav.MAV_RESULT_DENIED  # no custom-mode flag
    assert c.command(MODE, 1, 4, 4) == mav.MAV_RESULT_DENIED  # MISSION: not simulated


def test_1_14_body_rate_setpoints_keep_offboard_with_rate_flags_only():
    c = CoreClient(autopilot="px4-1.14")
    c.send(c.attitude(type_mask=128 | 4))  # attitude ignored, roll and pitch rates given
    assert c.command(MODE, 1, 6) == mav.MAV_RESULT_ACCEPTED and c.ap.ocm_kind == "body_rate"
    assert c.command(ARM, 1) == mav.MAV_RESULT_ACCEPTED and c.ap.base_mode() == 129
    c.send(c.attitude(type_mask=128 | 2))  # a rate ignored as well: nothing is published
    assert c.ap.ocm_kind == "body_rate"


def test_1_13_refuses_offboard_without_a_stream_even_disarmed_and_drops_139_under_lockstep():
    c = CoreClient(autopilot="px4-1.13")
    assert c.command(MODE, 1, 6) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    c.send(c.pack(c.mav.set_actuator_control_target_encode(0, 0, 1, 1, [0.0] * 8)))
    assert c.command(MODE, 1, 6) == mav.MAV_RESULT_ACCEPTED
    assert c.command(ARM, 1) == mav.MAV_RESULT_ACCEPTED and c.ap.base_mode() == 129  # actuator-only: no flags
    lock = CoreClient(autopilot="px4-1.13", px4_lockstep_scheduler=True)
    lock.send(lock.pack(lock.mav.set_actuator_control_target_encode(0, 0, 1, 1, [0.0] * 8)))
    assert lock.ap.counts["lockstep_dropped"] == 1 and lock.command(MODE, 1, 6) == mav.MAV_RESULT_TEMPORARILY_REJECTED


def test_mav_fwdextsp_0_ignores_setpoints():
    c = CoreClient(autopilot="px4-1.14", params={"MAV_FWDEXTSP": 0})
    c.send(c.attitude())
    assert c.ap.ocm_kind is None and c.ap.counts["ignored_setpoints"] == 1


@pytest.mark.parametrize(
    "action, gps, expected",
    [(0, True, POSCTL), (4, True, LAND), (5, True, LOITER), (5, False, LAND), (3, False, LAND), (6, True, TERMINATION)],
)
def test_1_14_offboard_loss_action_and_its_fall_through(action, gps, expected):
    c = CoreClient(autopilot="px4-1.14", params={"COM_OBL_RC_ACT": action}, global_position=gps)
    frame = level_offboard_armed(c)
    c.run(0.2, frame)
    c.run(1.15)  # COM_OF_LOSS_T (1 s) and a commander cycle (0.1 s)
    assert c.ap.nav == expected and c.ap.failsafe and c.ap.user_mode == OFFBOARD
    if expected == TERMINATION:
        assert c.ap.system_status() == mav.MAV_STATE_FLIGHT_TERMINATION and decode_custom_mode(c.ap.custom_mode)[0] == 1
        assert np.all(np.isnan(c.core.vehicle.commands))
    else:
        assert c.ap.system_status() == mav.MAV_STATE_CRITICAL
    c.run(0.2, frame)  # the stream is back: the fallback clears with its condition
    assert c.ap.nav == OFFBOARD and not c.ap.failsafe


def test_1_14_disarm_action_disarms_at_once():
    c = CoreClient(autopilot="px4-1.14", params={"COM_OBL_RC_ACT": 7})
    frame = level_offboard_armed(c)
    c.run(0.2, frame)
    c.run(1.15)
    assert not c.ap.armed and np.all(np.isnan(c.core.vehicle.commands))


def test_139_is_ignored_by_1_14_and_do_set_actuator_moves_no_motor():
    c = CoreClient(autopilot="px4-1.14")
    for _ in range(50):
        c.send(c.pack(c.mav.set_actuator_control_target_encode(0, 0, 1, 1, [0.5] * 8)))
        c.run(0.01)
    assert c.ap.counts["ignored_139"] == 50 and c.ap.ocm_kind is None
    assert c.command(ARM, 1) == mav.MAV_RESULT_ACCEPTED  # armed in AUTO.LOITER on the ground
    assert c.command(mav.MAV_CMD_DO_SET_ACTUATOR, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0) == mav.MAV_RESULT_ACCEPTED
    c.run(0.5)
    assert c.ap.actuator_set == pytest.approx([0.7] * 6) and c.core.vehicle.landed
    assert np.all(np.abs(np.nan_to_num(c.core.vehicle.commands)) < 0.05)  # idle on the ground
    assert c.command(mav.MAV_CMD_DO_SET_ACTUATOR, math.nan, 0.1, math.nan, math.nan, math.nan, math.nan, 0) == mav.MAV_RESULT_ACCEPTED
    assert c.ap.actuator_set == pytest.approx([0.7, 0.1, 0.7, 0.7, 0.7, 0.7])  # NaN: unchanged
    assert c.command(MODE, 1, 6) == mav.MAV_RESULT_TEMPORARILY_REJECTED  # armed: still no offboard signal


@pytest.mark.parametrize("fc, version", [("px4-1.14", (1, 14, 0)), ("px4-1.13", (1, 13, 3))])
def test_autopilot_version_reports_the_profiles_release(fc, version):
    v = profile_class(fc).FLIGHT_SW_VERSION
    assert ((v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF) == version and v & 0xFF == mav.FIRMWARE_VERSION_TYPE_OFFICIAL


def test_an_outside_client_hovers_level_pushes_sideways_without_tilt_and_lands_softly_on_loss():
    """The pure-core version of the UDP test in test_px4_sitl.py, with numbers."""
    c = CoreClient(autopilot="px4-1.14", params={"COM_OBL_RC_ACT": 4})
    hover = c.core.params["MPC_THR_HOVER"]
    level_offboard_armed(c)
    c.run(1.0, lambda: c.attitude(thrust=(0.0, 0.0, -1.1 * hover)))
    p0, v0, _ = truth(c.core)
    assert p0[2] < -0.2
    c.run(1.0, lambda: c.attitude(thrust=(0.0, 0.05, -hover)))  # 0.05 normalised to the right
    p1, v1, R = truth(c.core)
    assert v1[1] - v0[1] > 0.5 and max(abs(a) for a in roll_pitch_deg(R)) < 1.0
    c.run(20.0)  # the companion stops: Land after COM_OF_LOSS_T, touch-down, disarm
    v = c.core.vehicle
    assert not c.ap.armed and v.touchdowns >= 1 and c.core.max_touchdown_speed < 1.0


def _fly_then_stop(c, side=0.0):
    hover = c.core.params["MPC_THR_HOVER"]
    level_offboard_armed(c)
    c.run(1.0, lambda: c.attitude(thrust=(0.0, 0.0, -1.1 * hover)))
    c.run(1.0, lambda: c.attitude(thrust=(side, 0.0, -hover)))


def test_return_climbs_flies_home_descends_and_lands():
    # NAV_ACC_RAD 0.5: with the rotor and body drag the vehicle stops drifting 1.9-2.1 m from home,
    # inside PX4's default 2 m acceptance radius, which would skip the 'return' phase.
    # MC_YAWRATE_K 0.5: with PX4's default yaw-rate gains this airframe's yaw loop oscillates in
    # Return's descent (yaw rate up to 5.4 rad/s, touch-down at 1.9 m/s): its yaw comes from the
    # tilted thrust, so PX4's normalised yaw torque is a large physical one, and the rotors'
    # 50 ms lag and spin-up reaction torque (near zero thrust they dominate) take the phase margin.
    # With rotor_inertia off it lands at 0.69 m/s; halving the gain gives the same (docs/simulator.md).
    c = CoreClient(autopilot="px4-1.14", params={"COM_OBL_RC_ACT": 3, "RTL_RETURN_ALT": 4.0, "RTL_DESCEND_ALT": 2.0, "MPC_XY_CRUISE": 3.0,
                                                 "NAV_ACC_RAD": 0.5, "MC_YAWRATE_K": 0.5})
    _fly_then_stop(c, side=0.04)
    away, _, _ = truth(c.core)
    assert away[0] > 0.3  # and still moving north when the stream stops
    phases, top = [], 0.0
    for _ in range(100):
        c.run(0.2)
        if c.ap.task is not None and (not phases or phases[-1] != c.ap.task.phase):
            phases.append(c.ap.task.phase)
        top = max(top, -truth(c.core)[0][2])
        if not c.ap.armed:
            break
    p, _, _ = truth(c.core)
    assert phases[:2] == ["climb", "return"] and "land" in phases and 3.4 < top < 4.6
    assert not c.ap.armed and np.hypot(*p[:2]) < 0.5 and c.core.max_touchdown_speed < 1.0


def test_position_mode_without_rc_hovers_where_the_stream_stopped():
    """COM_OBL_RC_ACT 0 (PX4's default): Position mode; without RC its sticks are centred, so it
    holds position, and would until the battery is empty (inferred: no stick input)."""
    c = CoreClient(autopilot="px4-1.14")
    _fly_then_stop(c)
    c.run(1.2)
    assert c.ap.nav == POSCTL and c.ap.base_mode() == 209  # manual | stabilize | custom | armed
    held, _, _ = truth(c.core)
    c.run(8.0)
    p, v, R = truth(c.core)
    assert c.ap.armed and not c.core.vehicle.landed and np.linalg.norm(v) < 0.1 and np.linalg.norm(p - held) < 0.5


@pytest.mark.parametrize(
    "action, gps, expected",
    [(0, True, LAND), (0, False, DESCEND), (1, True, LOITER), (1, False, DESCEND), (2, True, RTL), (3, True, TERMINATION), (4, True, OFFBOARD)],
)
def test_1_13_offboard_loss_chain(action, gps, expected):
    """set_offboard_loss_nav_state: Return -> Hold -> Land, each needing a global position, else
    Descend; Terminate; Lockdown keeps OFFBOARD with the outputs off."""
    c = CoreClient(autopilot="px4-1.13", params={"COM_OBL_ACT": action}, global_position=gps)
    frame = lambda: c.pack(c.mav.set_actuator_control_target_encode(0, 0, 1, 1, [0.0] * 8))  # noqa: E731
    c.run(0.2, frame)
    assert c.command(MODE, 1, 6) == mav.MAV_RESULT_ACCEPTED and c.command(ARM, 1) == mav.MAV_RESULT_ACCEPTED
    c.run(1.2)
    assert c.ap.nav == expected and c.ap.failsafe and any("Failsafe activated" in t for t in c.statustexts())
    if action in (3, 4):
        assert np.all(np.isnan(c.core.vehicle.commands))
    if expected == DESCEND:
        assert decode_custom_mode(c.ap.custom_mode) == (4, 6) and c.ap.base_mode() == 157


def test_a_param_set_reaches_px4s_controllers_and_mav_type_the_heartbeat():
    c = CoreClient(autopilot="px4-1.13")
    c.send(c.pack(c.mav.param_set_encode(1, 1, b"MC_ROLL_P", 3.0, mav.MAV_PARAM_TYPE_REAL32)))
    c.send(c.pack(c.mav.param_set_encode(1, 1, b"MAV_TYPE", 2.0, mav.MAV_PARAM_TYPE_REAL32)))
    c.run(0.01)
    c.ap.stack.run(c.core.vehicle, None, True)
    assert c.ap.stack.att.p[0] == 3.0 and c.ap.MAV_TYPE == 2


def _stream_counts(seconds, **simulator):
    """Messages per second of each hot stream, all asked for at 250 Hz (as the service does)."""
    c = CoreClient(dt=0.004, **simulator)
    names = ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY")
    for name in names:
        c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(getattr(mav, f"MAVLINK_MSG_ID_{name}")), 4000.0)
    c._collect()
    counts = dict.fromkeys(names, 0)
    stamps = {n: [] for n in names}
    for _ in range(int(round(seconds / c.dt))):
        c.core.advance(c.core.time + c.dt)
        for m in c._collect():
            if m.get_type() in counts:
                counts[m.get_type()] += 1
                stamps[m.get_type()].append(getattr(m, "time_boot_ms", None) or m.time_usec // 1000)
    return {n: k / seconds for n, k in counts.items()}, stamps


@pytest.mark.parametrize("fc", ["px4-1.13", "px4-1.14"])
def test_px4_streams_send_only_new_estimates_whatever_rate_is_asked(fc):
    """ATTITUDE_QUATERNION follows vehicle_attitude (every IMU sample, IMU_INTEG_RATE 200 Hz);
    LOCAL_POSITION_NED and ODOMETRY follow the EKF's update (EKF2_PREDICT_US 10 ms): asked for
    at 250 Hz they come at 200 and 100 Hz, each with a newer stamp than the one before."""
    rates, stamps = _stream_counts(2.0, autopilot=fc, physics_rate=1000)
    assert rates["ATTITUDE_QUATERNION"] == pytest.approx(200.0, abs=1.0)
    assert rates["LOCAL_POSITION_NED"] == pytest.approx(100.0, abs=1.0)
    assert rates["ODOMETRY"] == pytest.approx(100.0, abs=1.0)
    for name, ts in stamps.items():
        assert all(b > a for a, b in zip(ts, ts[1:])), name  # never the same sample twice
    # the estimator's period is a parameter: 5 ms makes the position as fresh as the attitude
    rates, _ = _stream_counts(1.0, autopilot=fc, physics_rate=1000, params={"EKF2_PREDICT_US": 5000})
    assert rates["LOCAL_POSITION_NED"] == pytest.approx(200.0, abs=1.0)
    # a rate below the estimator's is kept as asked
    c = CoreClient(dt=0.004, autopilot=fc, physics_rate=1000)
    c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED), 20000.0)
    c._collect()
    n = 0
    for _ in range(250):
        c.core.advance(c.core.time + c.dt)
        n += sum(m.get_type() == "LOCAL_POSITION_NED" for m in c._collect())
    assert n == pytest.approx(50, abs=1)
