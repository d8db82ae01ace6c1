"""The simulator's pure core: physics of the vehicle and ground, the autopilot rules, config.

No sockets here: SimCore/Vehicle and the autopilot profiles are driven with explicit simulated
time (the PX4 profiles' own rules: tests/test_px4_profiles.py).
"""

import math
import os

import numpy as np
import pytest

from hexa_offboard.airframe import load_airframe
from hexa_offboard.errors import ConfigError
from hexa_offboard.motors import MotorMap
from sim.config import DirectionFaults, Event, config_from_data, load_config, parse_event_spec
from sim.faults import DelayLine, make_rngs
from sim.vehicle import Vehicle

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
AIRFRAME = os.path.join(ROOT, "config", "airframes", "tilted_hex_1p5kg.yaml")
G = 9.81


@pytest.fixture(scope="module")
def airframe():
    return load_airframe(AIRFRAME)


def hover_command(airframe, factor=1.0):
    """Equal commands whose total upward thrust is `factor` times the weight."""
    up = -airframe.effectiveness[5]  # the upward share of each rotor's thrust
    per_rotor = factor * airframe.mass * G / up.sum()
    return float(MotorMap.from_airframe(airframe).thrust_to_command(np.full(airframe.n_rotors, per_rotor))[0])


def test_equal_thrusts_of_default_airframe_give_a_pure_upward_force(airframe):
    w = airframe.effectiveness @ np.ones(airframe.n_rotors)
    assert np.allclose(w[:5], 0.0, atol=1e-12)  # no torque, no horizontal force
    assert w[5] < -1.0  # along -z FRD: up
    # And through the motor map: equal commands are equal thrusts.
    thrusts = MotorMap.from_airframe(airframe).command_to_thrust(np.full(6, 0.6))
    assert np.allclose(thrusts, thrusts[0]) and thrusts[0] > 0


def test_vehicle_rests_on_the_ground_and_reads_one_g(airframe):
    v = Vehicle(airframe)
    for _ in range(2000):
        v.step(0.001)
    assert v.landed and v.state.p[2] == 0.0 and v.touchdowns == 0
    assert np.allclose(v.specific_force, [0.0, 0.0, -G])


def test_climb_acceleration_matches_thrust_minus_weight(airframe):
    v = Vehicle(airframe, motor_time_constant=0.0)
    u = 0.7
    v.set_commands(np.full(6, u))
    thrust = MotorMap.from_airframe(airframe).command_to_thrust(np.full(6, u))[0]
    total_up = 6 * thrust * -airframe.effectiveness[5, 0]
    a_up = total_up / airframe.mass - G
    T = 0.5
    for _ in range(500):
        v.step(0.001)
    assert not v.landed
    assert -v.state.p[2] == pytest.approx(0.5 * a_up * T * T, rel=1e-3)
    assert np.allclose(v.state.p[:2], 0.0, atol=1e-9)
    assert np.allclose(v.state.omega, 0.0, atol=1e-9)
    assert np.allclose(v.specific_force, [0, 0, -total_up / airframe.mass], rtol=1e-6)


def test_motor_lag_is_first_order_in_rotor_speed(airframe):
    # The lag is on the rotor speed, integrated exactly: after one time constant the speed is
    # (1 - 1/e) of its target, whatever the step; the thrust is k Omega^2, so (1 - 1/e)^2 of its
    # target, and the thrust reported for a step is its exact mean over the step.
    tau = 0.05
    target = MotorMap.from_airframe(airframe).command_to_thrust(np.full(6, 0.5))[0]
    for h, n in ((0.001, 50), (0.01, 5)):
        v = Vehicle(airframe, motor_time_constant=tau)
        v.set_commands(np.full(6, 0.5))
        for _ in range(n):
            v.step(h)
        assert v.rotor_speeds[0] == pytest.approx((1 - math.exp(-1.0)) * math.sqrt(target / airframe.thrust_max[0]), rel=1e-12)
        # Mean of (1 - e^(-s/tau))^2 over the last step [t0, t0 + h], times the target thrust.
        t0 = tau - h
        def F(s):
            return s + 2 * tau * math.exp(-s / tau) - 0.5 * tau * math.exp(-2 * s / tau)
        assert v.thrusts[0] == pytest.approx(target * (F(tau) - F(t0)) / h, rel=1e-12)


def test_weight_balanced_thrust_does_not_lift_off(airframe):
    v = Vehicle(airframe, motor_time_constant=0.0)
    v.set_commands(np.full(6, hover_command(airframe, 0.999)))
    for _ in range(500):
        v.step(0.001)
    assert v.landed and v.state.p[2] == 0.0


def test_touch_down_is_detected_and_ground_is_not_crossed(airframe):
    v = Vehicle(airframe, motor_time_constant=0.0)
    v.set_commands(np.full(6, 0.7))
    for _ in range(300):
        v.step(0.001)
    v.stop_motors()
    zs = []
    for _ in range(3000):
        v.step(0.001)
        zs.append(v.state.p[2])
    assert max(zs) <= 0.0
    assert v.landed and v.touchdowns == 1
    # It fell from its apex: the touch-down speed is sqrt(2 g h) for the height it reached.
    apex = -min(zs)
    assert v.last_touchdown_speed == pytest.approx(math.sqrt(2 * G * apex), rel=0.02)
    assert np.allclose(v.state.R, np.eye(3), atol=1e-9)


def test_ground_friction_holds_then_slides(airframe):
    mu, m = 0.6, airframe.mass
    held = Vehicle(airframe, ground_friction=mu, events=[Event("wind", 0.0, force=(0.9 * mu * m * G, 0, 0))])
    for _ in range(500):
        held.step(0.001)
    assert held.landed and held.state.p[0] == 0.0
    F = 1.5 * mu * m * G
    slid = Vehicle(airframe, ground_friction=mu, events=[Event("wind", 0.0, force=(F, 0, 0))])
    for _ in range(1000):
        slid.step(0.001)
    a = (F - mu * m * G) / m
    assert slid.landed
    assert slid.velocity_world()[0] == pytest.approx(a * 1.0, rel=1e-3)


def test_world_impulse_changes_momentum_by_its_integral(airframe):
    # An upward push of 40 N for 0.1 s on the disarmed vehicle: net (40 - m g) N while it acts.
    ev = Event("impulse", 0.2, force=(0.0, 0.0, -40.0), duration=0.1)
    v = Vehicle(airframe, events=[ev])
    for _ in range(300):
        v.step(0.001)
    expected = (40.0 - airframe.mass * G) * 0.1 / airframe.mass
    assert -v.velocity_world()[2] == pytest.approx(expected, rel=1e-6)


def test_body_torque_event_spins_about_that_body_axis(airframe):
    v = Vehicle(airframe, motor_time_constant=0.0, events=[Event("wrench", 0.0, torque=(0.0, 0.0, 0.02), frame="body")])
    v.set_commands(np.full(6, hover_command(airframe, 1.2)))
    for _ in range(500):
        v.step(0.001)
    assert not v.landed
    Jz = airframe.inertia[2, 2]
    assert v.state.omega[2] == pytest.approx(0.02 / Jz * 0.5, rel=0.02)


def test_rotor_failure_event_removes_that_rotor(airframe):
    v = Vehicle(airframe, motor_time_constant=0.0, events=[Event("rotor_failure", 0.1, rotor=2)])
    v.set_commands(np.full(6, 0.7))
    for _ in range(300):
        v.step(0.001)
    assert v.failed[1] and v.thrusts[1] == 0.0 and v.thrusts[0] > 0
    # Without rotor 2 the remaining thrusts leave the torque of -M[:, 1] * thrust: it now rotates.
    expected_tau = -airframe.effectiveness[:3, 1]
    w = v.state.omega
    assert np.linalg.norm(w) > 0.1
    assert float(w @ expected_tau) > 0.0


def test_wind_drag_pushes_towards_the_wind_velocity(airframe):
    ev = Event("wind", 0.0, velocity=(5.0, 0.0, 0.0), drag=0.5)
    v = Vehicle(airframe, motor_time_constant=0.0, events=[ev])
    v.set_commands(np.full(6, hover_command(airframe, 1.1)))
    for _ in range(1000):
        v.step(0.001)
    assert not v.landed and v.velocity_world()[0] > 0.5


def test_delay_line_is_seeded_and_order_preserving():
    def run(seed):
        line = DelayLine(DirectionFaults(loss=0.3, latency=0.05, jitter=0.02), make_rngs(seed)["tx"])
        kept = [i for i in range(1000) if line.push(i * 0.001, i)]
        out = []
        for k in range(1200):
            out.extend(line.pop_due(k * 0.001))
        return kept, out

    kept, out = run(7)
    assert out == kept  # never reordered, everything kept is delivered
    assert 0.25 < 1 - len(kept) / 1000 < 0.35
    assert run(7)[0] == kept and run(8)[0] != kept


def test_delay_line_never_delivers_early():
    line = DelayLine(DirectionFaults(latency=0.1, jitter=0.05), make_rngs(1)["rx"])
    for i in range(100):
        line.push(i * 0.01, i * 0.01)
    for k in range(300):
        now = k * 0.01
        for sent in line.pop_due(now):
            assert now - sent >= 0.1 - 1e-12


def test_sitl_yaml_loads_and_ignores_other_sections(tmp_path):
    cfg = load_config(os.path.join(ROOT, "config", "sitl.yaml"))
    assert cfg.airframe.name == "tilted-hex-1.5kg"
    assert cfg.link("companion").send_to == ("127.0.0.1", 14540)
    assert cfg.link("companion").bind == ("127.0.0.1", 14580)
    assert cfg.link("gcs").send_to == ("127.0.0.1", 14550)
    f = tmp_path / "d.yaml"
    f.write_text(f"airframe: {AIRFRAME}\nservice: {{anything: 1}}\nsimulator: {{physics_rate: 2000}}\n")
    assert load_config(str(f)).physics_rate == 2000


def test_standalone_yaml_and_strict_keys(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(f"airframe: {AIRFRAME}\npacing: {{mode: lockstep}}\n")
    assert load_config(str(f)).pacing == "lockstep"
    bad = tmp_path / "b.yaml"
    bad.write_text(f"airframe: {AIRFRAME}\nsimulator: {{faults: {{rx: {{los: 0.1}}}}}}\n")
    with pytest.raises(ConfigError) as exc:
        load_config(str(bad))
    assert exc.value.key == "simulator.faults.rx.los"
    with pytest.raises(ConfigError) as exc:
        config_from_data({"airframe": AIRFRAME, "simulator": {"params": {"COM_OF_LOSS": 1}}}, "x", ROOT)
    assert "COM_OF_LOSS" in str(exc.value)


def test_event_spec_from_the_command_line(airframe):
    ev = parse_event_spec("type=impulse at=5 force=0,2,0 duration=0.05", airframe.n_rotors)
    assert ev == Event("impulse", 5.0, force=(0.0, 2.0, 0.0), duration=0.05)
    with pytest.raises(ConfigError):
        parse_event_spec("type=rotor_failure at=1 rotor=7", airframe.n_rotors)
    with pytest.raises(ConfigError):
        parse_event_spec("type=impulse at=1 forc=1,2,3", airframe.n_rotors)


def test_docs_simulator_key_table_is_the_generated_one():
    """docs/simulator.md's key table comes from sim/config.py's declaration (same mechanism as the
    service's): regenerate it with `python -m sim.doctable --write`."""
    from sim import config as sim_config

    assert sim_config.DOC_TABLE.committed() == sim_config.DOC_TABLE.generated()
