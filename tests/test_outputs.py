"""The control step and its output stages: per-motor commands and PX4's attitude + 3-D thrust."""

import math
import os

import numpy as np
import pytest

from hexa_offboard.airframe import load_airframe
from hexa_offboard.allocation import Allocator
from hexa_offboard.autopilots import px4
from hexa_offboard.control import Gains, GeometricController
from hexa_offboard.mavlink.codec import ATTITUDE_TARGET_TYPE_MASK, Encoder, decode_attitude_target
from hexa_offboard.mavlink.receiver import new_mavlink
from hexa_offboard.motors import MotorMap
from hexa_offboard.outputs import AttitudeThrustOutput, MotorOutput, make_output
from hexa_offboard.se3 import exp_so3, rot_to_quat
from hexa_offboard.step import ControlStep

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
AF = load_airframe(os.path.join(ROOT, "config", "airframes", "tilted_hex_1p5kg.yaml"))
G = np.array([0.0, 0.0, 9.81])
GAINS = Gains(kp1=np.diag([2.0, 2.0, 2.0]), kp2=13.5, kd=np.diag([0.4, 0.4, 0.55, 9.0, 9.0, 9.0]))


def _flat(R, p, omega=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0)):
    return (*np.asarray(R).ravel().tolist(), *p, *omega, *v)


def _reference(R, p):
    return (*np.asarray(R).ravel().tolist(), *p, *[0.0] * 12)


def test_px4_rotor_parameters_reproduce_our_effectiveness_column_for_column():
    # PX4: moment = CT (p x axis) - CT KM axis, force = CT axis (ActuatorEffectivenessRotors.cpp);
    # ours per newton: [r x u + km u; u]. With CT = thrust_max and KM = -km they must agree.
    rotors = px4.rotor_parameters(AF)
    B = px4.effectiveness(rotors)
    np.testing.assert_allclose(B, AF.effectiveness * AF.thrust_max, rtol=0, atol=1e-12)
    assert [r["KM"] for r in rotors] == [-r.km for r in AF.rotors]


def test_px4_normalised_thrust_gives_the_force_we_asked_for_on_each_axis():
    """Run PX4's normalised allocation (pinv(B), thrust columns divided by scale_a) on a setpoint
    c = F * scale: the actuators produce F, for each axis separately and together."""
    rotors = px4.rotor_parameters(AF)
    B = px4.effectiveness(rotors)
    scale = np.array(px4.thrust_scale(rotors))
    mix = np.linalg.pinv(B)
    mix[:, 3:] /= scale
    for F in ([1.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, 0.0, -14.7], [1.5, -0.7, -12.0]):
        c = np.concatenate([np.zeros(3), np.array(F) * scale])
        u = mix @ c
        np.testing.assert_allclose(B @ u, [0, 0, 0, *F], atol=1e-9)
    # the tilted geometry scales its axes differently: one factor for all three would be wrong
    assert abs(scale[0] - scale[2]) / scale[2] > 0.05
    # by hand for this airframe: pinv of a symmetric tilted hexagon, |column| averaged over 6 rotors
    col_z = np.abs(mix[:, 5] * scale[2])
    assert scale[2] == pytest.approx(col_z.mean(), rel=1e-12)


def test_control_step_matches_controller_and_allocator_built_separately():
    step = ControlStep(AF, GAINS, G, MotorOutput(AF))
    ctrl = GeometricController(GAINS, AF.mass, AF.inertia, G)
    alloc = Allocator.from_airframe(AF)
    motors = MotorMap.from_airframe(AF)
    R = exp_so3([0.1, -0.05, 0.3])
    x, r = _flat(R, (0.1, -0.2, -1.0), (0.2, 0.0, -0.1)), _reference(np.eye(3), (0.0, 0.0, -1.5))
    res = step.run(x, r)
    w = ctrl.evaluate_flat(x, r)[0]
    ref = alloc.allocate(np.array(w), priority_force=R.T @ (-AF.mass * G))
    assert res.wrench == w
    np.testing.assert_allclose(res.allocation.thrusts, ref.thrusts, rtol=0, atol=1e-12)
    assert res.setpoint == motors.thrust_to_command_list(ref.thrusts)
    assert res.pos_err_m == pytest.approx(math.dist((0.1, -0.2, -1.0), (0.0, 0.0, -1.5)))
    assert res.att_err_deg == pytest.approx(math.degrees(np.linalg.norm([0.1, -0.05, 0.3])), rel=1e-9)


def test_attitude_thrust_setpoint_is_the_reference_attitude_and_the_scaled_allocated_force():
    out = make_output("attitude_thrust", AF)
    scale = px4.thrust_scale(px4.rotor_parameters(AF))
    step = ControlStep(AF, GAINS, G, out)
    R_D = exp_so3([0.0, 0.3, 0.5])  # pitched and yawed: the vehicle is to hold it while it hovers
    x, r = _flat(R_D, (0.5, 0.0, -1.5)), _reference(R_D, (0.0, 0.0, -1.5))  # 0.5 m north of the reference
    res = step.run(x, r)
    q, c = res.setpoint[:4], res.setpoint[4:]
    np.testing.assert_allclose(q, rot_to_quat(R_D), atol=1e-12)
    f = res.allocation.allocated[3:]
    np.testing.assert_allclose(c, f * np.array(scale), rtol=1e-12)
    # the force holds the weight and pushes back south, in body axes of the tilted vehicle
    f_world = R_D @ f
    assert f_world[2] == pytest.approx(-AF.mass * 9.81 + 0.0, abs=0.5) and f_world[0] < -1.0
    assert all(-1.0 <= v <= 1.0 for v in c)


def test_attitude_thrust_never_sends_a_nonfinite_value():
    out = AttitudeThrustOutput(AF, (0.02, 0.02, 0.02))

    class _Alloc:
        allocated = np.array([0.0, 0.0, 0.0, math.nan, math.inf, -1e9])

    sp = out.setpoint(_Alloc(), None, _reference(np.eye(3), (0, 0, 0)))
    assert all(math.isfinite(v) for v in sp) and sp[4:] == [0.0, 0.0, -1.0]
    assert out.nonfinite_count == 2
    assert out.idle(None) == [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    R = exp_so3([0.0, 0.0, 1.0])
    np.testing.assert_allclose(out.idle(R.ravel().tolist())[:4], rot_to_quat(R), atol=1e-12)


@pytest.mark.parametrize("signed", [False, True])
def test_attitude_target_packs_the_thrust_body_extension(signed):
    """pymavlink's common.xml lacks thrust_body: our 51-byte payload must parse (CRC extra 49
    covers the extension) and decode back; MAVLink 2 strips trailing zeros, filled back in."""
    from hexa_offboard.signing import SecretKey, SigningConfig, apply_signing

    mav = new_mavlink(1, 191)
    key = SecretKey(bytes(range(32)))
    if signed:
        apply_signing(mav, SigningConfig(enabled=True, key=key), 1.7e9)
    enc = Encoder(mav, 1, 1)
    rx = new_mavlink(1, 1)
    if signed:
        apply_signing(rx, SigningConfig(enabled=True, key=key), 1.7e9)
    for q, tb in (((1.0, 0.0, 0.0, 0.0), (0.1, -0.2, -0.3)), ((0.5, 0.5, 0.5, 0.5), (0.0, 0.25, 0.0))):
        msgs = rx.parse_buffer(enc.attitude_target(4321, q, tb))
        assert len(msgs) == 1 and msgs[0].get_type() == "SET_ATTITUDE_TARGET"
        d = decode_attitude_target(msgs[0])
        assert d["type_mask"] == ATTITUDE_TARGET_TYPE_MASK == 39 and d["time_boot_ms"] == 4321
        np.testing.assert_allclose(d["q"], q, atol=1e-7)
        np.testing.assert_allclose(d["thrust_body"], tb, atol=1e-7)
        assert (d["target_system"], d["target_component"]) == (1, 1)


def test_the_attitude_lead_makes_px4s_p_law_command_the_reference_rate():
    """On the reference, PX4's attitude law (rate_sp = P o 2 imag(q^-1 q_sp)) given the led setpoint
    returns the reference's body rate: the lag of an unled setpoint is gone."""
    from hexa_offboard.autopilots.px4 import attitude_lead
    from hexa_offboard.se3 import quat_from_rot_flat

    P = (6.5, 6.5, 2.8)
    for omega in ((2.0, 0.0, 0.0), (0.0, -4.9, 0.0), (0.0, 0.0, 1.2), (1.0, -2.0, 0.5)):
        lead = attitude_lead(omega, P, (10.0, 10.0, 10.0))
        qe = quat_from_rot_flat(exp_so3(lead).ravel().tolist())  # q^-1 q_sp with q = q_D
        rate_sp = [2.0 * qe[1 + i] * P[i] for i in range(3)]
        np.testing.assert_allclose(rate_sp, omega, atol=1e-12)
    # beyond MC_*RATE_MAX PX4 clips whatever we send: the lead asks for at most the limit
    lead = attitude_lead((9.0, 0.0, 0.0), P, (3.0, 3.0, 3.0))
    qe = quat_from_rot_flat(exp_so3(lead).ravel().tolist())
    assert 2.0 * qe[1] * P[0] == pytest.approx(3.0)


def test_the_led_setpoint_is_the_reference_rotated_by_the_lead():
    """The float quaternion product in the output stage against se3's exp and rotation matrices."""
    from hexa_offboard.autopilots.px4 import attitude_lead

    out = make_output("attitude_thrust", AF, type("AT", (), {"lead": True, "attitude_p": (6.5, 6.5, 2.8), "rate_max_deg_s": (360, 360, 300)})())
    R_D = exp_so3([0.4, -0.9, 2.5])
    omega = (1.5, -3.0, 0.7)
    r = (*R_D.ravel().tolist(), 0.0, 0.0, -1.0, *omega, *[0.0] * 9)
    alloc = Allocator.from_airframe(AF).allocate(np.zeros(6))
    q = out.setpoint(alloc, None, r)[:4]
    lead = attitude_lead(omega, (6.5, 6.5, 2.8), np.radians((360, 360, 300)))
    np.testing.assert_allclose(q, rot_to_quat(R_D @ exp_so3(lead)), atol=1e-12)
