"""The rigid-body model (eq. 14-15, 21) and its RKMK4 integrator, against physics and closed forms."""

import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from hexa_offboard.dynamics import RigidBody, RigidBodyState
from hexa_offboard.se3 import Ad, ad, exp_so3, hat, make_pose, rot_z, spatial_inertia

J_DIAG = np.diag([0.5, 0.7, 2.0])
J_FULL = np.array([[0.5, 0.05, 0.0], [0.05, 0.7, 0.02], [0.0, 0.02, 2.0]])


def tumbling_state(p=(1.0, -2.0, 3.0)):
    return RigidBodyState(exp_so3([0.3, 0.2, -0.1]), np.array(p), np.array([1.0, 2.0, 3.0]), np.array([0.1, -0.2, 0.3]))


def integrate(body, state, wrench, dt, n):
    x, w = state.flat(), tuple(wrench)
    for _ in range(n):
        x = body.step_flat(x, w, dt)
    return RigidBodyState.from_flat(x)


def test_acceleration_is_eq15_with_the_gravity_wrench_of_eq21():
    """Component form in dynamics.py == I^-1 (ad_T^T I T + Ad_{H_B^B°}^T [0; m g] + W) built from se3."""
    rng = np.random.default_rng(1)
    g = np.array([0.3, -0.4, -9.81])
    body = RigidBody(0.6, J_FULL, g)
    for _ in range(20):
        s = RigidBodyState(exp_so3(rng.normal(size=3)), rng.normal(size=3), rng.normal(size=3), rng.normal(size=3))
        W = rng.normal(size=6)
        I6 = spatial_inertia(0.6, J_FULL)
        T = s.twist()
        Wg = Ad(make_pose(s.R, np.zeros(3))).T @ np.concatenate([np.zeros(3), 0.6 * g])
        expected = np.linalg.solve(I6, ad(T).T @ I6 @ T + Wg + W)
        assert np.allclose(body.acceleration(s, W), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("J", [J_DIAG, J_FULL], ids=["principal", "general"])
def test_free_body_conserves_energy_and_spatial_momentum(J):
    body = RigidBody(0.6, J, [0.0, 0.0, 0.0])
    s0 = tumbling_state()
    s1 = integrate(body, s0, np.zeros(6), 1e-3, 10_000)  # 10 s
    e0, e1 = body.energy(s0), body.energy(s1)
    assert abs(e1 - e0) / e0 < 1e-10
    m0, m1 = body.spatial_momentum(s0), body.spatial_momentum(s1)
    assert np.abs(m1 - m0).max() / np.abs(m0).max() < 1e-10
    assert np.abs(s1.R.T @ s1.R - np.eye(3)).max() < 1e-12
    assert abs(np.linalg.det(s1.R) - 1.0) < 1e-12


@pytest.mark.parametrize("J", [J_DIAG, J_FULL], ids=["principal", "general"])
def test_convergence_order_is_four(J):
    """Halving dt divides the error by ~16 against an independent high-accuracy solution."""
    g = np.array([0.0, 0.0, -9.81])
    body = RigidBody(0.6, J, g)
    s0 = tumbling_state()
    W = np.array([0.1, 0.2, -0.3, 1.0, 2.0, 3.0])

    def rhs(t, y):  # the matrix ODE (14)-(15) with the numpy acceleration
        R = y[:9].reshape(3, 3)
        s = RigidBodyState(R, y[9:12], y[12:15], y[15:18])
        return np.concatenate([(R @ hat(s.omega)).ravel(), R @ s.v, body.acceleration(s, W)])

    T = 1.0
    ref = solve_ivp(rhs, (0.0, T), np.array(s0.flat()), method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    errors = [np.abs(np.array(integrate(body, s0, W, T / n, n).flat()) - ref).max() for n in (25, 50, 100)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(13.0 < r < 20.0 for r in ratios), (errors, ratios)


def test_free_fall_is_exact():
    g = np.array([0.0, 0.0, 9.81])  # NED
    body = RigidBody(1.5, J_DIAG, g)
    R = exp_so3([0.4, -0.3, 1.0])
    V0 = np.array([1.0, -2.0, -3.0])
    s0 = RigidBodyState(R, np.array([0.5, 0.5, -10.0]), np.zeros(3), R.T @ V0)
    t = 2.0
    s1 = integrate(body, s0, np.zeros(6), 0.01, 200)
    assert np.allclose(s1.p, s0.p + V0 * t + 0.5 * g * t * t, rtol=0, atol=1e-11)
    assert np.allclose(s1.velocity_world(), V0 + g * t, rtol=0, atol=1e-12)
    assert np.allclose(s1.R, R, rtol=0, atol=1e-15)


def test_world_force_is_an_extra_constant_acceleration():
    body = RigidBody(2.0, J_DIAG, [0.0, 0.0, -9.81])
    s0 = tumbling_state()
    fw = np.array([1.0, -2.0, 0.5])
    a = s0
    for _ in range(100):
        a = body.step(a, np.zeros(6), 0.01, force_world=fw)
    b = integrate(RigidBody(2.0, J_DIAG, np.array([0.0, 0.0, -9.81]) + fw / 2.0), s0, np.zeros(6), 0.01, 100)
    assert np.allclose(np.array(a.flat()), np.array(b.flat()), rtol=0, atol=1e-12)


def test_spin_with_constant_body_force_matches_closed_form():
    """omega = w0 e_z, body force f in the body x-y plane: the force vector spins in the world."""
    m, w0 = 0.6, 2.0
    body = RigidBody(m, J_DIAG, [0.0, 0.0, 0.0])
    f = np.array([0.3, 0.0, 0.2])
    s0 = RigidBodyState(np.eye(3), np.zeros(3), np.array([0.0, 0.0, w0]), np.zeros(3))
    t = 3.0
    s1 = integrate(body, s0, np.concatenate([np.zeros(3), f]), 1e-3, 3000)
    k = f[0] / (m * w0 * w0)
    expected = np.array([k * (1.0 - math.cos(w0 * t)), k * (w0 * t - math.sin(w0 * t)), 0.5 * f[2] / m * t * t])
    assert np.allclose(s1.R, rot_z(w0 * t), rtol=0, atol=1e-12)
    assert np.allclose(s1.p, expected, rtol=0, atol=1e-10)


def test_constant_body_wrench_from_rest_matches_closed_form():
    """Torque about the principal z axis plus a body force: theta = tau t^2 / (2 Jz), and the
    position is the double integral of R_z(theta(s)) f / m (Fresnel-type, by quadrature)."""
    m, Jz, tau = 0.6, 2.0, 0.8
    body = RigidBody(m, J_DIAG, [0.0, 0.0, 0.0])
    f = np.array([0.3, -0.1, 0.2])
    s0 = RigidBodyState.at_rest()
    t = 2.5
    s1 = integrate(body, s0, np.array([0.0, 0.0, tau, *f]), 1e-3, 2500)
    theta = lambda s: 0.5 * tau / Jz * s * s  # noqa: E731
    acc = lambda s, i: (rot_z(theta(s)) @ f)[i] / m  # noqa: E731
    expected = [quad(lambda s: (t - s) * acc(s, i), 0.0, t, epsabs=1e-14, epsrel=1e-13)[0] for i in range(3)]
    assert np.allclose(s1.omega, [0.0, 0.0, tau / Jz * t], rtol=0, atol=1e-12)
    assert np.allclose(s1.R, rot_z(theta(t)), rtol=0, atol=1e-12)
    assert np.allclose(s1.p, expected, rtol=0, atol=1e-11)


def test_public_step_equals_fast_path():
    body = RigidBody(0.6, J_FULL, [0.0, 0.0, -9.81])
    s0 = tumbling_state()
    w = (0.1, 0.2, 0.3, 1.0, 2.0, 3.0)
    a = body.step(s0, np.array(w), 0.002)
    b = body.step_flat(s0.flat(), w, 0.002)
    assert a.flat() == b


@pytest.mark.parametrize(
    "kwargs",
    [dict(mass=0.0), dict(mass=-1.0), dict(inertia=np.diag([1.0, -1.0, 1.0])), dict(inertia=[[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]), dict(gravity=[0, 9.81])],
)
def test_bad_parameters_are_refused(kwargs):
    args = dict(mass=1.0, inertia=J_DIAG, gravity=[0.0, 0.0, 9.81]) | kwargs
    with pytest.raises(ValueError):
        RigidBody(**args)


@pytest.mark.parametrize("J", [J_DIAG, J_FULL], ids=["principal", "general"])
def test_fast_path_equals_numpy_transcription(J):
    from hexa_offboard.dynamics import step_numpy

    rng = np.random.default_rng(2)
    body = RigidBody(0.6, J, rng.normal(size=3) * 5)
    for h in (1e-3, 0.05):  # the series and the trigonometric branch of the exponential
        for _ in range(20):
            s = RigidBodyState(exp_so3(rng.normal(size=3)), rng.normal(size=3), rng.normal(size=3) * 3, rng.normal(size=3))
            W = rng.normal(size=6)
            a = np.array(body.step(s, W, h).flat())
            b = np.array(step_numpy(body, s, W, h).flat())
            assert np.allclose(a, b, rtol=0, atol=1e-13), np.abs(a - b).max()
