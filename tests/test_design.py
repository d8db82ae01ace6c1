"""Wrench-set design maths (paper Section II) against independent methods, and the design command."""

import itertools
import json
import math
import os

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from hexa_offboard import cli, design, geometry
from hexa_offboard.airframe import DEFAULT_SPINS, Airframe, Rotor, load_airframe, paper_hexarotor, tilted_hexagon_rotors

CONFIG = os.path.join(os.path.dirname(__file__), "..", "config", "airframes")
MAGIC = math.atan(math.sqrt(2.0))  # 54.7356 deg: cos^2 = 1/3, see test_case1_optimum_is_a_ridge


def hull_radius(generators, lower, upper):
    """Independent method: inscribed-ball radius about the origin of the hull of all 2^N corners.

    qhull's equations are [unit normal, offset] with normal.x + offset <= 0 inside, so the distance
    from the origin to a facet is -offset.
    """
    G = np.asarray(generators, dtype=float)
    n = len(G)
    corners = np.array(list(itertools.product((0, 1), repeat=n)), dtype=bool)
    lam = np.where(corners, np.broadcast_to(upper, (n,)), np.broadcast_to(lower, (n,)))
    hull = ConvexHull(lam @ G)
    return max(0.0, float(np.min(-hull.equations[:, 3])))


def random_tilts(rng, k):
    return rng.uniform(0.02, math.pi / 2 - 0.02, k), rng.uniform(0.0, math.pi / 2 - 0.02, k)


# ------------------------------------------------------------------- F_min / T_min


def test_radii_match_convex_hull_of_airframe_on_random_tilts():
    """eq. 11-12 (vectorised, paper frame) vs the hull of M's columns built by airframe.py (FRD, loops)."""
    rng = np.random.default_rng(7)
    alphas, betas = random_tilts(rng, 8)
    for L, gamma, lam in ((1.0, 0.0, 1.0), (0.35, 0.02, 7.5), (2.0, 0.3, 1.0)):
        spins = tuple(rng.choice([-1, 1], 6))
        F, T = design.wrench_radii(alphas, betas, L, gamma, spins, lam)  # one vectorised call
        assert F.shape == T.shape == (8,)
        for a, b, f, t in zip(alphas, betas, F, T):
            M = Airframe("x", 1.0, np.eye(3), tilted_hexagon_rotors(L, a, b, gamma, spins, lam)).effectiveness
            assert f == pytest.approx(hull_radius(M[3:].T, -lam, lam), rel=1e-9, abs=1e-12)
            assert t == pytest.approx(hull_radius(M[:3].T, -lam, lam), rel=1e-9, abs=1e-12)


def test_general_radius_with_asymmetric_limits_matches_hull():
    rng = np.random.default_rng(3)
    for n in (4, 6, 8):
        for _ in range(4):
            G = rng.normal(size=(n, 3))
            lo, hi = -rng.uniform(0.1, 2.0, n), rng.uniform(0.1, 2.0, n)
            got = geometry.zonotope_inscribed_radius(G, lo, hi)
            assert got == pytest.approx(hull_radius(G, lo, hi), rel=1e-9)
    # Push-only thrust: with generators in opposing directions the origin can still be inside ...
    assert geometry.zonotope_inscribed_radius(G, 0.1, 1.0) == pytest.approx(hull_radius(G, 0.1, 1.0), rel=1e-9)
    # ... but not when every generator points upward: every force then has f_z > 0.
    G[:, 2] = np.abs(G[:, 2]) + 0.1
    assert geometry.zonotope_inscribed_radius(G, 0.1, 1.0) == 0.0 == hull_radius(G, 0.1, 1.0)


def test_parallel_and_rank_deficient_sets():
    # Opposite rotors of the hexagon have the same axis (u_k = u_{k+3}): parallel pairs span no facet.
    u, _ = design.tilted_hexagon_generators(0.7, 0.0)
    assert np.allclose(u[0], u[3])
    assert geometry.zonotope_inscribed_radius(u) == pytest.approx(hull_radius(u, -1, 1), rel=1e-12)
    # Conventional hexarotor: all axes parallel (rank 1), lever torques in a plane (rank 2) -> 0.
    u0, t0 = design.tilted_hexagon_generators(0.0, 0.0)
    assert geometry.zonotope_inscribed_radius(u0) == 0.0
    assert geometry.zonotope_inscribed_radius(t0) == 0.0
    # With drag the torque set becomes 3-D (yaw from drag only) and the radius is positive.
    _, t_drag = design.tilted_hexagon_generators(0.0, 0.0, gamma=0.05)
    r = geometry.zonotope_inscribed_radius(t_drag)
    assert r > 0 and r == pytest.approx(hull_radius(t_drag, -1, 1), rel=1e-9)
    # Planar generators that are not parallel: rank 2, radius 0 (not a rounding residue).
    planar = np.array([[1, 0, 0], [0, 1, 0], [1, 1, 0], [1, -2, 0.0]])
    assert geometry.zonotope_inscribed_radius(planar) == 0.0


def test_generators_match_airframe_builder_in_paper_frame():
    from hexa_offboard.airframe import tilted_hexagon_axes_flu

    for a, b in ((0.3, 0.0), (0.9, 0.4), (0.0, 1.2)):
        r, u_ref = tilted_hexagon_axes_flu(a, b)
        u, t = design.tilted_hexagon_generators(a, b, arm_length=0.4, gamma=0.01, spins=DEFAULT_SPINS)
        assert np.allclose(u, u_ref, atol=1e-14)
        assert np.allclose(t, np.cross(0.4 * r, u_ref) + 0.01 * np.array(DEFAULT_SPINS)[:, None] * u_ref, atol=1e-14)


# --------------------------------------------------------------------- objective, L, gamma


def test_zeta_does_not_depend_on_L_without_drag_and_alpha_star_is_fixed():
    rng = np.random.default_rng(11)
    a, b = random_tilts(rng, 20)
    F1, T1 = design.wrench_radii(a, b, arm_length=1.0)
    for L in (0.1, 0.7, 4.0):
        F, T = design.wrench_radii(a, b, arm_length=L)
        assert np.allclose(F, F1) and np.allclose(T, L * T1)  # lever arms scale with L
        assert np.allclose(design.objective(F, T, 0.3, L), design.objective(F1, T1, 0.3, 1.0))
    alphas = [design.optimise_tilt(0.5, arm_length=L, grid_step_deg=2.0).alpha for L in (0.1, 1.0, 4.0)]
    # At c_F = 0.5 the slopes of F_min and T_min cancel at the optimum, so zeta is flat to second
    # order there and alpha* is defined to ~sqrt(machine epsilon).
    assert max(alphas) - min(alphas) < 1e-6


def test_with_drag_T_min_depends_on_gamma_over_L_only():
    """t_k = L (r_k/L x u_k + (gamma/L) sigma_k u_k): the identity behind Fig. 6's shape."""
    rng = np.random.default_rng(5)
    a, b = random_tilts(rng, 10)
    for L, gamma in ((0.2, 0.02), (3.0, 0.05)):
        _, T = design.wrench_radii(a, b, L, gamma)
        _, T1 = design.wrench_radii(a, b, 1.0, gamma / L)
        assert np.allclose(T, L * T1, rtol=1e-12)
    # ... so alpha* at small L moves with gamma, at large L it does not (Remark 1).
    small = [design.optimise_tilt(0.5, arm_length=0.2, gamma=g, grid_step_deg=2.0).alpha for g in (0.0, 0.02)]
    large = [design.optimise_tilt(0.5, arm_length=20.0, gamma=g, grid_step_deg=2.0).alpha for g in (0.0, 0.02)]
    assert abs(small[1] - small[0]) > 10 * abs(large[1] - large[0])


@pytest.mark.parametrize("c_F", [0.0, 0.5, 0.8])
def test_optimum_beats_brute_force_grid(c_F):
    step = math.radians(0.25)
    axis = np.arange(0.0, math.pi / 2 + 1e-12, step)
    A, B = np.meshgrid(axis, axis, indexing="ij")
    Z = design.objective(*design.wrench_radii(A, B), c_F)
    opt = design.optimise_tilt(c_F)
    i, j = np.unravel_index(np.argmax(Z), Z.shape)
    assert opt.zeta >= Z[i, j] - 1e-12  # never worse than any grid point
    assert abs(opt.alpha - A[i, j]) <= step and abs(opt.beta - B[i, j]) <= step
    F, T = design.wrench_radii(opt.alpha, opt.beta)
    assert opt.zeta == pytest.approx(c_F * F + (1 - c_F) * T, rel=1e-12)


def test_case1_optimum_is_a_ridge_from_axial_to_radial_tilt():
    """F_min = 2 lambda_max is reached when the three distinct axes are orthogonal (a cube of half
    edge 2: each axis is shared by two opposite rotors). For beta = 0, u_1 . u_2 =
    cos^2(alpha) - sin^2(alpha)/2 = 0 gives tan^2(alpha) = 2; by the same algebra every
    cos(alpha) cos(beta) = 1/sqrt(3) works, from (54.74, 0) to (0, 54.74) deg."""
    opt = design.optimise_tilt(1.0, find_ties=True)
    assert opt.alpha == pytest.approx(MAGIC, abs=1e-7) and opt.beta == 0.0
    assert opt.F_min == pytest.approx(2.0, rel=1e-12)
    assert not opt.unique
    (a0, b0), (a1, b1) = opt.tied_from, opt.tied_to
    assert (a0, b0) == pytest.approx((MAGIC, 0.0), abs=1e-4)
    assert a1 == pytest.approx(0.0, abs=1e-3) and b1 == pytest.approx(MAGIC, abs=1e-3)
    beta = np.linspace(0.0, MAGIC, 9)
    alpha = np.arccos(np.minimum(1.0, 1.0 / (math.sqrt(3.0) * np.cos(beta))))
    F, _ = design.wrench_radii(alpha, beta)
    assert np.allclose(F, 2.0, rtol=1e-12)


def test_axial_tilt_is_optimal_below_c_F_1_and_unique():
    for c_F in (0.0, 0.25, 0.5, 0.9):
        opt = design.optimise_tilt(c_F, find_ties=True, grid_step_deg=2.0)
        assert opt.beta == 0.0 and opt.unique
        # And moving beta off zero at the best alpha for that beta really loses.
        off = design.optimise_tilt(c_F, fixed_beta=math.radians(3.0), grid_step_deg=2.0)
        assert off.zeta < opt.zeta - 1e-6


def test_conventional_hexarotor_summary_reports_rank_instead_of_failing():
    conv = design.hexagon_summary(0.0, 0.0)
    assert conv.rank == 3 and conv.F_min == 0.0 and conv.zero_torque_force_radius == 0.0
    assert conv.max_up_force == pytest.approx(6.0) and conv.max_up_force_zero_torque == pytest.approx(6.0)
    assert design.hexagon_summary(0.0, 0.0, gamma=0.02).rank == 4
    assert design.hexagon_summary(0.0, 0.0, gamma=0.02).max_yaw_torque == pytest.approx(6 * 0.02)


# ------------------------------------------------------------------- zero-torque forces


def test_zero_torque_radius_closed_form_against_vertex_hull_and_doubled_rotors():
    af = paper_hexarotor(arm_length=0.3, alpha_deg=40.0, beta_deg=10.0, gamma=0.02, thrust_max=5.0)
    M = af.effectiveness
    r, method = geometry.zero_torque_force_radius(M, af.thrust_min, af.thrust_max)
    assert "closed form" in method
    hull = ConvexHull(geometry.zero_torque_force_vertices(M, af.thrust_min, af.thrust_max))
    assert r == pytest.approx(float(np.min(-hull.equations[:, 3])), rel=1e-9)
    # Twelve rotors: each rotor doubled coaxially acts like one rotor with twice the limits.
    rotors12 = af.rotors + af.rotors
    af12 = Airframe("x12", 1.0, np.eye(3), rotors12)
    r12, method12 = geometry.zero_torque_force_radius(af12.effectiveness, af12.thrust_min, af12.thrust_max)
    assert "hull" in method12
    assert r12 == pytest.approx(2.0 * r, rel=1e-9)


def test_zero_torque_max_force_matches_linprog_on_an_eight_rotor_frame():
    rng = np.random.default_rng(2)
    rotors = []
    for k in range(8):
        axis = rng.normal(size=3)
        rotors.append(Rotor(tuple(rng.normal(size=3) * 0.3), tuple(axis / np.linalg.norm(axis)), 0.01, -3.0, 4.0))
    af = Airframe("octo", 2.0, np.eye(3), tuple(rotors))
    M = af.effectiveness
    for d in (np.array([0.0, 0.0, -1.0]), rng.normal(size=3)):
        d = d / np.linalg.norm(d)
        ref = linprog(-(d @ M[3:]), A_eq=M[:3], b_eq=np.zeros(3), bounds=[(-3.0, 4.0)] * 8, method="highs")
        assert geometry.max_force_along(M, af.thrust_min, af.thrust_max, d, zero_torque=True) == pytest.approx(-ref.fun, rel=1e-7)


def test_realistic_airframe_report():
    af = load_airframe(os.path.join(CONFIG, "tilted_hex_1p5kg.yaml"))
    rep = design.airframe_report(af)
    assert rep.rank == 6
    assert rep.hover_margin == pytest.approx(rep.zero_torque_force_radius / (af.mass * 9.81))
    assert rep.hover_margin > 1.2  # reverse thrust (0.6 of forward) is what limits it
    # The zero-torque slice is inside the torque-free force set.
    assert rep.zero_torque_force_radius <= rep.F_min + 1e-9


# ------------------------------------------------------------------------------ command


def run_json(capsys, *args):
    assert cli.main(["design", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_design_json_schema_and_consistency(capsys):
    out = run_json(capsys)
    assert [c["c_F"] for c in out["cases"]] == [1.0, 0.0, 0.5]
    for case in out["cases"]:
        assert {"c_F", "alpha_deg", "beta_deg", "F_min", "T_min", "zeta"} <= set(case)
        F, T = design.wrench_radii(math.radians(case["alpha_deg"]), math.radians(case["beta_deg"]))
        assert case["F_min"] == pytest.approx(float(F), rel=1e-9)
        assert case["T_min"] == pytest.approx(float(T), rel=1e-9)
        assert case["zeta"] == pytest.approx(case["c_F"] * case["F_min"] + (1 - case["c_F"]) * case["T_min"], rel=1e-9)
        assert "paper" in case
    rows = {r["c_F"]: r for r in out["table2"]["rows"]}
    c1, c2, c3 = out["cases"]
    assert rows[0.5]["F_change_vs_case1_pct"] == pytest.approx(100 * (c3["F_min"] / c1["F_min"] - 1))
    assert rows[0.5]["T_change_vs_case2_pct"] == pytest.approx(100 * (c3["T_min"] / c2["T_min"] - 1))
    claims = out["claims"]
    for key in ("min_force_any_direction", "max_upward_force", "conventional_hexarotor", "upward_axis_torque",
                "axial_tilt_only", "remark1"):
        assert key in claims
    assert claims["conventional_hexarotor"]["fully_actuated"] is False
    assert claims["max_upward_force"]["ours"] == pytest.approx(6 * math.cos(math.radians(c3["alpha_deg"])))


def test_design_options_change_the_cases(capsys):
    out = run_json(capsys, "--c-f", "0.3", "--arm-length", "0.25", "--gamma", "0.016", "--lambda-max", "12")
    (case,) = out["cases"]
    opt = design.optimise_tilt(0.3, arm_length=0.25, gamma=0.016, lambda_max=12.0)
    assert case["alpha_deg"] == pytest.approx(math.degrees(opt.alpha), abs=1e-6)
    assert case["F_min"] == pytest.approx(opt.F_min, rel=1e-9)
    assert out["settings"]["arm_length_m"] == 0.25


@pytest.mark.parametrize("args", [["--c-f", "1.5"], ["--arm-length", "0"], ["--spins", "1", "1", "1", "1", "1", "2"]])
def test_bad_options_are_usage_errors(capsys, args):
    assert cli.main(["design", *args]) == 2
    assert "command line" in capsys.readouterr().err


def test_text_output_has_tables_and_claims(capsys):
    assert cli.main(["design"]) == 0
    out = capsys.readouterr().out
    assert "Table I" in out and "Table II" in out and "Claims of Section II" in out
    assert "[1.414]" in out  # the paper's printed value stands beside ours


def test_rank_deficient_airframe_report(capsys):
    path = os.path.join(CONFIG, "conventional_hex.yaml")
    assert cli.main(["design", "--airframe", path]) == 0
    out = capsys.readouterr().out
    assert "4 of 6" in out and "NOT fully actuated" in out
    rep = run_json(capsys, "--airframe", path)["airframe"]
    assert rep["rank"] == 4 and rep["hover_margin"] == 0.0 and rep["hovers_at_any_orientation"] is False


def test_plots_writes_four_pngs(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    assert cli.main(["design", "--plots", str(tmp_path)]) == 0
    pngs = sorted(p for p in os.listdir(tmp_path) if p.endswith(".png"))
    assert len(pngs) == 4
    for name in pngs:
        with open(tmp_path / name, "rb") as fh:
            head = fh.read(8)
        assert head == b"\x89PNG\r\n\x1a\n" and os.path.getsize(tmp_path / name) > 10_000
