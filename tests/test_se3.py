"""SE(3) maths: round trips, and the paper's identities (24)-(29) checked numerically.

Notation (the paper's, after Stramigioli): T_j^{m,k} is the twist of frame j relative to frame k,
expressed in frame m; H_j^k maps coordinates in j to coordinates in k. The twists here are computed
*physically*, by finite differences of moving frames (angular velocity, and the velocity of the
point of j that momentarily coincides with the origin of m), not from the formulas under test.
"""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from hexa_offboard.se3 import (
    Ad,
    ad,
    exp_se3,
    exp_so3,
    hat,
    hat6,
    inv_pose,
    log_se3,
    log_so3,
    make_pose,
    quat_to_rot,
    rot_to_quat,
    vee,
    vee6,
)

RNG = np.random.default_rng(2024)
H_FD = 1e-5  # central differences: error ~ h^2 * (third derivative) ~ 1e-10


def unit(v):
    return v / np.linalg.norm(v)


def random_rotation(rng):
    return exp_so3(unit(rng.normal(size=3)) * rng.uniform(0.1, math.pi - 0.1))


def random_pose(rng):
    return make_pose(random_rotation(rng), rng.normal(size=3))


def close(a, b, atol):
    """Elementwise |a - b| <= atol (no relative slack)."""
    return np.allclose(a, b, rtol=0.0, atol=atol)


def is_rotation(R, tol=1e-12):
    return close(R.T @ R, np.eye(3), tol) and abs(np.linalg.det(R) - 1.0) < tol


# ------------------------------------------------------------------------- hat / vee


def test_hat_is_the_cross_product_and_vee_inverts_it():
    for _ in range(5):
        w, x = RNG.normal(size=3), RNG.normal(size=3)
        assert close(hat(w) @ x, np.cross(w, x), 1e-15)
        assert close(vee(hat(w)), w, 0.0)
        T = RNG.normal(size=6)
        assert close(vee6(hat6(T)), T, 0.0)


def test_ad_is_the_lie_bracket():
    """ad_{T1} T2 (eq. 20) is the vector of the commutator [T1~, T2~] in se(3)."""
    for _ in range(5):
        T1, T2 = RNG.normal(size=6), RNG.normal(size=6)
        X1, X2 = hat6(T1), hat6(T2)
        assert close(ad(T1) @ T2, vee6(X1 @ X2 - X2 @ X1), 1e-14)


# --------------------------------------------------------------------------- exp / log

# Near pi the axis must come from sym(R) - cos(theta) I = (1 - cos theta) n n^T and theta from
# atan2; a cruder formula loses digits of order pi - theta. These angles pin that.


def near_pi_tol(angle):
    return 1e-8 if angle > math.pi - 1e-2 else 1e-12


@pytest.mark.parametrize(
    "angle",
    [0.0, 1e-12, 1e-8, 1e-5, 1e-3, 0.5, 2.0, math.pi - 1e-3]
    + [math.pi - d for d in (1e-4, 1e-6, 1e-9)],
)
def test_so3_exp_log_round_trip(angle):
    rng = np.random.default_rng(int(angle * 1e6))
    for _ in range(20):
        w = unit(rng.normal(size=3)) * angle
        R = exp_so3(w)
        assert is_rotation(R)
        assert close(R, expm(hat(w)), 1e-12)  # independent: the matrix exponential
        assert close(exp_so3(log_so3(R)), R, near_pi_tol(angle))
        assert close(log_so3(R), w, near_pi_tol(angle))


def test_so3_log_at_exactly_pi_gives_a_valid_axis():
    for n in (np.array([1.0, 0, 0]), unit(np.array([1.0, 2.0, -0.5]))):
        R = 2.0 * np.outer(n, n) - np.eye(3)  # rotation by pi about n
        w = log_so3(R)
        assert np.linalg.norm(w) == pytest.approx(math.pi, abs=1e-12)
        assert close(exp_so3(w), R, 1e-12)


# Just above a Taylor-series switch, 1 - cos(theta) and theta - sin(theta) formed by subtraction
# lose ~8 digits; 1e-4 rad pins the cancellation-free forms.


@pytest.mark.parametrize(
    "angle",
    [0.0, 1e-9, 1e-6, 1e-2, 1.0, 3.0]
    + [1e-4]
    + [math.pi - d for d in (1e-4, 1e-8)],
)
def test_se3_exp_log_round_trip(angle):
    rng = np.random.default_rng(int(angle * 1e6) + 1)
    near_pi = angle > math.pi - 1e-2
    for _ in range(20):
        T = np.concatenate([unit(rng.normal(size=3)) * angle, rng.normal(size=3)])
        H = exp_se3(T)
        assert close(H, expm(hat6(T)), 1e-10)  # independent: the matrix exponential
        assert close(exp_se3(log_se3(H)), H, 1e-8 if near_pi else 1e-10)
        assert close(log_se3(H), T, 1e-6 if near_pi else 1e-9)


# --------------------------------------------------------------------------- quaternions


def test_quaternion_matches_axis_angle():
    """q = (cos(th/2), sin(th/2) n) is the rotation exp(th n~) (w, x, y, z order)."""
    for _ in range(10):
        n, th = unit(RNG.normal(size=3)), RNG.uniform(0.0, math.pi)
        q = np.concatenate([[math.cos(th / 2)], math.sin(th / 2) * n])
        assert close(quat_to_rot(q), exp_so3(th * n), 1e-12)
        assert close(rot_to_quat(exp_so3(th * n)), q, 1e-12)


def test_quaternion_90_degrees_about_z_maps_x_to_y():
    q = np.array([math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)])
    assert close(quat_to_rot(q) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 1e-15)


def test_quaternion_sign_convention_w_nonnegative():
    for _ in range(10):
        q = unit(RNG.normal(size=4))
        back = rot_to_quat(quat_to_rot(q))
        assert back[0] >= 0.0
        assert close(back, q if q[0] >= 0 else -q, 1e-12)  # q and -q are one rotation
    assert close(quat_to_rot(-q), quat_to_rot(q), 1e-15)


def test_quaternion_is_normalised_on_input_and_robust_at_half_turns():
    q = np.array([0.3, -1.2, 0.4, 2.0])
    assert close(quat_to_rot(5.0 * q), quat_to_rot(q), 1e-15) and is_rotation(quat_to_rot(q))
    for n in (np.eye(3)[0], np.eye(3)[1], np.eye(3)[2], unit(np.array([1.0, -1.0, 2.0]))):
        R = exp_so3(math.pi * n)  # w = 0: every branch of Shepperd's method is exercised
        q = rot_to_quat(R)
        assert abs(q[0]) < 1e-12 and close(quat_to_rot(q), R, 1e-12)


# ------------------------------------------------------------------ identities (24)-(29)


def moving_frame(rng):
    """A smooth pose of a frame relative to the inertial frame 0, as a function of time."""
    w0, w1, w2 = rng.normal(size=(3, 3))
    p0, p1, p2 = rng.normal(size=(3, 3))
    return lambda t: make_pose(exp_so3(w0 + w1 * t + 0.3 * w2 * t * t), p0 + p1 * t + p2 * math.sin(t))


def rel(Ha, Hb):
    """H_a^b from H_a^0 and H_b^0."""
    return inv_pose(Hb) @ Ha


def physical_twist(Hj, Hk, Hm, t, h=H_FD):
    """T_j^{m,k}: [angular velocity of j relative to k; velocity relative to k of the point fixed
    in j that is at the origin of m at time t], both expressed in m coordinates."""
    Hjk = lambda s: rel(Hj(s), Hk(s))  # noqa: E731
    Rdot = (Hjk(t + h)[:3, :3] - Hjk(t - h)[:3, :3]) / (2 * h)
    omega_k = vee(Rdot @ Hjk(t)[:3, :3].T)  # angular velocity in k coordinates
    o_m_in_k = rel(Hm(t), Hk(t))[:3, 3]
    p_j = (inv_pose(Hjk(t)) @ np.append(o_m_in_k, 1.0))[:3]  # that point, in j (fixed)
    x = lambda s: (Hjk(s) @ np.append(p_j, 1.0))[:3]  # noqa: E731
    v_k = (x(t + h) - x(t - h)) / (2 * h)
    R_mk = rel(Hk(t), Hm(t))[:3, :3]  # k -> m coordinates
    return np.concatenate([R_mk @ omega_k, R_mk @ v_k])


@pytest.fixture(params=range(4))
def frames(request):
    rng = np.random.default_rng(100 + request.param)
    return moving_frame(rng), moving_frame(rng), moving_frame(rng), rng.uniform(-1.0, 1.0)


def test_24_relative_twists_are_opposite(frames):
    """(24) T_j^{j,k} = -T_k^{j,j}: j moving w.r.t. k, seen from j, is k moving w.r.t. j, reversed."""
    Hj, Hk, _, t = frames
    assert close(physical_twist(Hj, Hk, Hj, t), -physical_twist(Hk, Hj, Hj, t), 1e-7)


def test_25_26_change_of_coordinates(frames):
    """(25) T~_j^{m,k} = H_j^m T~_j^{j,k} H_m^j and (26) T_j^{m,k} = Ad_{H_j^m} T_j^{j,k}: a twist
    is re-expressed in another frame by conjugation, i.e. by the adjoint of eq. 22."""
    Hj, Hk, Hm, t = frames
    T_jjk = physical_twist(Hj, Hk, Hj, t)
    T_jmk = physical_twist(Hj, Hk, Hm, t)
    Hjm = rel(Hj(t), Hm(t))
    assert close(hat6(T_jmk), Hjm @ hat6(T_jjk) @ inv_pose(Hjm), 1e-7)
    assert close(T_jmk, Ad(Hjm) @ T_jjk, 1e-7)


def test_body_twist_is_h_inverse_h_dot(frames):
    """eq. 17: T~_j^{j,k} = H_k^j dH_j^k/dt (the definition the controller and dynamics use)."""
    Hj, Hk, _, t = frames
    Hjk = lambda s: rel(Hj(s), Hk(s))  # noqa: E731
    Hdot = (Hjk(t + H_FD) - Hjk(t - H_FD)) / (2 * H_FD)
    assert close(vee6(inv_pose(Hjk(t)) @ Hdot), physical_twist(Hj, Hk, Hj, t), 1e-7)


def test_27_derivative_of_the_adjoint(frames):
    """(27) d/dt Ad_{H_j^k} = Ad_{H_j^k} ad_{T_j^{j,k}} (the step used for eq. 42)."""
    Hj, Hk, _, t = frames
    AdH = lambda s: Ad(rel(Hj(s), Hk(s)))  # noqa: E731
    dAd = (AdH(t + H_FD) - AdH(t - H_FD)) / (2 * H_FD)
    assert close(dAd, AdH(t) @ ad(physical_twist(Hj, Hk, Hj, t)), 1e-6)


def test_28_adjoint_of_the_inverse():
    """(28) (Ad_{H_j^k})^-1 = Ad_{H_k^j}; and Ad is a homomorphism: Ad_{H1 H2} = Ad_{H1} Ad_{H2}."""
    for _ in range(5):
        H1, H2 = random_pose(RNG), random_pose(RNG)
        assert close(np.linalg.inv(Ad(H1)), Ad(inv_pose(H1)), 1e-12)
        assert close(Ad(H1 @ H2), Ad(H1) @ Ad(H2), 1e-12)


def test_29_ad_changes_coordinates_by_conjugation(frames):
    """(29) ad_{T_j^{m,k}} = Ad_{H_j^m} ad_{T_j^{j,k}} Ad_{H_m^j}."""
    Hj, Hk, Hm, t = frames
    Hjm = rel(Hj(t), Hm(t))
    lhs = ad(physical_twist(Hj, Hk, Hm, t))
    rhs = Ad(Hjm) @ ad(physical_twist(Hj, Hk, Hj, t)) @ Ad(inv_pose(Hjm))
    assert close(lhs, rhs, 1e-6)


def test_wrenches_transform_with_the_transposed_adjoint():
    """Power W.T is frame independent when twists go with Ad(H) and wrenches with Ad(H)^T."""
    H = random_pose(RNG)
    T_b, W_a = RNG.normal(size=6), RNG.normal(size=6)
    T_a = Ad(H) @ T_b
    W_b = Ad(H).T @ W_a
    assert W_a @ T_a == pytest.approx(W_b @ T_b, rel=1e-12)
