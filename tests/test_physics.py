"""The simulator's physics, effect by effect: sign and size against hand calculations.

Vehicle-level tests switch on one effect at a time (PhysicsConfig with the airframe's hardware),
so each number below comes from that effect's formula alone (docs/simulator.md, "Physics").
"""

import dataclasses
import math
import os

import numpy as np
import pytest

from hexa_offboard.airframe import load_airframe
from hexa_offboard.errors import ConfigError
from hexa_offboard.motors import MotorMap
from sim.config import config_from_data
from sim.physics import (
    EFFECTS,
    Battery,
    Inflow,
    PhysicsConfig,
    body_drag_force,
    ground_effect_factor,
    lag_step,
)
from sim.vehicle import Vehicle, yaw_friction_step

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
AIRFRAME = os.path.join(ROOT, "config", "airframes", "tilted_hex_1p5kg.yaml")
PAPER = os.path.join(ROOT, "config", "airframes", "paper_hexarotor.yaml")
G = 9.81


@pytest.fixture(scope="module")
def af():
    return load_airframe(AIRFRAME)


@pytest.fixture(scope="module")
def full(af):
    """The airframe's physics as config/sitl.yaml switches it (every effect the data allows)."""
    return config_from_data({"airframe": AIRFRAME}, "test", ROOT).physics


def only(full, *effects):
    return dataclasses.replace(full, **{e: e in effects for e in EFFECTS})


def hover_thrust(af):
    return af.mass * G / (-af.effectiveness[5]).sum()


def airborne(v, velocity_body=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0), R=np.eye(3), z=-10.0):
    v.x = tuple(np.asarray(R, float).ravel().tolist() + [0.0, 0.0, z] + list(omega) + list(velocity_body))
    v.landed = False


def at_speed(v, commands):
    """Commands held long enough for the rotors to reach them (no lag: tau = 0 here)."""
    v.set_commands(commands)
    v.rotor_wrench(1e-3)


# ------------------------------------------------------------------------------ motor lag


def test_lag_step_is_the_exact_solution_and_its_means():
    tau, h = 0.05, 0.004
    for w0, target in ((0.0, 900.0), (1200.0, 300.0), (800.0, -600.0), (-500.0, 700.0)):
        w1, wm, thrust = lag_step(w0, target, h, tau, 2.0e-6, 1.2e-6)
        s = np.linspace(0.0, h, 200001)
        w = target + (w0 - target) * np.exp(-s / tau)
        assert w1 == pytest.approx(w[-1], rel=1e-12)
        assert wm == pytest.approx(np.trapezoid(w, s) / h, rel=1e-9)
        k = np.where(w >= 0.0, 2.0e-6, 1.2e-6)
        assert thrust == pytest.approx(np.trapezoid(k * w * np.abs(w), s) / h, rel=1e-8, abs=1e-12)
    # no lag: the target at once
    assert lag_step(100.0, -50.0, h, 0.0, 2.0, 1.0) == (-50.0, -50.0, -1.0 * 2500.0)


def test_motor_lag_leaves_no_half_step_lead(af):
    # A climb from rest at a fixed command: the velocity after 0.3 s is the same whether the
    # physics steps at 1 ms or 10 ms, because each step applies the exact mean thrust. With the
    # end-of-step thrust held over the step (the old scheme) the 10 ms run would be ahead by
    # about T'(t) h / 2 integrated, a few cm/s here.
    out = {}
    for h in (0.001, 0.01):
        v = Vehicle(af, motor_time_constant=0.05)
        airborne(v, z=-20.0)
        v.set_commands(np.full(6, 0.5))
        for _ in range(int(round(0.3 / h))):
            v.step(h)
        out[h] = -v.velocity_world()[2]
    # and both match the closed form: thrust(t) = T* (1 - e^(-t/tau))^2, integrated
    T_star = MotorMap.from_airframe(af).command_to_thrust(np.full(6, 0.5))[0]
    tau, t = 0.05, 0.3
    impulse = T_star * (t - 2 * tau * (1 - math.exp(-t / tau)) + tau / 2 * (1 - math.exp(-2 * t / tau)))
    expected = 6 * impulse * -af.effectiveness[5, 0] / af.mass - G * t
    assert out[0.001] == pytest.approx(expected, rel=1e-6)
    assert out[0.01] == pytest.approx(expected, rel=1e-6)


# ------------------------------------------------------------------------------ inflow


def test_inflow_factor_formula(full):
    """Blade element + momentum at a fixed rotor speed, by hand for the 7x4 at 961 rad/s (hover).
    C_T0 = k_T / (rho A R^2) = 3.757e-6 / (1.225 * 0.024829 * 0.0889^2) = 0.01563,
    lambda_i0 = sqrt(C_T0 / 2) = 0.08840, lambda_p = 0.1016 / (2 pi 0.0889) = 0.18189,
    K = C_T0 / (lambda_p - lambda_i0) = 0.16718."""
    inflow = Inflow(full.hardware.propeller, 1.225)
    assert (inflow.ct0, inflow.li0, inflow.lp, inflow.k) == pytest.approx((0.015630, 0.088401, 0.181891, 0.167180), rel=1e-4)
    w = 961.0
    # climbing 5 m/s: lambda_c = 5 / (961 * 0.0889) = 0.058525; b = 2 lambda_c + K = 0.28423;
    # lambda_i = (sqrt(b^2 + 8 K (lambda_p - lambda_c)) - b) / 4 = 0.058150;
    # T / T0 = K (lambda_p - lambda_c - lambda_i) / C_T0 = 0.7539
    assert inflow.factor(5.0, w) == pytest.approx(0.7539, abs=2e-4)
    assert inflow.factor(0.0, w) == pytest.approx(1.0, rel=1e-12)
    pitch_speed = w * 0.1016 / (2 * math.pi)  # 15.54 m/s
    assert inflow.factor(pitch_speed, w) == pytest.approx(0.0, abs=1e-9) and inflow.factor(20.0, w) == 0.0
    assert 1.0 < inflow.factor(-2.0, w) < 1.1  # descent: more thrust
    assert inflow.factor(-20.0, w) == inflow.factor(-inflow.li0 * w * inflow.radius, w)  # held past -v_i0
    # at hover the slope is ~0.66 of the straight line T0 (1 - V / V_p): the induced flow gives way
    slope = (inflow.factor(1e-4, w) - inflow.factor(-1e-4, w)) / 2e-4
    assert slope * pitch_speed == pytest.approx(-0.66, abs=0.01)


def test_inflow_cuts_the_thrust_of_a_climbing_rotor(af, full):
    v = Vehicle(af, motor_time_constant=0.0, physics=only(full, "inflow"))
    # Climbing at 4 m/s (NED up = -z): each axis is 45 deg from vertical, V_a = 4 cos 45.
    airborne(v, velocity_body=(0.0, 0.0, -4.0))
    at_speed(v, np.full(6, 0.5))
    T_static = MotorMap.from_airframe(af).command_to_thrust([0.5])[0]
    omega = math.sqrt(T_static / full.hardware.propeller.thrust_coefficient)
    f = Inflow(full.hardware.propeller, 1.225).factor(4.0 * math.cos(math.pi / 4), omega)
    assert v.thrusts == pytest.approx(np.full(6, T_static * f), rel=1e-9)
    assert 0.9 < f < 0.95


def test_the_issues_runaway_climb_is_bounded(af, full):
    """Issue 14: 85 % on every motor climbed 65 m in 3 s, 43 m/s, above the pitch speed. With
    inflow and drag the climb speed stays below where the thrust vanishes, V_p / cos 45."""
    runs = {}
    for name, physics in (("ideal", PhysicsConfig.ideal()), ("full", full)):
        v = Vehicle(af, motor_time_constant=0.05, physics=physics)
        v.set_commands(np.full(6, 0.85))
        for _ in range(3000):
            v.step(0.001)
        runs[name] = (-v.state.p[2], -v.velocity_world()[2], v)
    h_ideal, vz_ideal, _ = runs["ideal"]
    h, vz, v = runs["full"]
    omega_max = math.sqrt(af.thrust_max[0] / full.hardware.propeller.thrust_coefficient)
    bound = omega_max * 0.1016 / (2 * math.pi) / math.cos(math.pi / 4)  # 46 m/s at full speed
    assert vz_ideal > bound  # the old runaway
    assert vz < 0.4 * bound and h < 0.3 * h_ideal
    assert 10.0 < vz < 20.0 and 15.0 < h < 45.0  # ~15 m/s, ~34 m (battery sag included)


# ------------------------------------------------------------------------------ drag


def test_rotor_drag_opposes_the_in_plane_airspeed(af, full):
    v = Vehicle(af, motor_time_constant=0.0, physics=only(full, "rotor_drag"))
    airborne(v, velocity_body=(2.0, 0.0, 0.0))
    u = MotorMap.from_airframe(af).thrust_to_command(np.full(6, hover_thrust(af)))
    at_speed(v, u)
    w = v.rotor_wrench(1e-3)
    T = v.thrusts[0]
    k_h = full.hardware.propeller.h_force
    # Force x: -k_h T sum_i (1 - u_ix^2) v; the axes' x components are 0, +-0.612 (u_ix^2 = 3/8):
    # sum = 6 - 4 * 3/8 = 4.5. No side or vertical force by symmetry, no torque.
    thrust_force = af.effectiveness[3:] @ v.thrusts
    assert w[3] - thrust_force[0] == pytest.approx(-k_h * T * 4.5 * 2.0, rel=1e-9)
    assert w[4] - thrust_force[1] == pytest.approx(0.0, abs=1e-12)
    assert w[5] - thrust_force[2] == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(w[:3] - af.effectiveness[:3] @ v.thrusts, 0.0, atol=1e-12)
    assert -k_h * T * 4.5 * 2.0 == pytest.approx(-0.94, abs=0.01)  # ~0.94 N at 2 m/s


def test_rotor_drag_damps_yaw(af, full):
    # Yawing at 1 rad/s, each hub moves 0.25 m/s tangentially; for rotor 1 (r = 0.25 x, u =
    # (0, .707, -.707)) the in-plane part of (0, .25, 0) is (0, .125, .125): torque z about
    # r_x F_y = -0.25 * 0.125 k_h T per rotor, six alike.
    v = Vehicle(af, motor_time_constant=0.0, physics=only(full, "rotor_drag"))
    airborne(v, omega=(0.0, 0.0, 1.0))
    at_speed(v, MotorMap.from_airframe(af).thrust_to_command(np.full(6, hover_thrust(af))))
    w = v.rotor_wrench(1e-3)
    tz = w[2] - (af.effectiveness[2] @ v.thrusts)
    assert tz == pytest.approx(-6 * 0.25 * 0.125 * full.hardware.propeller.h_force * v.thrusts[0], rel=1e-9)


def test_body_drag_is_quadratic_per_axis(full):
    area = full.hardware.body.drag_area
    f = body_drag_force((10.0, 0.0, 0.0), area, 1.225)
    assert f == pytest.approx((-0.5 * 1.225 * 10 * 10 * area[0], 0.0, 0.0))  # -1.225 N at 10 m/s
    f = body_drag_force((3.0, 0.0, -4.0), area, 1.225)  # |v| = 5
    assert f == pytest.approx((-0.5 * 1.225 * 5 * 3 * area[0], 0.0, 0.5 * 1.225 * 5 * 4 * area[2]))


# ------------------------------------------------------------------------------ rotor inertia


def test_spin_up_reaction_opposes_the_tilts_yaw_moment(af, full):
    """Raising rotor 1 (sigma = +1, axis (0, .707, -.707)): its tilt yaws the body +z
    ((r x u)_z = +0.177 m), its spin-up reacts with -J_r dOmega/dt s, s = -sigma u, whose z part
    is J_r dOmega/dt u_z < 0: the other way, at once, while the thrust is still building."""
    tau, h = 0.05, 0.001
    v = Vehicle(af, motor_time_constant=tau, physics=only(full, "rotor_inertia"))
    airborne(v)
    mm = MotorMap.from_airframe(af)
    hover = mm.thrust_to_command(np.full(6, hover_thrust(af)))
    v.set_commands(hover)
    for _ in range(3000):
        v.rotor_wrench(h)  # settle the rotors at hover (e^-60)
    w0 = v.rotor_speeds.copy()
    up = hover.copy()
    up[0] = mm.thrust_to_command([hover_thrust(af) + 2.0])[0]
    v.set_commands(up)
    w = v.rotor_wrench(h)
    dw = v.rotor_speeds[0] - w0[0]
    J_r = full.hardware.propeller.inertia
    reaction_z = J_r * dw / h * af.rotors[0].axis[2]  # -J_r dw/h * (-u_z)
    tilt_z = af.effectiveness[2] @ v.thrusts
    assert w[2] == pytest.approx(tilt_z + reaction_z, rel=1e-9)
    assert reaction_z < 0.0 < tilt_z  # opposite signs
    assert abs(reaction_z) > abs(tilt_z)  # and, at first, the reaction wins
    # size: the speed step (target - w0)(1 - e^(-h/tau)) over h, times J_r u_z
    target = math.sqrt(mm.command_to_thrust(up)[0] / full.hardware.propeller.thrust_coefficient)
    assert dw == pytest.approx((target - w0[0]) * (1 - math.exp(-h / tau)), rel=1e-9)


def test_yaw_starts_the_wrong_way_on_this_airframe(af, full):
    # A yaw command through the allocation: the vehicle first turns against it (spin-up
    # reaction), then with it (tilt moment), as the issue says a real one does.
    v = Vehicle(af, motor_time_constant=0.05, physics=only(full, "rotor_inertia"))
    airborne(v)
    mm = MotorMap.from_airframe(af)
    hover = np.full(6, hover_thrust(af))
    v.set_commands(mm.thrust_to_command(hover))
    for _ in range(500):
        v.rotor_wrench(0.001)
    yaw = np.linalg.pinv(af.effectiveness) @ np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    v.set_commands(mm.thrust_to_command(hover + yaw))
    rates = []
    for _ in range(300):
        v.step(0.001)
        rates.append(v.state.omega[2])
    assert min(rates[:20]) < -1e-3 and rates[-1] > 0.5


def test_gyroscopic_torque_is_minus_omega_cross_rotor_momentum(af, full):
    v = Vehicle(af, motor_time_constant=0.0, physics=only(full, "rotor_inertia"))
    thrusts = np.array([3.0, 4.0, 3.5, 3.0, 4.5, 3.2])
    mm = MotorMap.from_airframe(af)
    v.set_commands(mm.thrust_to_command(thrusts))
    airborne(v, omega=(1.0, -0.5, 0.2))
    v.rotor_wrench(1e-3)  # rotors at speed (no lag)
    w = np.array(v.rotor_wrench(1e-3))  # steady: no spin-up term
    J_r = full.hardware.propeller.inertia
    h_r = sum(J_r * v.rotor_speeds[i] * -math.copysign(1.0, r.km) * np.array(r.axis) for i, r in enumerate(af.rotors))
    expected = af.effectiveness[:3] @ v.thrusts - np.cross([1.0, -0.5, 0.2], h_r)
    assert np.allclose(w[:3], expected, rtol=0, atol=1e-12)
    assert np.linalg.norm(np.cross([1.0, -0.5, 0.2], h_r)) > 1e-3  # not negligible here


# ------------------------------------------------------------------------------ battery


def test_battery_sag_closed_form(full):
    b = Battery(full.hardware.battery, 1.0)
    assert b.voltage == pytest.approx(16.8)
    b.step(400.0, 1.0)
    R = full.hardware.battery.internal_resistance
    V = (16.8 + math.sqrt(16.8**2 - 4 * R * 400.0)) / 2
    assert b.voltage == pytest.approx(V) and b.current == pytest.approx(400.0 / V)
    assert b.voltage * b.current == pytest.approx(400.0)
    assert b.consumed_mah == pytest.approx(b.current / 3.6)
    assert b.remaining == pytest.approx(100 * (1 - b.current / (3.6 * full.hardware.battery.capacity_mah)))
    b.step(1e6, 0.001)  # past the pack's limit V_oc^2 / 4R: half the open-circuit voltage
    assert b.voltage == pytest.approx(b.open_circuit_voltage() / 2, rel=1e-3)


def test_battery_sag_scales_thrust_with_voltage_squared(af, full):
    v = Vehicle(af, motor_time_constant=0.0, physics=only(full, "battery"))
    airborne(v)
    u = MotorMap.from_airframe(af).thrust_to_command(np.full(6, hover_thrust(af)))
    v.set_commands(u)
    for _ in range(200):
        v.step(0.001)
    T_table = MotorMap.from_airframe(af).command_to_thrust(u)[0]
    m = full.hardware.motor
    i_motor = m.power_coefficient * abs(v.rotor_speeds[0]) ** 3 / v.battery_voltage
    v_table = m.table_source_voltage - m.table_source_resistance * i_motor
    assert v.thrusts[0] == pytest.approx(T_table * (v.battery_voltage / v_table) ** 2, rel=1e-4)
    # Six motors on one pack sag it more than the one on the test bench: ~4 % short at hover.
    assert 0.94 < v.thrusts[0] / T_table < 0.98
    assert 20.0 < v.battery_current < 30.0 and 16.2 < v.battery_voltage < 16.6
    assert v.battery_remaining < 100.0 and v.battery_consumed_mah > 0.0


def test_battery_attributes_without_a_battery(af):
    v = Vehicle(af)
    assert v.battery_voltage == 16.0 and math.isnan(v.battery_current) and math.isnan(v.battery_remaining)


# ------------------------------------------------------------------------------ ground


def test_ground_effect_factor_formula():
    R = 0.0889
    assert ground_effect_factor(2 * R, R) == pytest.approx(1 / (1 - 1 / 64))
    assert ground_effect_factor(0.01, R) == pytest.approx(4 / 3)  # clamped at z = R / 2
    assert ground_effect_factor(10.0, R) == pytest.approx(1.0, abs=1e-4)


def test_ground_effect_on_the_tilted_rotors_standing(af, full):
    v = Vehicle(af, motor_time_constant=0.0, physics=only(full, "ground_effect"))
    u = MotorMap.from_airframe(af).thrust_to_command(np.full(6, 0.9 * hover_thrust(af)))
    v.set_commands(u)
    v.rotor_wrench(1e-3)
    # hubs 0.12 m up, wake 45 deg from vertical: 0.12 / cos 45 = 0.170 m along it
    z = 0.12 / math.cos(math.pi / 4)
    factor = 1 / (1 - (0.0889 / (4 * z)) ** 2)
    T0 = MotorMap.from_airframe(af).command_to_thrust(u)[0]
    assert v.thrusts == pytest.approx(np.full(6, T0 * factor), rel=1e-9)
    assert 1.015 < factor < 1.02


def test_yaw_friction_holds_then_turns():
    assert yaw_friction_step(0.0, 0.05, 0.1, 0.038, 0.001) == 0.0  # below mu N r: held
    r = yaw_friction_step(0.0, 0.3, 0.1, 0.038, 0.001)
    assert r == pytest.approx(0.001 * 0.2 / 0.038)  # (tau - mu N r) / Jz
    assert yaw_friction_step(0.01, 0.0, 0.1, 0.038, 0.01) == 0.0  # stops, never reverses


def test_yaw_friction_on_the_ground_in_the_vehicle(af, full):
    phys = only(full, "yaw_friction")
    from sim.config import Event

    m, mu, r = af.mass, 0.6, full.hardware.body.gear_radius
    limit = mu * m * G * r  # 1.32 N m: motors idle, the whole weight on the gear
    for torque, turns in ((0.8 * limit, False), (1.5 * limit, True)):
        v = Vehicle(af, ground_friction=mu, physics=phys, events=[Event("wrench", 0.0, torque=(0.0, 0.0, torque), frame="body")])
        for _ in range(200):
            v.step(0.001)
        assert v.landed
        if turns:
            assert v.state.omega[2] == pytest.approx((torque - limit) / af.inertia[2, 2] * 0.2, rel=1e-3)
        else:
            assert v.state.omega[2] == 0.0 and np.allclose(v.state.R, np.eye(3))


def drop(af, physics, speed_down, tilt_deg=0.0, across=0.0):
    v = Vehicle(af, physics=physics)
    R = np.array([[1, 0, 0], [0, math.cos(math.radians(tilt_deg)), -math.sin(math.radians(tilt_deg))],
                  [0, math.sin(math.radians(tilt_deg)), math.cos(math.radians(tilt_deg))]])
    airborne(v, velocity_body=R.T @ np.array([across, 0.0, speed_down]), R=R, z=-0.01)
    v.set_commands(np.zeros(6))
    for _ in range(100):
        v.step(0.001)
    return v


def test_hard_touch_down_is_a_crash_and_stops_the_vehicle(af, full):
    phys = only(full, "crash")
    soft = drop(af, phys, 2.0)
    assert soft.landed and soft.crash is None and soft.touchdowns == 1
    hard = drop(af, phys, 4.0)
    c = hard.crash
    assert c is not None and c.reasons == ("vertical_speed",) and c.vertical_speed == pytest.approx(4.0, abs=0.05)
    assert c.time == pytest.approx(0.0025, abs=0.0015)
    # it stays down, its motors broken: a full command does nothing
    hard.set_commands(np.ones(6))
    for _ in range(500):
        hard.step(0.001)
    assert hard.landed and hard.state.p[2] == 0.0 and np.all(hard.thrusts == 0.0)
    assert np.allclose(hard.state.omega, 0.0) and np.allclose(hard.velocity_world(), 0.0)
    assert drop(af, phys, 1.0, tilt_deg=40.0).crash.reasons == ("tilt",)
    assert drop(af, phys, 1.0, across=2.0).crash.reasons == ("horizontal_speed",)
    assert drop(af, PhysicsConfig.ideal(), 6.0).crash is None  # crash detection off: absorbed


def test_crash_is_in_the_simulators_snapshot(af):
    from sim.server import Simulator

    cfg = config_from_data({"airframe": AIRFRAME}, "test", ROOT)
    sim = Simulator(cfg)
    v = sim.core.vehicle
    airborne(v, velocity_body=(0.0, 0.0, 6.0), z=-0.01)
    sim.core.advance(0.05)
    s = sim.snapshot()
    assert s.crash is not None and s.crash["vertical_speed"] > 5.9 and s.crash["reasons"] == ["vertical_speed"]
    assert "CRASHED" in sim.status_line()
    assert s.battery["voltage"] > 16.0 and s.battery["remaining"] <= 100.0


# ------------------------------------------------------------------------------ configuration


def test_switches_default_to_what_the_airframe_supports(af, full):
    assert full.enabled() == ("rotor_drag", "body_drag", "inflow", "rotor_inertia", "battery", "crash", "yaw_friction")
    paper = config_from_data({"airframe": PAPER}, "test", ROOT).physics  # no hardware section
    assert paper.enabled() == ("crash",)
    with pytest.raises(ConfigError) as exc:
        config_from_data({"airframe": PAPER, "simulator": {"physics": {"battery": True}}}, "test", ROOT)
    assert exc.value.key == "simulator.physics.battery" and "hardware.battery" in exc.value.reason
    with pytest.raises(ConfigError) as exc:
        config_from_data({"airframe": AIRFRAME, "simulator": {"physics": {"rotor_drags": True}}}, "test", ROOT)
    assert exc.value.key == "simulator.physics.rotor_drags"
    on = config_from_data({"airframe": AIRFRAME, "simulator": {"physics": {"ground_effect": True}}}, "test", ROOT).physics
    assert on.ground_effect and "ground_effect" in on.describe()


def test_hardware_section_is_checked_naming_the_airframe_key(tmp_path, af):
    import yaml

    with open(AIRFRAME) as fh:
        data = yaml.safe_load(fh)
    data["hardware"]["propeller"]["pitch"] = -1
    path = tmp_path / "a.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as exc:
        config_from_data({"airframe": str(path)}, "test", ROOT)
    assert exc.value.key == "hardware.propeller.pitch" and exc.value.source == str(path)


def test_motor_time_constant_comes_from_the_airframe_unless_set():
    assert config_from_data({"airframe": AIRFRAME}, "t", ROOT).motor_time_constant == 0.05
    assert config_from_data({"airframe": AIRFRAME, "simulator": {"motor_time_constant": 0.02}}, "t", ROOT).motor_time_constant == 0.02
    assert config_from_data({"airframe": PAPER}, "t", ROOT).motor_time_constant == 0.02
