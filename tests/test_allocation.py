"""Control allocation: exactness, limits, optimality against scipy, priorities, failures, F_min."""

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import linprog, lsq_linear, minimize
from scipy.spatial import ConvexHull

from hexa_offboard import geometry
from hexa_offboard.airframe import Airframe, Rotor, load_airframe
from hexa_offboard.allocation import Allocator
from hexa_offboard.errors import ConfigError

PAPER = "config/airframes/paper_hexarotor.yaml"
REAL = "config/airframes/tilted_hex_1p5kg.yaml"


def omni_octorotor(thrust=8.0) -> Airframe:
    """8 reversible rotors on the vertices of a cube, axes tangent to the sphere (omnidirectional)."""
    rotors = []
    L = 0.3
    for k, (sx, sy, sz) in enumerate(itertools.product((-1, 1), repeat=3)):
        p = np.array([sx, sy, sz]) * L / math.sqrt(3.0)
        e = np.eye(3)[k % 3]
        axis = np.cross(p, e) + 0.3 * np.cross(p, np.cross(p, e)) / L
        axis /= np.linalg.norm(axis)
        rotors.append(Rotor(tuple(p), tuple(axis), km=0.01 * (-1) ** k, thrust_min=-thrust, thrust_max=thrust))
    return Airframe("omni-octo", 2.0, np.diag([0.05, 0.05, 0.05]), tuple(rotors))


def random_wrenches(rng, n, lo=1.0, hi=40.0):
    return [rng.normal(size=6) * rng.uniform(lo, hi) for _ in range(n)]


def _gravity_part(w, pf):
    n = pf / np.linalg.norm(pf)
    return n, min(n @ w[3:], np.linalg.norm(pf))


def level1_value(M, w, pf, x):
    """Level-1 objective (unit weights): torque error, plus the shortfall below g along n."""
    v = np.sum((M[:3] @ x - w[:3]) ** 2)
    if pf is not None:
        n, g = _gravity_part(w, pf)
        v += max(0.0, g - n @ (M[3:] @ x)) ** 2
    return v


def level1_ref(M, w, pf, lo, hi, x0):
    """scipy's level-1 optimum: lsq_linear without a priority force, SLSQP with its slack."""
    if pf is None:
        ref = lsq_linear(M[:3], w[:3], bounds=(lo, hi), method="bvls", tol=1e-15)
        return np.sum((M[:3] @ ref.x - w[:3]) ** 2)
    n, g = _gravity_part(w, pf)
    k = M.shape[1]
    best = math.inf
    for start in (x0, np.zeros(k), np.clip(np.linalg.pinv(M) @ w, lo, hi)):
        z0 = np.concatenate([start, [max(0.0, g - n @ (M[3:] @ start))]])
        res = minimize(
            lambda z: np.sum((M[:3] @ z[:k] - w[:3]) ** 2) + z[k] ** 2,
            z0,
            jac=lambda z: np.concatenate([2 * M[:3].T @ (M[:3] @ z[:k] - w[:3]), [2 * z[k]]]),
            bounds=list(zip(lo, hi)) + [(0, None)],
            constraints=[{"type": "ineq", "fun": lambda z: np.array([n @ (M[3:] @ z[:k]) + z[k] - g]),
                          "jac": lambda z: np.concatenate([n @ M[3:], [1.0]])[None, :]}],
            method="SLSQP",
            options={"ftol": 1e-15, "maxiter": 2000},
        )
        best = min(best, res.fun)
    return best


def level2_ref(M, w, pf, lo, hi, x):
    """scipy's level-2 optimum ||f_a - f||^2 with level 1 held at the values x gives it."""
    cons = [{"type": "eq", "fun": lambda y: M[:3] @ y - M[:3] @ x, "jac": lambda y: M[:3]}]
    if pf is not None:
        n, g = _gravity_part(w, pf)
        floor = min(n @ (M[3:] @ x), g)  # the shortfall level 1 settled on is kept, not deepened
        cons.append({"type": "ineq", "fun": lambda y: np.array([n @ (M[3:] @ y) - floor]),
                     "jac": lambda y: (n @ M[3:])[None, :]})
    res = minimize(
        lambda y: np.sum((M[3:] @ y - w[3:]) ** 2),
        x0=x,
        jac=lambda y: 2 * M[3:].T @ (M[3:] @ y - w[3:]),
        bounds=list(zip(lo, hi)),
        constraints=cons,
        method="SLSQP",
        options={"ftol": 1e-15, "maxiter": 2000},
    )
    return res.fun


@pytest.fixture(scope="module")
def real():
    return load_airframe(REAL)


def test_exact_inverse_when_feasible(real):
    alloc = Allocator.from_airframe(real)
    rng = np.random.default_rng(1)
    hits = 0
    for _ in range(300):
        lam = rng.uniform(real.thrust_min, real.thrust_max) * 0.999
        w = real.effectiveness @ lam
        res = alloc.allocate(w)
        assert res.exact
        np.testing.assert_allclose(res.thrusts, lam, atol=1e-9)  # six rotors: the unique inverse
        np.testing.assert_allclose(real.effectiveness @ res.thrusts, w, atol=1e-9)
        assert not res.saturated.any()
        hits += 1
    assert hits == 300


def test_limits_always_respected_and_reports_consistent(real):
    alloc = Allocator.from_airframe(real)
    rng = np.random.default_rng(2)
    n_sat = 0
    for w in random_wrenches(rng, 300, 1.0, 300.0):
        pf = rng.normal(size=3) * 10 if rng.uniform() < 0.5 else None
        res = alloc.allocate(w, priority_force=pf)
        assert np.all(res.thrusts >= real.thrust_min) and np.all(res.thrusts <= real.thrust_max)
        np.testing.assert_allclose(res.allocated, real.effectiveness @ res.thrusts, atol=1e-12)
        np.testing.assert_allclose(res.allocated + res.unallocated, w, rtol=0, atol=1e-12 * np.abs(w).max())
        at_limit = np.isclose(res.thrusts, real.thrust_max, atol=1e-9) | np.isclose(res.thrusts, real.thrust_min, atol=1e-9)
        np.testing.assert_array_equal(res.saturated, at_limit)
        assert res.exact == bool(np.max(np.abs(res.unallocated)) < 1e-7)
        if not res.exact:
            n_sat += 1
            assert res.saturated.any()  # an unmet request always leaves some rotor at a limit
    assert n_sat > 100  # the sweep really exercised saturation


def test_single_level_optimal_against_lsq_linear(real):
    """priorities='none': the weighted wrench error, same optimum as scipy's bounded least squares."""
    wt, wf = 4.0, 1.0
    alloc = Allocator.from_airframe(real, priorities="none", torque_weight=wt, force_weight=wf)
    D = np.array([wt] * 3 + [wf] * 3)
    M = real.effectiveness
    rng = np.random.default_rng(3)
    checked = 0
    for w in random_wrenches(rng, 200, 5.0, 80.0):
        res = alloc.allocate(w)
        if res.exact:
            continue
        ref = lsq_linear(D[:, None] * M, D * w, bounds=(real.thrust_min, real.thrust_max), method="bvls", tol=1e-15)
        ours = np.sum((D * (M @ res.thrusts - w)) ** 2)
        theirs = np.sum((D * (M @ ref.x - w)) ** 2)
        assert ours <= theirs * (1 + 1e-9) + 1e-9
        assert theirs <= ours * (1 + 1e-6) + 1e-9
        checked += 1
    assert checked > 100


@pytest.mark.parametrize("with_pf", [False, True])
def test_lexicographic_optimal_against_scipy(real, with_pf):
    """Level 1 matches scipy's optimum; level 2 matches SLSQP with level 1 held.

    SLSQP starts from our own answer for level 2, so it can only confirm (or improve on) it.
    """
    alloc = Allocator.from_airframe(real)
    M, lo, hi = real.effectiveness, real.thrust_min, real.thrust_max
    rng = np.random.default_rng(4 + with_pf)
    checked = 0
    for w in random_wrenches(rng, 80, 2.0, 60.0):
        pf = rng.normal(size=3) * 12 if with_pf else None
        res = alloc.allocate(w, priority_force=pf)
        if res.exact:
            continue
        x = res.thrusts
        o1, r1 = level1_value(M, w, pf, x), level1_ref(M, w, pf, lo, hi, x)
        assert o1 <= r1 + 1e-7 * (1 + r1)
        o2, r2 = np.sum((M[3:] @ x - w[3:]) ** 2), level2_ref(M, w, pf, lo, hi, x)
        assert o2 <= r2 + 1e-6 * (1 + r2)
        checked += 1
    assert checked > 40


def test_priorities_torque_and_gravity_kept_rest_given_up(real):
    """Torque + gravity force feasible, the whole request not: the first two exactly, the rest reduced."""
    alloc = Allocator.from_airframe(real)
    M, lo, hi = real.effectiveness, real.thrust_min, real.thrust_max
    rng = np.random.default_rng(5)
    g_body = real.mass * 9.81 * np.array([0.0, 0.0, -1.0])  # hover force in FRD (up = -z)
    n = g_body / np.linalg.norm(g_body)
    cases = lost_along = 0
    for _ in range(300):
        tau = rng.normal(size=3) * 2.0
        extra = rng.normal(size=3) * rng.uniform(5, 60)
        w = np.concatenate([tau, g_body + extra])
        # Is torque + gravity force feasible on its own? (independent LP)
        feas = linprog(np.zeros(6), A_eq=M, b_eq=np.concatenate([tau, g_body]), bounds=list(zip(lo, hi)))
        if feas.status != 0:
            continue
        res = alloc.allocate(w, priority_force=g_body)
        if res.exact:
            continue
        np.testing.assert_allclose(res.allocated[:3], tau, atol=1e-8)  # torque: exact
        g = min(n @ w[3:], np.linalg.norm(g_body))
        assert n @ res.allocated[3:] >= g - 1e-8  # gravity support: at least g along n
        lost_along += n @ res.allocated[3:] < n @ w[3:] - 1e-6
        # and the rest is as close as the box allows with those two held
        o2, r2 = np.sum(res.unallocated[3:] ** 2), level2_ref(M, w, g_body, lo, hi, res.thrusts)
        assert o2 <= r2 + 1e-6 * (1 + r2)
        cases += 1
    assert cases > 50 and lost_along > 0


def test_priority_force_beats_plain_least_squares(real):
    """A climb command beyond reach plus a torque: torque-first keeps the torque, 'none' does not."""
    g_body = np.array([0.0, 0.0, -real.mass * 9.81])
    w = np.array([1.5, -1.5, 3.0, 10.0, 20.0, -55.0])
    pri = Allocator.from_airframe(real).allocate(w, priority_force=g_body)
    flat = Allocator.from_airframe(real, priorities="none").allocate(w)
    assert not pri.exact and not flat.exact
    np.testing.assert_allclose(pri.allocated[:3], w[:3], atol=1e-9)
    assert -pri.allocated[5] >= -g_body[2] - 1e-9
    assert np.linalg.norm(flat.unallocated[:3]) > 0.1


def test_without_priority_force_torque_comes_first(real):
    alloc = Allocator.from_airframe(real)
    w = np.array([0.5, -0.3, 0.2, 200.0, -50.0, -300.0])  # a force far beyond reach
    res = alloc.allocate(w)
    assert not res.exact
    np.testing.assert_allclose(res.allocated[:3], w[:3], atol=1e-9)


def test_octorotor_min_norm_and_null_space(real):
    af = omni_octorotor()
    assert af.rank == 6
    alloc = Allocator.from_airframe(af)
    M, lo, hi = af.effectiveness, af.thrust_min, af.thrust_max
    rng = np.random.default_rng(7)
    pinv = np.linalg.pinv(M)
    null_used = 0
    for _ in range(300):
        lam = rng.uniform(lo, hi)
        w = M @ lam  # reachable by construction
        res = alloc.allocate(w)
        assert res.exact
        np.testing.assert_allclose(M @ res.thrusts, w, atol=1e-8)
        assert np.all(res.thrusts >= lo) and np.all(res.thrusts <= hi)
        mn = pinv @ w
        if np.all(mn >= lo) and np.all(mn <= hi):
            np.testing.assert_allclose(res.thrusts, mn, atol=1e-9)  # the minimum-norm solution
        else:
            null_used += 1
            # min-norm was out of the box: ours is the smallest exact solution inside it
            ref = minimize(lambda y: y @ y, lam, jac=lambda y: 2 * y, bounds=list(zip(lo, hi)),
                           constraints=[{"type": "eq", "fun": lambda y: M @ y - w, "jac": lambda y: M}],
                           method="SLSQP", options={"ftol": 1e-15, "maxiter": 1000})
            assert res.thrusts @ res.thrusts <= ref.fun + 1e-6 * (1 + ref.fun)
    assert null_used > 20
    # saturated requests on 8 rotors: the level-1 optimum still matches lsq_linear
    for w in random_wrenches(rng, 40, 10.0, 80.0):
        res = alloc.allocate(w)
        assert level1_value(M, w, None, res.thrusts) <= level1_ref(M, w, None, lo, hi, res.thrusts) + 1e-8
        r2 = level2_ref(M, w, None, lo, hi, res.thrusts)
        assert np.sum(res.unallocated[3:] ** 2) <= r2 + 1e-6 * (1 + r2)


def test_rotor_failure(real):
    alloc = Allocator.from_airframe(real)
    cap = alloc.set_rotor_failed(2)
    assert cap.rank == 5 and cap.lost_rank == 1 and cap.failed == (2,)
    assert cap.force_radius < alloc.nominal.force_radius
    M, lo, hi = real.effectiveness, real.thrust_min, real.thrust_max
    rng = np.random.default_rng(8)
    keep = np.array([i for i in range(6) if i != 2])
    for w in random_wrenches(rng, 100, 1.0, 30.0):
        pf = np.array([0.0, 0.0, -14.7])
        res = alloc.allocate(w, priority_force=pf)
        assert res.thrusts[2] == 0.0 and not res.saturated[2]
        assert np.all(res.thrusts >= lo) and np.all(res.thrusts <= hi)
        x = res.thrusts[keep]
        r1 = level1_ref(M[:, keep], w, pf, lo[keep], hi[keep], x)
        assert level1_value(M[:, keep], w, pf, x) <= r1 + 1e-7 * (1 + r1)
    # a wrench the five rotors can make is still met exactly
    lam = np.zeros(6)
    lam[keep] = rng.uniform(lo[keep], hi[keep]) * 0.9
    res = alloc.allocate(M @ lam)
    assert res.exact
    np.testing.assert_allclose(res.thrusts, lam, atol=1e-8)
    # repaired: back to the nominal capability and the exact inverse
    cap = alloc.set_rotor_failed(2, failed=False)
    assert cap.rank == 6 and cap.force_radius == pytest.approx(alloc.nominal.force_radius)
    with pytest.raises(ConfigError):
        alloc.set_rotor_failed(6)


def test_nonfinite_and_huge_requests(real):
    alloc = Allocator.from_airframe(real)
    good = alloc.allocate(np.array([0, 0, 0, 0, 0, -14.7]))
    for bad in ([math.nan, 0, 0, 0, 0, 0], [0, 0, 0, math.inf, 0, 0], [-math.inf] * 6):
        res = alloc.allocate(np.array(bad))
        assert not res.finite_input and not res.exact
        assert np.all(np.isfinite(res.thrusts)) and np.all(res.thrusts == 0.0)
    hold = Allocator.from_airframe(real, nonfinite="hold")
    hold.allocate(np.array([0, 0, 0, 0, 0, -14.7]))
    res = hold.allocate(np.array([math.nan] * 6))
    np.testing.assert_array_equal(res.thrusts, good.thrusts)
    res = alloc.allocate(np.array([1e300, -1e300, 1e300, 1e308, -1e308, 1e308]))
    assert res.finite_input and np.all(np.isfinite(res.thrusts))
    assert np.all(res.thrusts >= real.thrust_min) and np.all(res.thrusts <= real.thrust_max)
    with pytest.raises(ConfigError):
        alloc.allocate(np.zeros(5))


def test_bad_construction():
    with pytest.raises(ConfigError):
        Allocator(np.zeros((5, 6)), -1.0, 1.0)
    with pytest.raises(ConfigError):
        Allocator(np.eye(6), 1.0, 2.0)  # zero thrust must be allowed
    with pytest.raises(ConfigError):
        Allocator(np.eye(6), -1.0, 1.0, priorities="yaw-last")


def _fmin_by_hull(U, lam_max):
    """F_min as the inscribed radius of the force zonotope {U lam : |lam|_inf <= lam_max}."""
    corners = np.array(list(itertools.product((-lam_max, lam_max), repeat=U.shape[1])))
    hull = ConvexHull(corners @ U.T)
    k = int(np.argmin(-hull.equations[:, 3]))
    return float(-hull.equations[k, 3]), hull.equations[k, :3]


def _fmin_eq11(U, lam_max):
    best = math.inf
    n = U.shape[1]
    for i, j in itertools.combinations(range(n), 2):
        c = np.cross(U[:, i], U[:, j])
        if np.linalg.norm(c) < 1e-12:
            continue
        best = min(best, lam_max * sum(abs(c @ U[:, k]) for k in range(n)) / np.linalg.norm(c))
    return best


def test_zero_torque_forces_below_fmin_allocated_exactly():
    """Paper airframe: every force below F_min at zero torque is exact, just above it is not."""
    af = load_airframe(PAPER)
    lam_max = float(af.thrust_max[0])
    U = af.effectiveness[3:]
    fmin_hull, normal = _fmin_by_hull(U, lam_max)
    assert fmin_hull == pytest.approx(_fmin_eq11(U, lam_max), rel=1e-9)
    alloc = Allocator.from_airframe(af)
    # What we found: for the paper's hexagon the zero-torque force set has the same inradius as F_min.
    assert alloc.capability.hover_force_radius == pytest.approx(fmin_hull, rel=1e-9)
    # and the design tool agrees on both numbers
    assert geometry.force_and_torque_radii(af.effectiveness, af.thrust_min, af.thrust_max)[0] == pytest.approx(fmin_hull, rel=1e-9)
    assert geometry.zero_torque_force_radius(af.effectiveness, af.thrust_min, af.thrust_max)[0] == pytest.approx(fmin_hull, rel=1e-9)
    # Fibonacci sphere of directions
    k = np.arange(2000) + 0.5
    phi = np.arccos(1 - 2 * k / k.size)
    th = math.pi * (1 + 5**0.5) * k
    dirs = np.column_stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])
    for d in dirs:
        res = alloc.allocate(np.concatenate([np.zeros(3), 0.999 * fmin_hull * d]))
        assert res.exact
    # just above, in the worst direction (the nearest facet's normal): not reachable with zero torque
    w = np.concatenate([np.zeros(3), 1.001 * fmin_hull * normal])
    res = alloc.allocate(w)
    assert not res.exact
    lp = linprog(np.zeros(6), A_eq=af.effectiveness, b_eq=w, bounds=list(zip(af.thrust_min, af.thrust_max)))
    assert lp.status == 2  # independent LP: infeasible


def test_zero_torque_radius_below_fmin_in_general():
    """For a non-hexagon layout, F_min over-promises: the zero-torque radius is smaller."""
    af = omni_octorotor()
    alloc = Allocator.from_airframe(af)
    U = af.effectiveness[3:]
    lam_max = float(af.thrust_max[0])
    fmin = _fmin_eq11(U, lam_max)
    r0 = alloc.capability.hover_force_radius
    assert r0 < 0.9 * fmin
    assert geometry.zero_torque_force_radius(af.effectiveness, af.thrust_min, af.thrust_max)[0] == pytest.approx(r0, rel=1e-9)
    assert alloc.capability.force_radius == pytest.approx(fmin, rel=1e-9)
    rng = np.random.default_rng(9)
    dirs = rng.normal(size=(300, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    for d in dirs:
        assert alloc.allocate(np.concatenate([np.zeros(3), 0.999 * r0 * d])).exact
    # some force between r0 and F_min is not reachable with zero torque (checked by LP too)
    misses = 0
    for d in dirs:
        w = np.concatenate([np.zeros(3), 0.5 * (r0 + fmin) * d])
        if not alloc.allocate(w).exact:
            lp = linprog(np.zeros(8), A_eq=af.effectiveness, b_eq=w, bounds=list(zip(af.thrust_min, af.thrust_max)))
            assert lp.status == 2
            misses += 1
    assert misses > 0


@pytest.mark.parametrize("failed", [None, 3])
def test_fast_paths_agree_with_the_general_solver(real, failed):
    """Two independent algorithms for the same lexicographic problem: the dual-method projection
    (with the torque-zonotope face when the torque is out of reach) and the primal active set."""
    alloc = Allocator.from_airframe(real)
    if failed is not None:
        alloc.set_rotor_failed(failed)
    rng = np.random.default_rng(10)
    fast = face = 0
    for k in range(300):
        w = np.concatenate([rng.normal(size=3) * rng.uniform(0.1, 12), rng.normal(size=3) * rng.uniform(5, 60)])
        pf = rng.normal(size=3) * 10 if k % 2 else None
        quick = alloc._fast_saturated(w, w.tolist(), pf)
        alloc._warm = None
        general = alloc._saturated(w, pf)
        if quick is None:
            continue
        fast += 1
        face += np.abs(general.unallocated[:3]).max() > 1e-9
        np.testing.assert_allclose(quick.thrusts, general.thrusts, atol=1e-7)
        assert quick.exact == general.exact
        np.testing.assert_array_equal(quick.saturated, general.saturated)
    assert fast > 200 and face > 80  # both routes exercised
    assert alloc.hit_iteration_limit == 0


def _projection_by_enumeration(c, A, b):
    """argmin ||z - c||^2 s.t. A z >= b by trying every active set of independent rows: the one
    whose equality-constrained projection is feasible with multipliers >= 0 is the optimum."""
    d = len(c)
    for k in range(0, d + 1):
        for S in itertools.combinations(range(len(b)), k):
            AS = A[list(S)]
            if k and np.linalg.matrix_rank(AS) < k:
                continue
            lam = np.linalg.solve(AS @ AS.T, b[list(S)] - AS @ c) if k else np.zeros(0)
            z = c + AS.T @ lam
            if np.all(A @ z >= b - 1e-10) and np.all(lam >= -1e-10):
                return z
    return None


@pytest.mark.parametrize("d", [1, 2, 3, 4, 6])
def test_projection_kernel_against_active_set_enumeration(d):
    """The one projection kernel (every solver path uses it, one generated body per dimension)."""
    from hexa_offboard.allocation import project

    rng = np.random.default_rng(d)
    for _ in range(40):
        A = rng.normal(size=(2 * d, d))
        b = -rng.uniform(0.1, 2.0, size=2 * d)  # the origin is strictly feasible: never empty
        c = rng.normal(size=d) * 3.0
        active: list = []
        z = project(c.tolist(), [tuple(r) for r in A.tolist()], b.tolist(), active_out=active)
        ref = _projection_by_enumeration(c, A, b)
        assert z is not None and ref is not None
        assert np.allclose(z, ref, rtol=0, atol=1e-9)
        assert all(abs(A[j] @ z - b[j]) <= 1e-9 for j in active)  # reported active rows are tight


def test_projection_kernel_reports_inconsistent_constraints():
    from hexa_offboard.allocation import project

    assert project([0.0, 0.0], [(1.0, 0.0), (-1.0, 0.0)], [1.0, 1.0]) is None  # x >= 1 and x <= -1


def test_the_float_hot_path_gives_the_numpy_paths_result(real):
    """allocate() with the controller's tuple (ExactAllocation, no numpy on the way) and with an
    array (AllocationResult) agree, field for field, exact or not."""
    alloc = Allocator.from_airframe(real)
    rng = np.random.default_rng(3)
    hover = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -real.mass * 9.81])
    exact_seen = 0
    for scale in (0.1, 1.0, 10.0):
        for _ in range(50):
            w = hover + rng.normal(scale=scale, size=6)
            a, b = alloc.allocate(tuple(w.tolist())), alloc.allocate(w)
            exact_seen += a.exact
            assert a.exact == b.exact and a.finite_input == b.finite_input
            for name in ("thrusts", "allocated", "unallocated", "saturated"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
            assert a.thrust_list == b.thrust_list and list(a.allocated_list) == b.allocated_list
    assert exact_seen > 20
