"""Motor command map: round trip, monotonicity, dead band, table validation, and a property test."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hexa_offboard.airframe import load_airframe
from hexa_offboard.allocation import Allocator
from hexa_offboard.errors import ConfigError
from hexa_offboard.motors import MotorMap

REAL = "config/airframes/tilted_hex_1p5kg.yaml"
PAPER = "config/airframes/paper_hexarotor.yaml"
TABLE = [[-1.0, -9.0], [-0.5, -2.0], [-0.1, -0.05], [0.0, 0.0], [0.1, 0.08], [0.5, 2.9], [1.0, 12.5]]


def with_motor(af, motor):
    return dataclasses.replace(af, motor_config=motor)


@pytest.fixture(scope="module")
def real():
    """The realistic airframe with a symmetric +-12 N signed-square map (the file has a measured
    table, tested in test_realistic_airframe_map_is_the_published_table): round numbers."""
    af = load_airframe(REAL)
    rotors = tuple(dataclasses.replace(r, thrust_min=-12.0, thrust_max=12.0) for r in af.rotors)
    return dataclasses.replace(af, rotors=rotors, motor_config={"model": "signed_square", "dead_band": 0.05})


def test_realistic_airframe_map_is_the_published_table():
    # Flashhobby A2807 1800KV + Gemfan 7040 on 4S: grams at 40..100 % throttle (the YAML's source).
    af = load_airframe(REAL)
    mm = MotorMap.from_airframe(af)
    grams = [646, 793, 931, 1072, 1280, 1519, 1614]
    u = [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
    np.testing.assert_allclose(mm.command_to_thrust(u[:6]), np.array(grams[:6]) * 9.80665e-3, atol=0.006)
    assert af.thrust_max[0] == pytest.approx(1.614 * 9.80665, abs=0.01)
    # Reverse: 0.6 of forward at the same |command| (assumed, see the YAML).
    np.testing.assert_allclose(-mm.command_to_thrust([-x for x in u[:6]]), 0.6 * mm.command_to_thrust(u[:6]), atol=0.01)
    assert af.thrust_min[0] == pytest.approx(-0.6 * af.thrust_max[0], abs=0.01)


def test_table_command_to_thrust_in_floats_is_the_numpy_one():
    """The scalar path (the service's observer reads the thrust of every command it sends) is
    np.interp's: spin signs, NaN (a motor stop), commands beyond +-1, the dead band."""
    af = load_airframe(REAL)
    mm = MotorMap.from_airframe(af)
    assert mm.model == "table"
    rng = np.random.default_rng(3)
    for _ in range(500):
        c = rng.uniform(-1.3, 1.3, mm.n_rotors)
        c[rng.uniform(size=c.size) < 0.15] = np.nan
        c[rng.uniform(size=c.size) < 0.2] *= 0.06  # around the 0.05 dead band
        np.testing.assert_allclose(mm.command_to_thrust_list(c.tolist()), mm.command_to_thrust(c), rtol=0, atol=1e-12)
    assert mm.command_to_thrust_list([0.049] + [0.0] * 5)[0] == 0.0 < mm.command_to_thrust_list([0.051] + [0.0] * 5)[0] * mm.signs[0]


def test_signed_square_values_and_round_trip(real):
    mm = MotorMap.from_airframe(real)
    assert mm.model == "signed_square" and mm.dead_band == 0.05
    # thrust = 12 u|u|: u = 0.5 -> 3 N, u = -1 -> -12 N
    np.testing.assert_allclose(mm.command_to_thrust([0.5, -1.0, 1.0, -0.5, 0.0, 0.25]), [3, -12, 12, -3, 0, 0.75])
    np.testing.assert_allclose(mm.thrust_to_command([3, -12, 12, -3, 0, 0.75]), [0.5, -1.0, 1.0, -0.5, 0.0, 0.25])
    rng = np.random.default_rng(0)
    for _ in range(200):
        t = rng.uniform(real.thrust_min, real.thrust_max)
        u = mm.thrust_to_command(t)
        back = mm.command_to_thrust(u)
        outside = np.abs(u) >= mm.dead_band
        np.testing.assert_allclose(back[outside], t[outside], rtol=1e-12, atol=1e-12)
        assert np.all(back[~outside] == 0.0)


def test_asymmetric_and_one_directional_limits(real):
    af = load_airframe(PAPER)
    rotors = tuple(dataclasses.replace(r, thrust_min=-4.0, thrust_max=10.0) for r in af.rotors)
    mm = MotorMap.from_airframe(dataclasses.replace(af, rotors=rotors))
    np.testing.assert_allclose(mm.command_to_thrust([1, -1, 0.5, -0.5, 0, 0]), [10, -4, 2.5, -1, 0, 0])
    np.testing.assert_allclose(mm.thrust_to_command([10, -4, 2.5, -1, 0, 0]), [1, -1, 0.5, -0.5, 0, 0])
    rotors = tuple(dataclasses.replace(r, thrust_min=0.0) for r in af.rotors)
    mm = MotorMap.from_airframe(dataclasses.replace(af, rotors=rotors))
    assert np.all(mm.thrust_to_command([-3.0] * 6) == 0.0)  # cannot push: command 0, never negative
    assert np.all(mm.command_to_thrust([-0.7] * 6) == 0.0)


def test_monotonic_and_clamped(real):
    mm = MotorMap.from_airframe(real)
    t = np.linspace(-30, 30, 601)
    u = np.array([mm.thrust_to_command([x] * 6)[0] for x in t])
    assert np.all(np.diff(u) >= 0.0) and u.min() == -1.0 and u.max() == 1.0
    c = np.linspace(-1.5, 1.5, 301)
    f = np.array([mm.command_to_thrust([x] * 6)[0] for x in c])
    assert np.all(np.diff(f) >= 0.0) and f.min() == -12.0 and f.max() == 12.0


def test_dead_band(real):
    mm = MotorMap.from_airframe(real)
    edge = 12.0 * 0.05**2  # the thrust at the band's edge
    u = mm.thrust_to_command([0.99 * edge, -0.99 * edge, 1.01 * edge, -1.01 * edge, 0.0, 1e-12])
    assert list(u[[0, 1, 4, 5]]) == [0.0, 0.0, 0.0, 0.0]
    assert u[2] > 0.05 and u[3] < -0.05
    assert np.all(mm.command_to_thrust([0.049, -0.049, 0.0, 0.01, -0.01, 0.0]) == 0.0)
    assert mm.command_to_thrust([0.051] * 6)[0] == pytest.approx(12 * 0.051**2)


def test_nonfinite_thrust_is_zero_command_and_counted(real):
    mm = MotorMap.from_airframe(real)
    u = mm.thrust_to_command([math.nan, math.inf, -math.inf, 5.0, math.nan, 0.0])
    assert np.all(np.isfinite(u)) and u[0] == u[1] == u[2] == u[4] == 0.0
    assert mm.nonfinite_count == 4
    # NaN on the wire = motor stop: the simulator side makes no thrust
    assert np.all(mm.command_to_thrust([math.nan] * 6) == 0.0)


def test_spin_command_sign(real):
    mm = MotorMap.from_airframe(with_motor(real, {"command_sign": "spin"}))
    np.testing.assert_array_equal(mm.signs, [1, -1, 1, -1, 1, -1])  # from the sign of km
    u = mm.thrust_to_command([3.0] * 6)
    np.testing.assert_allclose(u, [0.5, -0.5, 0.5, -0.5, 0.5, -0.5])
    np.testing.assert_allclose(mm.command_to_thrust(u), [3.0] * 6)
    paper = load_airframe(PAPER)  # gamma = 0: the spins must be given
    with pytest.raises(ConfigError, match="motor.spin"):
        MotorMap.from_airframe(with_motor(paper, {"command_sign": "spin"}))
    mm = MotorMap.from_airframe(with_motor(paper, {"command_sign": "spin", "spin": [1, 1, -1, -1, 1, 1]}))
    np.testing.assert_array_equal(mm.signs, [1, 1, -1, -1, 1, 1])


def test_table_model(real):
    # a propeller that pushes less in reverse: the airframe's limits must lie within the curve
    rotors = tuple(dataclasses.replace(r, thrust_min=-9.0) for r in real.rotors)
    mm = MotorMap.from_airframe(dataclasses.replace(real, rotors=rotors, motor_config={"model": "table", "table": TABLE}))
    np.testing.assert_allclose(mm.command_to_thrust([1.0, -1.0, 0.5, -0.5, 0.0, 0.75]), [12.0, -9.0, 2.9, -2.0, 0.0, 7.7])
    rng = np.random.default_rng(1)
    t = rng.uniform(-9.0, 12.0, size=(100, 6))
    for row in t:
        np.testing.assert_allclose(mm.command_to_thrust(mm.thrust_to_command(row)), row, atol=1e-12)
    u = np.array([mm.thrust_to_command([x] * 6)[0] for x in np.linspace(-15, 15, 301)])
    assert np.all(np.diff(u) >= 0) and u[0] == -1.0 and u[-1] == mm.thrust_to_command([12.0] * 6)[0] < 1.0


def test_table_thrust_scale_per_rotor(real):
    """A built vehicle whose rotors differ from the table (a campaign's truth): rotor i gives
    thrust_scale[i] x the table at every command, within its own (scaled) limits."""
    scale = [1.1, 0.9, 1.0, 1.05, 0.95, 1.0]
    rotors = tuple(dataclasses.replace(r, thrust_min=-9.0 * s, thrust_max=12.0 * s) for r, s in zip(real.rotors, scale))
    af = dataclasses.replace(real, rotors=rotors, motor_config={"model": "table", "table": TABLE, "thrust_scale": scale})
    mm = MotorMap.from_airframe(af)
    np.testing.assert_allclose(mm.command_to_thrust([0.5] * 6), 2.9 * np.array(scale))
    np.testing.assert_allclose(mm.command_to_thrust([1.0] * 6), 12.0 * np.array(scale))  # the scaled limit
    row = np.array([5.0, -3.0, 1.0, 11.0, -7.0, 0.5])
    np.testing.assert_allclose(mm.command_to_thrust(mm.thrust_to_command(row)), row, atol=1e-12)
    with pytest.raises(ConfigError, match="only for model: table"):
        MotorMap.from_airframe(with_motor(real, {"model": "signed_square", "thrust_scale": scale}))


@pytest.mark.parametrize(
    "motor, key, text",
    [
        ({"model": "table", "table": [[0, 0]]}, "motor.table", "at least two"),
        ({"model": "table", "table": [[-1, -9], [0.5, 0], [0.2, 3], [1, 13]]}, "motor.table[2]", "commands must be strictly increasing"),
        ({"model": "table", "table": [[-1, -9], [0, 0], [0.5, 3], [1, 2.5]]}, "motor.table[3]", "monotonic"),
        ({"model": "table", "table": [[-1, -9], [0, 0], [1, 10]]}, "motor.table", "below the airframe's thrust_max"),
        ({"model": "table", "table": [[-1, -9], [0, 0], [1.5, 13]]}, "motor.table[2]", "in [-1, 1]"),
        ({"model": "table", "table": [[-1, -12], [0, "x"], [1, 13]]}, "motor.table[1]", "finite numbers"),
        ({"model": "table", "table": [[-1, -12], [0, 0.5], [1, 13]]}, "motor.table", "zero thrust at command 0"),
        ({"model": "table"}, "motor.table", "missing"),
        ({"model": "cubic"}, "motor.model", "one of"),
        ({"dead_band": 1.2}, "motor.dead_band", "< 1"),
        ({"deadband": 0.1}, "motor.deadband", "unknown key"),
    ],
)
def test_table_and_key_validation(real, motor, key, text):
    with pytest.raises(ConfigError) as exc:
        MotorMap.from_airframe(with_motor(real, motor))
    assert exc.value.key == key and text in str(exc.value)


_ALLOC = Allocator.from_airframe(load_airframe(REAL))
_MAP = MotorMap.from_airframe(load_airframe(REAL))
_ANY = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, math.nan, math.inf, -math.inf]),
)


@settings(max_examples=300, deadline=None)
@given(
    wrench=st.lists(_ANY, min_size=6, max_size=6),
    pf=st.one_of(st.none(), st.lists(_ANY, min_size=3, max_size=3)),
)
def test_property_any_wrench_gives_finite_commands_in_range(wrench, pf):
    res = _ALLOC.allocate(np.array(wrench), priority_force=None if pf is None else np.array(pf))
    assert np.all(np.isfinite(res.thrusts))
    assert np.all(res.thrusts >= _ALLOC.thrust_min) and np.all(res.thrusts <= _ALLOC.thrust_max)
    assert res.finite_input == bool(np.all(np.isfinite(wrench)))
    u = _MAP.thrust_to_command(res.thrusts)
    assert u.shape == (6,) and np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)


@settings(max_examples=200, deadline=None)
@given(st.lists(_ANY, min_size=6, max_size=6))
def test_property_any_thrust_or_command_is_safe(values):
    u = _MAP.thrust_to_command(values)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)
    t = _MAP.command_to_thrust(values)
    assert np.all(np.isfinite(t)) and np.all(t >= _MAP.thrust_min) and np.all(t <= _MAP.thrust_max)


_G = np.array([0.0, 0.0, 9.81])
_AF = load_airframe(REAL)


def _controller():
    from hexa_offboard.control import Gains, GeometricController

    return GeometricController(Gains(2.0, 6.0, np.diag([0.3, 0.3, 0.3, 4.0, 4.0, 4.0])), _AF.mass, _AF.inertia, _G)


_CTRL = _controller()


@settings(max_examples=200, deadline=None)
@given(state=st.lists(_ANY, min_size=18, max_size=18), ref_pos=st.lists(_ANY, min_size=3, max_size=3))
def test_property_any_state_through_controller_allocator_and_motors(state, ref_pos):
    """Garbage states (not rotations, huge, NaN) through the whole output chain: commands stay safe."""
    from hexa_offboard.trajectory import Hover

    pose = np.eye(4)
    pose[:3, 3] = ref_pos
    with np.errstate(all="ignore"):
        wrench = np.array(_CTRL.evaluate_flat(tuple(state), Hover(pose).sample_flat(0.0))[0], dtype=float)
        R = np.array(state[:9]).reshape(3, 3)
        priority = _AF.mass * R.T @ -_G
    res = _ALLOC.allocate(wrench, priority_force=priority)
    assert np.all(np.isfinite(res.thrusts))
    u = _MAP.thrust_to_command(res.thrusts)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)
