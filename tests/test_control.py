"""The geometric controller (eq. 31-44): gradient, Lyapunov, invariance, model inversion, fast path."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hexa_offboard import control_reference
from hexa_offboard.control import GeometricController, Gains, Reference, gains_from_section
from hexa_offboard.dynamics import RigidBody, RigidBodyState
from hexa_offboard.errors import ConfigError
from hexa_offboard.se3 import exp_se3, exp_so3, hat, make_pose, spatial_inertia
from hexa_offboard.yamlcheck import Section

M = 0.6
J = np.diag([0.5, 0.5, 2.0])
G_UP = np.array([0.0, 0.0, -9.81])
PAPER_GAINS = Gains(10.0 * np.eye(3), 3.0, np.diag([5.0, 5.0, 5.0, 2.0, 2.0, 2.0]))


def spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


def random_state(rng, scale=1.0):
    return RigidBodyState(exp_so3(rng.normal(size=3) * 2), scale * rng.normal(size=3), rng.normal(size=3), rng.normal(size=3))


def random_reference(rng):
    return Reference(make_pose(exp_so3(rng.normal(size=3) * 2), rng.normal(size=3)), rng.normal(size=6), rng.normal(size=6))


def scaled(gains, k):
    return Gains(k * gains.kp1, k * gains.kp2, gains.kd)


@pytest.mark.parametrize("diagonal", [True, False], ids=["diagonal", "general"])
def test_fast_path_equals_numpy_transcription(diagonal):
    rng = np.random.default_rng(7)
    if diagonal:
        gains, inertia = PAPER_GAINS, J
    else:
        gains, inertia = Gains(spd(rng, 3), 2.5, spd(rng, 6)), spd(rng, 3)
    g = rng.normal(size=3) * 5
    ctrl = GeometricController(gains, M, inertia, g)
    for _ in range(200):
        s, ref = random_state(rng), random_reference(rng)
        W, phi_r, phi_t, Te = control_reference.evaluate(gains, M, inertia, g, s, ref)
        assert np.allclose(ctrl.wrench(s, ref), W, rtol=0, atol=1e-12 * max(1.0, np.abs(W).max()))
        pr, pt, te = ctrl.errors(s, ref)
        assert abs(pr - phi_r) < 1e-12 and abs(pt - phi_t) < 1e-12
        assert np.allclose(te, Te, rtol=0, atol=1e-12)


def proportional_wrench(gains, s, ref):
    """W_p alone: W_ff and W_d do not depend on Kp1, kp2, so W(2 Kp) - W(Kp) = W_p(Kp)."""
    w1 = GeometricController(gains, M, J, G_UP).wrench(s, ref)
    w2 = GeometricController(scaled(gains, 2.0), M, J, G_UP).wrench(s, ref)
    return w2 - w1


def test_proportional_term_is_minus_the_gradient_of_phi():
    """d/de phi(H_e exp(e T)) at e = 0 equals -W_p . T for any body error twist T (eq. 38, 43)."""
    rng = np.random.default_rng(3)
    gains = Gains(spd(rng, 3), 3.0, PAPER_GAINS.kd)
    ctrl = GeometricController(gains, M, J, G_UP)

    def phi(s, ref):
        pr, pt, _ = ctrl.errors(s, ref)
        return pr + pt

    for _ in range(20):
        s, ref = random_state(rng), random_reference(rng)
        Wp = proportional_wrench(gains, s, ref)
        T = rng.normal(size=6)
        eps = 1e-6
        # Moving H_B to H_B exp(e T) moves H_e = H_D^-1 H_B to H_e exp(e T).
        plus, minus = (make_pose(s.R, s.p) @ exp_se3(k * eps * T) for k in (1.0, -1.0))
        sp = RigidBodyState(plus[:3, :3], plus[:3, 3], s.omega, s.v)
        sm = RigidBodyState(minus[:3, :3], minus[:3, 3], s.omega, s.v)
        dphi = (phi(sp, ref) - phi(sm, ref)) / (2 * eps)
        assert dphi == pytest.approx(-Wp @ T, rel=1e-7, abs=1e-8)
        # The printed eq. 43 (-kp2 inside the bracket) fails the same check whenever the force matters.
        Wp_printed = Wp.copy()
        Wp_printed[3:] = -Wp[3:]
        if abs(Wp[3:] @ T[3:]) > 1e-3:
            assert dphi != pytest.approx(-Wp_printed @ T, rel=1e-3)


def test_printed_sign_of_eq43_diverges_and_corrected_sign_converges():
    """Hover with a 0.5 m offset: the printed sign pushes the vehicle away from the set point."""
    body = RigidBody(M, J, G_UP)
    ref = Reference(np.eye(4), np.zeros(6), np.zeros(6))
    s0 = RigidBodyState(np.eye(3), np.array([0.5, 0.0, 0.0]), np.zeros(3), np.zeros(3))
    dt, n = 0.01, 500  # 5 s
    final = {}
    for sign in (1.0, -1.0):
        s = s0
        for _ in range(n):
            W = control_reference.evaluate(PAPER_GAINS, M, J, G_UP, s, ref, proportional_sign=sign)[0]
            s = body.step(s, W, dt)
        final[sign] = np.linalg.norm(s.p)
    assert final[1.0] < 0.01 * 0.5
    assert final[-1.0] > 100 * 0.5


def test_model_inversion_at_zero_error():
    """On the reference, the wrench produces exactly the reference acceleration dT_D."""
    rng = np.random.default_rng(11)
    g = rng.normal(size=3) * 5
    inertia = spd(rng, 3)
    body = RigidBody(M, inertia, g)
    ctrl = GeometricController(Gains(spd(rng, 3), 3.0, spd(rng, 6)), M, inertia, g)
    for _ in range(20):
        ref = random_reference(rng)
        H, T = ref.pose, ref.twist
        s = RigidBodyState(H[:3, :3], H[:3, 3], T[:3], T[3:])
        phi_r, phi_t, Te = ctrl.errors(s, ref)
        assert abs(phi_r) < 1e-13 and phi_t < 1e-26 and np.abs(Te).max() < 1e-13
        assert np.allclose(body.acceleration(s, ctrl.wrench(s, ref)), ref.twist_dot, rtol=0, atol=1e-12)


def test_wrench_is_invariant_under_a_change_of_inertial_frame():
    """H_B -> G H_B, H_D -> G H_D, g -> R_G g: body twists are unchanged, and so is the wrench."""
    rng = np.random.default_rng(5)
    gains = Gains(spd(rng, 3), 3.0, spd(rng, 6))
    for _ in range(20):
        s, ref = random_state(rng), random_reference(rng)
        G = exp_se3(rng.normal(size=6) * 3)
        HB, HD = G @ make_pose(s.R, s.p), G @ ref.pose
        s2 = RigidBodyState(HB[:3, :3], HB[:3, 3], s.omega, s.v)
        ref2 = Reference(HD, ref.twist, ref.twist_dot)
        w1 = GeometricController(gains, M, J, G_UP).wrench(s, ref)
        w2 = GeometricController(gains, M, J, G[:3, :3] @ G_UP).wrench(s2, ref2)
        assert np.allclose(w1, w2, rtol=0, atol=1e-11 * max(1.0, np.abs(w1).max()))


def test_lyapunov_function_decreases_at_the_rate_of_the_damping():
    """Continuous closed loop (controller evaluated inside the integrator): I dT_e/dt = W_p + W_d,
    hence V = phi + 1/2 T_e^T I T_e obeys dV/dt = -T_e^T Kd T_e. Integrate both and compare."""
    body = RigidBody(M, J, G_UP)
    ctrl = GeometricController(PAPER_GAINS, M, J, G_UP)
    I6 = spatial_inertia(M, J)
    Kd = PAPER_GAINS.kd

    def reference(t):  # a smooth, rotating, accelerating reference with exact derivatives
        w = np.array([np.sin(t), 0.5, 0.3 * np.cos(t)])
        dw = np.array([np.cos(t), 0.0, -0.3 * np.sin(t)])
        return w, dw

    # Integrate the reference pose alongside: dR_D = R_D w^, dxi_D = R_D v_D with v_D = [1, 0, 0.2 t].
    def rhs(t, y):
        s = RigidBodyState(y[:9].reshape(3, 3), y[9:12], y[12:15], y[15:18])
        RD, xiD = y[18:27].reshape(3, 3), y[27:30]
        w, dw = reference(t)
        vD, dvD = np.array([1.0, 0.0, 0.2 * t]), np.array([0.0, 0.0, 0.2])
        ref = Reference(make_pose(RD, xiD), np.concatenate([w, vD]), np.concatenate([dw, dvD]))
        W = ctrl.wrench(s, ref)
        _, _, Te = ctrl.errors(s, ref)
        dT = body.acceleration(s, W)
        return np.concatenate(
            [(s.R @ hat(s.omega)).ravel(), s.R @ s.v, dT, (RD @ hat(w)).ravel(), RD @ vD, [Te @ Kd @ Te]]
        )

    s0 = RigidBodyState(exp_so3([1.0, -0.5, 0.8]), np.array([1.0, -1.0, 0.5]), np.array([0.5, -1.0, 2.0]), np.array([1.0, 0.0, -1.0]))
    y0 = np.concatenate([s0.flat(), np.eye(3).ravel(), np.zeros(3), [0.0]])
    ts = np.linspace(0.0, 6.0, 61)
    sol = solve_ivp(rhs, (0.0, 6.0), y0, t_eval=ts, method="DOP853", rtol=1e-11, atol=1e-12)
    V, D = [], sol.y[30]
    for k, t in enumerate(ts):
        y = sol.y[:, k]
        s = RigidBodyState(y[:9].reshape(3, 3), y[9:12], y[12:15], y[15:18])
        w, dw = reference(t)
        ref = Reference(make_pose(y[18:27].reshape(3, 3), y[27:30]), np.concatenate([w, [1.0, 0.0, 0.2 * t]]), np.zeros(6))
        pr, pt, Te = ctrl.errors(s, ref)
        V.append(pr + pt + 0.5 * Te @ I6 @ Te)
    V = np.array(V)
    assert np.all(np.diff(V) < 0.0)
    assert V[-1] < 1e-3 * V[0]
    assert np.allclose(V, V[0] - D, rtol=0, atol=1e-7 * V[0])


def section(data):
    return Section(data, "test.yaml", "gains")


@pytest.mark.parametrize(
    "data, kp1",
    [
        (dict(kp1=10, kp2=3, kd=[5, 5, 5, 2, 2, 2]), 10 * np.eye(3)),
        (dict(kp1=[1, 2, 3], kp2=3, kd=[5, 5, 5, 2, 2, 2]), np.diag([1.0, 2.0, 3.0])),
        (dict(kp1=[[2, 1, 0], [1, 2, 0], [0, 0, 1]], kp2=3, kd=np.diag([5, 5, 5, 2, 2, 2]).tolist()), None),
    ],
)
def test_gains_from_section(data, kp1):
    g = gains_from_section(section(data))
    assert np.allclose(g.kp1, kp1 if kp1 is not None else np.array(data["kp1"]))
    assert g.kp2 == 3.0
    assert np.allclose(g.kd, np.diag([5, 5, 5, 2, 2, 2]))


@pytest.mark.parametrize(
    "data, key",
    [
        (dict(kp1=10, kp2=0, kd=[5, 5, 5, 2, 2, 2]), "gains.kp2"),
        (dict(kp1=-1, kp2=3, kd=[5, 5, 5, 2, 2, 2]), "gains.kp1"),
        (dict(kp1=[[1, 2, 0], [0, 1, 0], [0, 0, 1]], kp2=3, kd=[5, 5, 5, 2, 2, 2]), "gains.kp1"),
        (dict(kp1=[[1, 2, 0], [2, 1, 0], [0, 0, 1]], kp2=3, kd=[5, 5, 5, 2, 2, 2]), "gains.kp1"),
        (dict(kp1=10, kp2=3, kd=[5, 5, 5, 2, 2, -2]), "gains.kd"),
        (dict(kp1=10, kp2=3, kd=[5, 5, 5]), "gains.kd"),
        (dict(kp1=10, kp2=3, kd=[[1] * 6] * 5 + [[1] * 5]), "gains.kd[5]"),
        (dict(kp1=10, kp2=3, kd=[[1] * 6] * 5 + [[1] * 5 + ["x"]]), "gains.kd[5][5]"),
        (dict(kp1=10, kp2=3, kd=[5, 5, 5, 2, 2, 2], kp3=1), "gains.kp3"),
        (dict(kp2=3, kd=[5, 5, 5, 2, 2, 2]), "gains.kp1"),
    ],
)
def test_bad_gains_name_the_key(data, key):
    with pytest.raises(ConfigError) as exc:
        gains_from_section(section(data))
    assert exc.value.key == key


def test_gains_refuse_bad_matrices():
    with pytest.raises(ValueError):
        Gains(np.eye(3), -1.0, np.eye(6))
    with pytest.raises(ValueError):
        Gains(np.eye(3), 1.0, -np.eye(6))


def test_paper_simulation_converges_by_orders_of_magnitude():
    """Section V set-up (non-hovering start, tumbling reference), sampled at 500 Hz, no disturbance."""
    from hexa_offboard.simulation import simulate
    from hexa_offboard.trajectory import PaperTrajectory

    body = RigidBody(M, J, G_UP)
    ctrl = GeometricController(PAPER_GAINS, M, J, G_UP)
    s0 = RigidBodyState(exp_so3([0.6, -0.4, 0.3]), np.zeros(3), np.array([0.5, -0.5, 0.3]), np.array([0.5, 0.0, -0.5]))
    res = simulate(body, ctrl, PaperTrajectory(1.0, 0.5, 1.0), s0, 0.002, 6.0)
    phi = res.phi
    assert phi[-1] < 1e-5 * phi[0]
    # V = phi + 1/2 T_e^T I T_e at whole seconds: decreasing (sampling adds an O(dt) residual)
    I6 = spatial_inertia(M, J)
    V = phi + 0.5 * np.einsum("ij,jk,ik->i", res.twist_error, I6, res.twist_error)
    assert np.all(np.diff(V[::500]) < 0.0)
