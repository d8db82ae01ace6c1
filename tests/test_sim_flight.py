"""Per-motor offboard flight against the px4-1.13 profile over UDP (#139 through a pass-through
mixer): the PX4 handshake, lift, yaw, and what its offboard-loss failsafe does to that vehicle.

Lockstep pacing: each datagram the client sends (setpoint + TIMESYNC) is one 10 ms step, so
"streamed for a second" means 100 datagrams, whatever the machine's load.
"""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from hexa_offboard.motors import MotorMap
from sim import SimulatorThread
from sim.autopilots.px4_common import decode_custom_mode
from sim.client import MavClient, loopback_config
from sim.physics import EFFECTS
from conftest import LOCKSTEP_STEP

pytestmark = pytest.mark.slow

STEP = LOCKSTEP_STEP


def stream(client, seconds, setpoint):
    t = math.nan
    for _ in range(int(round(seconds / STEP))):
        t = client.tick(*(() if setpoint is None else (setpoint,)))
    return t


def command(client, cmd, *params, setpoint=None):
    client.command_long(cmd, *params)
    msgs = () if setpoint is None else (setpoint,)
    return client.wait_for("COMMAND_ACK", lambda m: m.command == cmd, tick=lambda: client.tick(*msgs)).result


def last_heartbeat(client):
    return client.wait_for("HEARTBEAT", tick=client.tick)


def enter_offboard_armed(client, setpoint):
    stream(client, 1.05, setpoint)
    assert command(client, mav.MAV_CMD_DO_SET_MODE, 1, 6, setpoint=setpoint) == mav.MAV_RESULT_ACCEPTED
    assert command(client, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, setpoint=setpoint) == mav.MAV_RESULT_ACCEPTED


def test_offboard_handshake_and_its_denials(link):
    client, handle = link
    idle = client.actuator_target([0.0] * 6)
    # No setpoints yet: v1.13 refuses the switch, disarmed too (TEMPORARILY_REJECTED), and says why.
    assert command(client, mav.MAV_CMD_DO_SET_MODE, 1, 6) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("OFFBOARD" in m.text for m in client.of("STATUSTEXT"))
    # Modes that need RC, modes not simulated, no custom-mode flag.
    assert command(client, mav.MAV_CMD_DO_SET_MODE, 1, 3, setpoint=idle) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert command(client, mav.MAV_CMD_DO_SET_MODE, 1, 4, 4, setpoint=idle) == mav.MAV_RESULT_DENIED
    assert command(client, mav.MAV_CMD_DO_SET_MODE, 0, 6, setpoint=idle) == mav.MAV_RESULT_DENIED
    # Any fresh offboard_control_mode is enough (no warm-up in PX4: the "> 2 Hz for 1 s" is advice).
    stream(client, 0.05, idle)
    assert command(client, mav.MAV_CMD_DO_SET_MODE, 1, 6, setpoint=idle) == mav.MAV_RESULT_ACCEPTED
    hb = client.wait_for("HEARTBEAT", tick=lambda: client.tick(idle))
    assert decode_custom_mode(hb.custom_mode)[0] == 6 and not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    # Disarmed in OFFBOARD, the setpoints do not reach the motors.
    client.clear()
    stream(client, 0.2, client.actuator_target([0.8] * 6))
    assert all(m.active == 0 for m in client.of("ACTUATOR_OUTPUT_STATUS"))
    assert np.all(np.isnan(handle.snapshot().commands))
    assert command(client, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, setpoint=idle) == mav.MAV_RESULT_ACCEPTED
    hb = client.wait_for("HEARTBEAT", tick=lambda: client.tick(idle))
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mav.MAV_STATE_ACTIVE


def test_equal_commands_lift_the_vehicle_straight_up(link):
    client, handle = link
    up = client.actuator_target([0.65] * 6)
    enter_offboard_armed(client, up)
    client.clear()
    stream(client, 1.0, up)
    pos = [m for m in client.of("LOCAL_POSITION_NED")]
    assert pos[-1].z < pos[0].z - 0.2  # NED z decreases: it climbs
    assert pos[-1].vz < 0
    assert abs(pos[-1].x) < 1e-6 and abs(pos[-1].y) < 1e-6  # a pure upward force
    att = client.of("ATTITUDE_QUATERNION")[-1]
    assert abs(att.yawspeed) < 1e-6 and abs(att.rollspeed) < 1e-6
    outputs = client.of("ACTUATOR_OUTPUT_STATUS")[-1]
    assert outputs.active == 0b111111 and outputs.actuator[0] == pytest.approx(0.65, abs=1e-6)
    assert handle.snapshot().position[2] < 0


@pytest.fixture
def ideal_link():
    """`link` with every effect of sim/physics off: the rigid body and the motors only."""
    client = MavClient()
    handle = SimulatorThread(loopback_config(client.port, lockstep_step=STEP, autopilot="px4-1.13", physics={e: False for e in EFFECTS})).start()
    client.connect(handle.addresses["companion"])
    yield client, handle
    handle.stop()
    client.close()


def test_yaw_torque_turns_the_vehicle_in_the_ned_positive_sense(ideal_link):
    # Ideal physics: the rate is the torque's impulse over Jz (aerodynamic yaw damping, which
    # the next test sees, would make that a bound only).
    client, handle = ideal_link
    af = handle.simulator.config.airframe
    M = af.effectiveness
    tau_z = 0.05  # N m about +z FRD (down): a positive NED yaw rate, clockwise seen from above
    lift = 1.2 * af.mass * 9.81
    thrusts = np.linalg.pinv(M) @ np.array([0.0, 0.0, tau_z, 0.0, 0.0, -lift])
    commands = MotorMap.from_airframe(af).thrust_to_command(thrusts)
    sp = client.actuator_target(commands.tolist())
    enter_offboard_armed(client, sp)
    t_armed = client.tick(sp)
    client.clear()
    t_end = stream(client, 1.0, sp)
    att = client.of("ATTITUDE_QUATERNION")
    assert att[-1].yawspeed > 0.2
    w, x, y, z = att[-1].q1, att[-1].q2, att[-1].q3, att[-1].q4
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert yaw > 0.05
    # Rate = torque impulse / Jz: the torque acts from lift-off (a few motor time constants
    # after arming; on the ground friction holds the yaw) until the last sample.
    full = tau_z / af.inertia[2, 2] * (t_end - t_armed)
    assert 0.85 * full < att[-1].yawspeed <= full


def test_yaw_torque_with_aerodynamics_turns_the_same_way_damped(link):
    # With the rotors' H-force at the hubs and the inflow on the tilted discs, turning is damped:
    # per rad/s about 0.02 N m from the H-force (6 rotors x 0.25 m x 0.125 m x k_h T) and as much
    # from the inflow, so 0.05 N m settles near 1 rad/s with a time constant Jz / c ~ 1 s.
    client, handle = link
    af = handle.simulator.config.airframe
    thrusts = np.linalg.pinv(af.effectiveness) @ np.array([0.0, 0.0, 0.05, 0.0, 0.0, -1.2 * af.mass * 9.81])
    sp = client.actuator_target(MotorMap.from_airframe(af).thrust_to_command(thrusts).tolist())
    enter_offboard_armed(client, sp)
    t_armed = client.tick(sp)
    client.clear()
    t_end = stream(client, 1.0, sp)
    rate = client.of("ATTITUDE_QUATERNION")[-1].yawspeed
    assert 0.2 < rate < 0.8 * 0.05 / af.inertia[2, 2] * (t_end - t_armed)


def test_setpoint_loss_hands_the_pass_through_to_px4s_own_controllers_and_it_crashes(link):
    """What v1.13 does (inferred from the mixer semantics, docs/simulator.md): after COM_OF_LOSS_T
    the failsafe (COM_OBL_ACT 0: Land) runs mc_rate_control, whose roll, pitch, yaw and thrust
    land in actuator_controls_0[0..3], which the pass-through sends to motors 1-4 (5 and 6 get
    0). This is unsafe; the test documents it."""
    client, handle = link
    client.send(client.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.5, mav.MAV_PARAM_TYPE_REAL32))
    assert client.wait_for("PARAM_VALUE", tick=client.tick).param_value == pytest.approx(0.5)
    af = handle.simulator.config.airframe
    climb = np.linalg.pinv(af.effectiveness) @ np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1.25 * af.mass * 9.81])  # 1.25 g up
    up = client.actuator_target(MotorMap.from_airframe(af).thrust_to_command(climb).tolist())
    enter_offboard_armed(client, up)
    t_last = stream(client, 1.2, up)
    assert -handle.snapshot().position[2] > 0.3
    client.clear()
    fs = client.wait_for("STATUSTEXT", lambda m: "Failsafe" in m.text, tick=client.tick, timeout=20)
    assert fs.severity <= mav.MAV_SEVERITY_CRITICAL and client.tick() - t_last >= 0.5
    hb = client.wait_for("HEARTBEAT", tick=client.tick)
    assert decode_custom_mode(hb.custom_mode) == (4, 6) and hb.system_status == mav.MAV_STATE_CRITICAL  # AUTO.LAND
    stream(client, 0.3, None)
    snap = handle.snapshot()
    # motors 5 and 6: controls[4], [5] = 0; motor 4: PX4's collective thrust; 1-3: its torques
    assert snap.commands[4] == 0.0 and snap.commands[5] == 0.0 and snap.commands[3] > 0.05
    assert not np.allclose(snap.commands[:4], snap.commands[0])
    stream(client, 2.0, None)
    R = handle.snapshot().R
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, R[2, 2]))))
    assert tilt > 60.0 or handle.snapshot().touchdowns > 0  # it tumbles (or has already hit the ground)


def test_do_set_actuator_is_latched_but_drives_no_motor_and_gives_no_offboard(link):
    """MAV_CMD_DO_SET_ACTUATOR puts params 1-3 on control group 3 (aux 1-3), which the group-0
    pass-through mixes to no motor; it publishes no offboard_control_mode, and v1.13's commander
    does not answer it."""
    client, handle = link

    def set_actuator(values, index=0):
        return client.mav.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_ACTUATOR, 0, *values, index)

    sp = set_actuator([0.6] * 6)
    stream(client, 1.05, sp)
    assert not client.of("COMMAND_ACK")  # v1.13's commander leaves it to "other parts": no answer
    assert command(client, mav.MAV_CMD_DO_SET_MODE, 1, 6, setpoint=sp) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert handle.simulator.core.autopilot.actuator_set[:3] == pytest.approx([0.6] * 3)  # group 3, aux 1-3
    assert np.all(np.isnan(handle.snapshot().commands))
