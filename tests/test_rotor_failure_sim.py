"""One rotor fails mid-flight: what the closed loop (controller + allocator + motors) still holds.

The 1.5 kg tilted hexarotor hovers in NED; rotor 2 stops at t = 1 s (its thrust is 0 whatever it
is commanded) and the allocator is told 50 ms later (the service's detection latency, chosen).
With five rotors M has rank 5: one wrench direction l (Capability.lost_wrench) cannot be made.

Found: torque-first allocation keeps the attitude and the gravity support, so the vehicle holds
its attitude and (nearly) its altitude; but at a level attitude the hover wrench is not in the five rotors'
range, and holding zero torque and full lift leaves a fixed sideways force: the vehicle
accelerates sideways at a rate the geometry predicts. At an attitude whose hover wrench is in the
range (found here from the SVD), it hovers on five rotors and rides out a disturbance, except along
the lost direction, where the disturbance's velocity is never taken back.

The motors here have no command dead band. With the airframe's measured curve (thrust nearly
linear in the command, config/airframes/tilted_hex_1p5kg.yaml) its 5 % dead band is a 0.8 N gap
around zero, and in the level case one of the five rotors is parked at zero thrust: inside the
gap, its small corrections are lost and the attitude settles ~6 deg off instead of < 0.5 deg
(1 % of dead band: ~1 deg). That is the ESC's doing, not the allocator's, so it is left out of
what these tests pin.
"""

import dataclasses

import numpy as np
import pytest

from hexa_offboard.airframe import load_airframe
from hexa_offboard.allocation import Allocator
from hexa_offboard.control import Gains, GeometricController
from hexa_offboard.dynamics import RigidBody, RigidBodyState
from hexa_offboard.motors import MotorMap
from hexa_offboard.se3 import exp_so3, log_so3
from hexa_offboard.simulation import Impulse, StateTap, simulate
from hexa_offboard.trajectory import Hover

pytestmark = pytest.mark.slow

_AF = load_airframe("config/airframes/tilted_hex_1p5kg.yaml")
AF = dataclasses.replace(_AF, motor_config=dict(_AF.motor_config, dead_band=0.0))  # see the docstring
G = np.array([0.0, 0.0, 9.81])  # NED
FAILED = 2
T_FAIL, T_DETECT = 1.0, 1.05
HOME = np.array([0.0, 0.0, -2.0])
DT = 0.002
# Gains for this airframe (J ~ 0.02 kg m^2): attitude ~10 rad/s, position ~2 rad/s, both ~0.7 damped
GAINS = Gains(kp1=2.0, kp2=6.0, kd=np.diag([0.3, 0.3, 0.3, 4.0, 4.0, 4.0]))


def fly(R_ref, duration, fail=True, inform=True, impulses=()):
    body = RigidBody(AF.mass, AF.inertia, G)
    ctrl = StateTap(GeometricController(GAINS, AF.mass, AF.inertia, G))
    alloc = Allocator.from_airframe(AF)
    motors = MotorMap.from_airframe(AF)
    M = AF.effectiveness
    told = []

    def wrench_map(t, wrench):
        if fail and inform and t >= T_DETECT and not told:
            told.append(alloc.set_rotor_failed(FAILED))
        R = np.array(ctrl.x[:9]).reshape(3, 3)
        res = alloc.allocate(wrench, priority_force=AF.mass * R.T @ -G)
        thrusts = motors.command_to_thrust(motors.thrust_to_command(res.thrusts))
        if fail and t >= T_FAIL:
            thrusts[FAILED] = 0.0  # the motor is dead
        return M @ thrusts, {"thrusts": thrusts, "torque_error": float(np.linalg.norm(res.unallocated[:3]))}

    pose = np.eye(4)
    pose[:3, :3] = R_ref
    pose[:3, 3] = HOME
    x0 = RigidBodyState(R_ref, HOME.copy(), np.zeros(3), np.zeros(3))
    res = simulate(body, ctrl, Hover(pose), x0, DT, duration, impulses=impulses, wrench_map=wrench_map)
    att = np.array([np.linalg.norm(log_so3(R_ref.T @ s[:9].reshape(3, 3))) for s in res.state])
    vel = np.array([s[:9].reshape(3, 3) @ s[15:18] for s in res.state])  # world velocity R v
    return res, att, vel, alloc


def lost_direction():
    """Left null vector of the five working rotors' M, computed here independently."""
    keep = [i for i in range(6) if i != FAILED]
    U, s, _ = np.linalg.svd(AF.effectiveness[:, keep])
    assert s[-1] > 1e-6  # rank 5: exactly one direction is lost
    return U[:, -1]


def test_level_hover_keeps_attitude_and_altitude_and_drifts_as_predicted():
    res, att, vel, alloc = fly(np.eye(3), 3.0)
    ell = lost_direction()
    cap = alloc.capability
    assert cap.rank == 5 and cap.lost_rank == 1 and cap.hover_force_radius == 0.0
    assert abs(abs(np.dot(cap.lost_wrench[0], ell)) - 1.0) < 1e-9
    t = res.t
    # attitude holds: a transient from the 50 ms the allocator did not know, then the torque
    # (level 1) is met and the attitude settles
    assert np.degrees(att.max()) < 10.0
    assert np.degrees(att[t >= 2.0].max()) < 0.5
    # gravity support holds: the lift never drops below m g once the allocator knows (the dead
    # band may drop up to 6 x 0.03 N); the altitude feedback above it is level 2, traded against
    # the unreachable sideways request, so the vehicle sinks only slowly
    after = t > T_DETECT + DT
    up = np.array([-(s[:9].reshape(3, 3) @ w[3:])[2] for s, w in zip(res.state, res.applied)])
    assert up[after].min() >= AF.mass * 9.81 - 0.2
    assert np.abs(res.position[:, 2] - HOME[2]).max() < 0.3
    # What is lost: at zero torque and level attitude the five rotors can only make forces f with
    # l_f . f = 0; with full lift (f_z = -m g) the smallest such force has a sideways part, so the
    # vehicle must accelerate sideways at a = f_side / m.
    lf = ell[3:]
    lift = AF.mass * np.linalg.norm(G)  # N, up
    side_dir = lf[:2] / np.linalg.norm(lf[:2])
    f_side = -(lf[2] * -lift) / np.linalg.norm(lf[:2]) * side_dir
    predicted = f_side / AF.mass
    k0, k1 = np.searchsorted(t, 2.0), np.searchsorted(t, 3.0)
    measured = (vel[k1, :2] - vel[k0, :2]) / (t[k1] - t[k0])
    assert np.linalg.norm(predicted) > 3.0  # a real, large effect (about 0.5 g)
    np.testing.assert_allclose(measured, predicted, rtol=0.05, atol=0.05)
    # the allocator did hold the torque exactly while giving up the force
    assert max(res.extras["torque_error"][k0:]) < 1e-6


def test_uninformed_allocator_loses_the_attitude():
    """If the allocator is never told, it keeps commanding the dead rotor: the torque is wrong."""
    res, att, vel, alloc = fly(np.eye(3), 3.0, inform=False)
    assert alloc.capability.rank == 6
    assert np.degrees(att.max()) > 20.0


def _hover_attitude(ell):
    """A reference attitude whose hover wrench [0; -m R^T g] lies in the five rotors' range."""
    lf = ell[3:] / np.linalg.norm(ell[3:])
    e3 = np.array([0.0, 0.0, 1.0])
    tilt = np.arccos(e3 @ lf) - np.pi / 2  # turn the body-frame gravity direction until it is _|_ l_f
    axis = np.cross(e3, lf)
    R_ref = exp_so3(axis / np.linalg.norm(axis) * tilt).T
    assert abs((R_ref.T @ e3) @ lf) < 1e-12
    return R_ref


def test_tilted_hover_on_five_rotors_rejects_a_disturbance_except_along_the_lost_direction():
    ell = lost_direction()
    R_ref = _hover_attitude(ell)
    # there, the six-rotor hover solution already leaves the failed rotor idle (unique inverse)
    hover = Allocator.from_airframe(AF).allocate(np.concatenate([np.zeros(3), AF.mass * R_ref.T @ -G]))
    assert hover.exact and abs(hover.thrusts[FAILED]) < 1e-9
    kick = (Impulse(1.5, angular=(0.01, -0.01, 0.005), linear=(0.3, -0.2, 0.1)),)
    res, att, vel, _ = fly(R_ref, 4.0, impulses=kick)
    nominal, att_n, vel_n, _ = fly(R_ref, 4.0, fail=False, impulses=kick)
    t = res.t
    # attitude and altitude recover after the kick on five rotors, as on six
    assert np.degrees(att[-1]) < 0.5 and np.degrees(att.max()) < 5.0
    assert abs(res.position[-1, 2] - HOME[2]) < 0.02
    assert np.linalg.norm(nominal.position[-1] - HOME) < 0.03  # six rotors: the kick is rejected
    # along the lost direction no restoring force exists: the kick's velocity stays
    lf = ell[3:] / np.linalg.norm(ell[3:])
    k2, k3 = np.searchsorted(t, 3.0), np.searchsorted(t, 4.0)
    R_end = res.state[-1, :9].reshape(3, 3)
    drift = [(R_end.T @ vel[k]) @ lf for k in (k2, k3)]  # body-frame velocity along l_f
    assert abs(drift[0]) > 0.05
    assert drift[1] == pytest.approx(drift[0], rel=0.1)
    assert np.linalg.norm(res.position[-1] - HOME) > 5 * np.linalg.norm(nominal.position[-1] - HOME)


def test_simulate_command_with_allocation_reports_saturation(capsys, tmp_path):
    """`hexa-offboard simulate` with allocation: true adds the allocator's figures and thrust plot."""
    import json
    import os

    import yaml

    from hexa_offboard import cli
    from hexa_offboard.commands.simulate import DEFAULT_CONFIG

    paper = os.path.normpath(DEFAULT_CONFIG)
    with open(paper) as fh:
        cfg = yaml.safe_load(fh)
    cfg["allocation"] = True
    # The paper airframe's +-20 N rotors never saturate on this reference; at +-10 N (torque
    # radius 9.5 N m against the 13.8 N m asked) some steps must.
    with open(os.path.join(os.path.dirname(paper), cfg["airframe"])) as fh:
        weak = yaml.safe_load(fh)
    weak["geometry"]["thrust_max"], weak["geometry"]["thrust_min"] = 10.0, -10.0
    (tmp_path / "weak.yaml").write_text(yaml.safe_dump(weak))
    cfg["airframe"] = str(tmp_path / "weak.yaml")
    path = tmp_path / "alloc.yaml"
    path.write_text(yaml.safe_dump(cfg))
    pytest.importorskip("matplotlib")
    argv = ["simulate", "--config", str(path), "--duration", "3", "--dt", "0.005", "--json", "--out", str(tmp_path), "--plots", str(tmp_path)]
    assert cli.main(argv) == 0
    s = json.loads(capsys.readouterr().out)
    data = np.load(tmp_path / "simulation.npz")
    sat = data["extra_saturated"]
    unalloc = data["extra_unallocated"]
    thrusts = data["extra_thrusts"]
    assert sat.shape == thrusts.shape == (len(data["t_s"]), 6)
    # the summary is what the logged series say
    assert s["saturated_fraction"] == pytest.approx(np.mean(sat.any(axis=1)))
    assert 0.0 < s["saturated_fraction"] < 1.0  # the paper's tumbling start saturates some steps
    assert s["max_unallocated_wrench"]["torque_Nm"] == pytest.approx(np.linalg.norm(unalloc[:, :3], axis=1).max())
    assert s["max_unallocated_wrench"]["force_N"] == pytest.approx(np.linalg.norm(unalloc[:, 3:], axis=1).max())
    af = load_airframe(cfg["airframe"])
    assert np.all(thrusts <= af.thrust_max + 1e-9) and np.all(thrusts >= af.thrust_min - 1e-9)
    assert (tmp_path / "fig10_rotor_thrusts.png").stat().st_size > 10_000
