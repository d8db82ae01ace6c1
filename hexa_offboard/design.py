"""Wrench-set design maths of the paper's Section II (eq. 8-13), vectorised over tilt angles.

The control force set CF = {U lambda} and torque set CT = {T lambda} (eq. 8-9) over the thrust box
lower <= lambda <= upper (eq. 10: +-lambda_max) are zonotopes. Every facet of a 3-D zonotope is
spanned by two non-parallel generators g_i, g_j, so its normal is g_i x g_j; the distance from the
origin to that facet is the support function there. The largest origin-centred ball inside the set
therefore has radius

    min over pairs (i, j) of [sum_k h_k |n.g_k| - |sum_k m_k n.g_k|],   n = unit(g_i x g_j),

with h_k = (upper_k - lower_k)/2 and m_k = (upper_k + lower_k)/2. For symmetric limits +-lambda_max
this is exactly eq. 11 (generators u_k) and eq. 12 (generators t_k). The paper's text calls F_min
and T_min the radii of the spheres in "CT and CF respectively"; it is the other way round:
F_min belongs to CF and T_min to CT.

Angles are radians. The paper's hexagon is built here in its own z-up frame (a rotation of body
FRD, so every radius is unchanged); `hexa_offboard.airframe` holds the FRD airframe.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from hexa_offboard.airframe import DEFAULT_SPINS, Airframe, matrix_rank
from hexa_offboard.errors import HexaError

HALF_PI = 0.5 * math.pi
# |g_i x g_j| below this fraction of |g_i||g_j| counts as parallel: such a pair spans no facet.
PARALLEL_TOL = 1e-9
# A radius below this fraction of the set's size (sum of |g_k| h_k) means the set is flat.
RANK3_TOL = 1e-9
# Vertex enumeration of the zero-torque thrust slice is exact but combinatorial; cap its size.
MAX_VERTEX_CANDIDATES = 2_000_000
# Points per block in the radius kernel: large enough to amortise numpy calls, small enough for cache.
_CHUNK = 4096


# ------------------------------------------------------------------------- zonotope radii


def zonotope_inscribed_radius(generators, lower=-1.0, upper=1.0) -> np.ndarray:
    """Radius of the largest origin-centred ball in {sum_k lambda_k g_k : lower_k <= lambda_k <= upper_k}.

    generators: (..., N, 3); lower/upper broadcast to (..., N). Returns (...). A set spanning
    fewer than 3 dimensions, or one that does not contain the origin, has radius 0.
    """
    G = np.asarray(generators, dtype=float)
    batch, n = G.shape[:-2], G.shape[-2]
    if n < 3:
        return np.zeros(batch)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    # Batch axis last and one array per component: numpy is slow on many length-3 axes.
    Gb = G.reshape(-1, n, 3).transpose(1, 2, 0)
    half = np.broadcast_to(0.5 * (upper - lower), batch + (n,)).reshape(-1, n).T  # (N, B)
    mid = np.broadcast_to(0.5 * (upper + lower), batch + (n,)).reshape(-1, n).T
    symmetric = not np.any(mid)
    out = np.empty(Gb.shape[2])
    for lo in range(0, out.size, _CHUNK):  # chunks keep the temporaries in cache
        sl = slice(lo, lo + _CHUNK)
        out[sl] = _radius_chunk(Gb[:, :, sl], half[:, sl], mid[:, sl], symmetric)
    return out.reshape(batch)


def _radius_chunk(Gb, half, mid, symmetric):
    """The radius formula of the module docstring for generators Gb (N, 3, B), limits (N, B)."""
    n = Gb.shape[0]
    gx, gy, gz = (np.ascontiguousarray(Gb[:, c]) for c in range(3))  # (N, B)
    i, j, t_ab, t_c, others, trip, sign = _pair_tables(n)
    cx = gy[i] * gz[j] - gz[i] * gy[j]  # facet normals g_i x g_j, (P, B)
    cy = gz[i] * gx[j] - gx[i] * gz[j]
    cz = gx[i] * gy[j] - gy[i] * gx[j]
    nrm = np.sqrt(cx * cx + cy * cy + cz * cz)
    glen = np.sqrt(gx * gx + gy * gy + gz * gz)
    # (g_i x g_j) . g_k = det(g_i, g_j, g_k): one value per triple a < b < c, reused by 3 pairs.
    det = cx[t_ab] * gx[t_c] + cy[t_ab] * gy[t_c] + cz[t_ab] * gz[t_c]  # (C(N,3), B)
    spread = np.zeros_like(nrm)
    shift = np.zeros_like(nrm)
    for m in range(n - 2):
        d = det[trip[:, m]]
        spread += np.abs(d) * half[others[:, m]]
        if not symmetric:
            shift += sign[:, m, None] * d * mid[others[:, m]]
    facet = nrm > PARALLEL_TOL * glen[i] * glen[j]
    dist = (spread - np.abs(shift)) / np.where(facet, nrm, 1.0)
    radius = np.where(facet, dist, np.inf).min(axis=0)
    # No facet (all generators parallel) or a flat set (radius ~ rounding): not 3-D, radius 0.
    size = np.sum(np.abs(half) * glen, axis=0)
    return np.where(np.isfinite(radius) & (radius > RANK3_TOL * size), radius, 0.0)


@functools.lru_cache(maxsize=None)
def _pair_tables(n: int):
    """Index tables for n generators: pairs (i, j), triples (a, b, c) as (pair (a, b), c), and for
    each pair p and each other generator k = others[p, m] the triple trip[p, m] of {i, j, k} with
    the sign of the permutation that sorts (i, j, k)."""
    i, j = np.triu_indices(n, 1)
    pair = {(a, b): p for p, (a, b) in enumerate(zip(i, j))}
    triples = list(itertools.combinations(range(n), 3))
    triple = {t: q for q, t in enumerate(triples)}
    t_ab = np.array([pair[(a, b)] for a, b, _ in triples])
    t_c = np.array([c for _, _, c in triples])
    others = np.array([[k for k in range(n) if k not in (a, b)] for a, b in zip(i, j)])
    trip = np.array([[triple[tuple(sorted((a, b, k)))] for k in row] for a, b, row in zip(i, j, others)])
    # (i, j, k) -> sorted: k < i is a cyclic shift (even), i < k < j one swap (odd), k > j identity.
    sign = np.array([[-1.0 if a < k < b else 1.0 for k in row] for a, b, row in zip(i, j, others)])
    return i, j, t_ab, t_c, others, trip, sign


def _cross(a, b):
    """np.cross for (..., 3) arrays, several times faster on large stacks of small vectors."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def zonotope_vertices(generators, lower, upper) -> np.ndarray:
    """All 2^N corner images sum_k lambda_k g_k, lambda_k in {lower_k, upper_k} (for hulls and plots)."""
    G = np.asarray(generators, dtype=float)
    n = G.shape[0]
    lower = np.broadcast_to(np.asarray(lower, dtype=float), (n,))
    upper = np.broadcast_to(np.asarray(upper, dtype=float), (n,))
    corners = np.array(list(itertools.product((0, 1), repeat=n)), dtype=bool)
    lam = np.where(corners, upper, lower)
    return lam @ G


# ---------------------------------------------------------------- the paper's hexagon


def tilted_hexagon_generators(alpha, beta, arm_length=1.0, gamma=0.0, spins=DEFAULT_SPINS):
    """Force and torque generators u_k, t_k (each (..., 6, 3), paper z-up frame) of eq. 1-7.

    alpha, beta: arrays (radians) that broadcast together; arm_length and gamma broadcast with
    them, spins with their shape + (6,) (so many designs can be evaluated in one call). u_k = R_z(psi_k) R_x(s_k alpha)
    R_y(s_k beta) e3 with s_k = +1, -1, ... (eq. 6-7), written out so it broadcasts;
    t_k = r_k x u_k + gamma sigma_k u_k (eq. 5, drag torque of eq. 3).
    """
    a = np.asarray(alpha, dtype=float)[..., None]
    b = np.asarray(beta, dtype=float)[..., None]
    a, b = np.broadcast_arrays(a, b)
    s = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    psi = np.arange(6) * (math.pi / 3.0)
    # R_x(s a) R_y(s b) e3 = [sin(s b), -sin(s a) cos(b), cos(a) cos(b)]
    lx = s * np.sin(b)
    ly = -s * np.sin(a) * np.cos(b)
    lz = np.cos(a) * np.cos(b) * np.ones(6)
    c, sn = np.cos(psi), np.sin(psi)
    u = np.stack([c * lx - sn * ly, sn * lx + c * ly, lz], axis=-1)
    r = np.asarray(arm_length, dtype=float)[..., None, None] * np.stack([c, sn, np.zeros(6)], axis=-1)
    km = np.asarray(gamma, dtype=float)[..., None] * np.asarray(spins, dtype=float)
    t = _cross(r, u) + km[..., None] * u
    return u, t


def wrench_radii(alpha, beta, arm_length=1.0, gamma=0.0, spins=DEFAULT_SPINS, lambda_max=1.0):
    """(F_min, T_min) of eq. 11-12 for arrays of tilt angles (F in units of lambda_max, T of lambda_max*m)."""
    u, t = tilted_hexagon_generators(alpha, beta, arm_length, gamma, spins)
    lam = np.asarray(lambda_max, dtype=float)[..., None]  # per rotor
    return zonotope_inscribed_radius(u, -lam, lam), zonotope_inscribed_radius(t, -lam, lam)


def objective(F_min, T_min, c_F, arm_length=1.0):
    """zeta of eq. 13: c_F F_min + (1 - c_F) T_min / L."""
    return c_F * np.asarray(F_min) + (1.0 - c_F) * np.asarray(T_min) / arm_length


def hexagon_effectiveness(alpha, beta, arm_length=1.0, gamma=0.0, spins=DEFAULT_SPINS) -> np.ndarray:
    """M (6 x 6, rows [tau; f], paper z-up frame) for one pair of angles."""
    u, t = tilted_hexagon_generators(alpha, beta, arm_length, gamma, spins)
    return np.vstack([t.T, u.T])


# ------------------------------------------------------------------------- optimisation


@dataclass(frozen=True)
class Optimum:
    """Maximiser of eq. 13 over [0, pi/2]^2 (radians), with the set sizes there."""

    c_F: float
    alpha: float
    beta: float
    F_min: float
    T_min: float
    zeta: float
    # (alpha, beta) at both ends of the set of maximisers when it is a curve, else None.
    tied_from: tuple[float, float] | None = None
    tied_to: tuple[float, float] | None = None

    @property
    def unique(self) -> bool:
        return self.tied_from is None


def _zoom(fn, points, step, movable, n=9, tol=1e-10):
    """Refine starts `points` (P problems x K starts x 2) by repeated local grids, one fn call a round.

    Each round evaluates an n x n grid of half-width 2*step around every start (only along the
    axes `movable` (K x 2 bool) allows), keeps the best point, and shrinks the grid so its new
    half-width is one old spacing. eq. 11-13 are minima of smooth functions, so their peaks are
    kinks where gradient methods stall; a shrinking grid does not care.
    """
    points = np.array(points, dtype=float)
    P, K, _ = points.shape
    movable = np.asarray(movable, dtype=bool)
    offs = np.linspace(-2.0, 2.0, n)
    if movable[:, 1].any():
        mesh = np.stack(np.meshgrid(offs, offs, indexing="ij"), axis=-1).reshape(-1, 2)
    else:  # alpha only: a line, not an n x n grid of duplicates
        mesh = np.stack([offs, np.zeros(n)], axis=-1)
    mesh = mesh[None, :, :] * movable[:, None, :]  # (K, M, 2)
    while step > tol:
        cand = np.clip(points[:, :, None, :] + step * mesh[None], 0.0, HALF_PI)  # (P, K, M, 2)
        vals = fn(cand.reshape(P, -1, 2)).reshape(P, K, -1)
        best = np.argmax(vals, axis=2)
        points = np.take_along_axis(cand, best[:, :, None, None], axis=2)[:, :, 0, :]
        step *= 2.0 / (n - 1)
    return points, fn(points)


def _grid_local_maxima(Z, count):
    """Flat indices (P x count) of the best grid points of each Z[p] (2-D) that are >= their 8
    neighbours; padded with other points when a surface has fewer peaks."""
    padded = np.pad(Z, ((0, 0), (1, 1), (1, 1)), mode="constant", constant_values=-np.inf)
    n1, n2 = Z.shape[1:]
    neigh = np.max([padded[:, 1 + di : 1 + di + n1, 1 + dj : 1 + dj + n2] for di in (-1, 0, 1) for dj in (-1, 0, 1)], axis=0)
    ranked = np.where(Z >= neigh, Z, -np.inf).reshape(len(Z), -1)
    return np.argsort(-ranked, axis=1, kind="stable")[:, :count]


def _zeta_function(c_F, arm_length, gamma, spins, lambda_max):
    """zeta for P problems at once: ab (P, m, 2) -> (P, m); parameters are (P,) arrays, spins (P, 6)."""
    c, L, g, lam = (np.asarray(x, dtype=float)[:, None] for x in (c_F, arm_length, gamma, lambda_max))
    sp = np.asarray(spins, dtype=float)[:, None, :]

    def zeta_at(ab):
        F, T = wrench_radii(ab[..., 0], ab[..., 1], L, g, sp, lam)
        return objective(F, T, c, L)

    return zeta_at


def optimise_tilts(
    c_F,
    arm_length=1.0,
    gamma=0.0,
    spins=DEFAULT_SPINS,
    lambda_max=1.0,
    fixed_beta: float | None = None,
    grid_step_deg: float = 1.0,
    tol: float = 1e-10,
) -> list[Optimum]:
    """Global maximisers of eq. 13 over 0 <= alpha, beta <= pi/2 for many designs at once.

    c_F, arm_length, gamma, lambda_max broadcast to P problems (spins to P x 6); every stage
    is one vectorised evaluation for all of them. A grid (grid_step_deg) finds the peaks; the
    best few (3 along beta = 0, 4 anywhere) are refined by `_zoom` to a spacing of tol (rad).
    When the best axial-only design (beta = 0) is as good (relative 1e-9), it is the one
    reported: the paper's choice, since it is mechanically simplest. With fixed_beta, only
    alpha is optimised.
    """
    c_F, arm_length, gamma, lambda_max = np.broadcast_arrays(
        *(np.atleast_1d(np.asarray(x, dtype=float)) for x in (c_F, arm_length, gamma, lambda_max))
    )
    P = c_F.size
    spins = np.broadcast_to(np.asarray(spins, dtype=float), (P, 6))
    if np.any((c_F < 0.0) | (c_F > 1.0)):
        raise HexaError(f"c_F must be within [0, 1], got {c_F}")
    if np.any(arm_length <= 0.0) or np.any(lambda_max <= 0.0):
        raise HexaError("arm length and lambda_max must be positive")
    zeta_at = _zeta_function(c_F, arm_length, gamma, spins, lambda_max)
    h = math.radians(grid_step_deg)
    axis = np.linspace(0.0, HALF_PI, int(round(HALF_PI / h)) + 1)
    beta0 = 0.0 if fixed_beta is None else float(fixed_beta)
    line = np.stack([axis, np.full_like(axis, beta0)], axis=-1)
    Zline = zeta_at(np.broadcast_to(line, (P,) + line.shape))  # (P, n)
    starts = line[_grid_local_maxima(Zline[:, :, None], 3)]  # (P, 3, 2)
    movable = np.tile([True, False], (starts.shape[1], 1))
    if fixed_beta is None:
        A, B = np.meshgrid(axis, axis, indexing="ij")
        grid = np.stack([A, B], axis=-1).reshape(-1, 2)
        Z = zeta_at(np.broadcast_to(grid, (P,) + grid.shape)).reshape(P, axis.size, axis.size)
        peaks = grid[_grid_local_maxima(Z, 4)]  # (P, 4, 2)
        starts = np.concatenate([starts, peaks], axis=1)
        movable = np.vstack([movable, np.ones((peaks.shape[1], 2), dtype=bool)])
    pts, vals = _zoom(zeta_at, starts, h, movable, tol=tol)  # (P, K, 2), (P, K)
    axial = ~movable[:, 1]
    k = np.flatnonzero(axial)[np.argmax(vals[:, axial], axis=1)]  # best with beta held
    k_any = np.argmax(vals, axis=1)
    rows = np.arange(P)
    better = vals[rows, k_any] > vals[rows, k] + 1e-9 * np.maximum(1.0, np.abs(vals[rows, k]))
    k = np.where(better, k_any, k)
    best_pts, best_vals = pts[rows, k], vals[rows, k]
    F, T = wrench_radii(best_pts[:, 0], best_pts[:, 1], arm_length, gamma, spins, lambda_max)
    return [
        Optimum(float(c_F[p]), float(best_pts[p, 0]), float(best_pts[p, 1]), float(F[p]), float(T[p]), float(best_vals[p]))
        for p in range(P)
    ]


def optimise_tilt(
    c_F: float,
    arm_length: float = 1.0,
    gamma: float = 0.0,
    spins=DEFAULT_SPINS,
    lambda_max: float = 1.0,
    fixed_beta: float | None = None,
    grid_step_deg: float = 1.0,
    find_ties: bool = False,
    tol: float = 1e-10,
) -> Optimum:
    """The maximiser of eq. 13 for one design (see optimise_tilts).

    find_ties also traces the interval of beta over which the maximum is reached when it is not
    unique (c_F = 1), reported in Optimum.tied_from / tied_to.
    """
    opt = optimise_tilts(c_F, arm_length, gamma, spins, lambda_max, fixed_beta, grid_step_deg, tol)[0]
    if not find_ties or fixed_beta is not None:
        return opt
    zeta_p = _zeta_function([c_F], [arm_length], [gamma], [spins], [lambda_max])
    axis = np.linspace(0.0, HALF_PI, int(round(HALF_PI / math.radians(grid_step_deg))) + 1)
    tied_from, tied_to = _tie_interval(lambda ab: zeta_p(ab[None])[0], opt.zeta, axis)
    return dataclasses.replace(opt, tied_from=tied_from, tied_to=tied_to)


def _tie_tol(value: float) -> float:
    return 1e-9 * max(1.0, abs(value))


def _alpha_zoom(zeta_at, starts, step):
    """Refine alpha only from starts (K x 2) of one problem: (points (K x 2), zeta (K))."""
    pts, vals = _zoom(lambda ab: zeta_at(ab[0])[None], starts[None], step, np.tile([True, False], (len(starts), 1)))
    return pts[0], vals[0]


def _best_alpha(zeta_at, axis, beta):
    """Best alpha for one fixed beta: (alpha, beta, zeta)."""
    grid = np.stack([axis, np.full_like(axis, beta)], axis=-1)
    starts = grid[_grid_local_maxima(zeta_at(grid)[None, :, None], 4)[0]]
    pts, vals = _alpha_zoom(zeta_at, starts, axis[1] - axis[0])
    k = int(np.argmax(vals))
    return float(pts[k, 0]), float(beta), float(vals[k])


def beta_profile(zeta_at, betas, alpha_axis):
    """For each beta, the max over alpha of zeta (one problem) and its maximiser: (alpha_best, zeta_best)."""
    A, B = np.meshgrid(alpha_axis, betas, indexing="ij")
    Z = zeta_at(np.stack([A, B], axis=-1).reshape(-1, 2)).reshape(A.shape)  # (n_alpha, n_beta)
    starts = np.stack([alpha_axis[np.argmax(Z, axis=0)], betas], axis=-1)
    pts, vals = _alpha_zoom(zeta_at, starts, alpha_axis[1] - alpha_axis[0])
    return pts[:, 0], vals


def _tie_interval(zeta_at, best, axis):
    """Ends ((alpha, beta), (alpha, beta)) of the beta interval on which max_alpha zeta == best.

    Found on the grid's beta rows, then each end is bisected between its last tied row and the
    next untied one. (None, None) when the maximum is reached at a single beta.
    """
    alphas, prof = beta_profile(zeta_at, axis, axis)
    tol = 10.0 * _tie_tol(best)  # the alpha zoom is exact to ~1e-11 rad; allow for it
    on = np.flatnonzero(prof >= best - tol)
    if on.size < 2:
        return None, None

    def tied(b):
        return _best_alpha(zeta_at, axis, b)[2] >= best - tol

    ends = []
    for k, outward in ((on[0], -1), (on[-1], +1)):
        inside, outside = axis[k], axis[k + outward] if 0 <= k + outward < axis.size else None
        if outside is not None:
            for _ in range(20):  # 1 grid step / 2^20
                mid = 0.5 * (inside + outside)
                inside, outside = (mid, outside) if tied(mid) else (inside, mid)
        ends.append((_best_alpha(zeta_at, axis, inside)[0], float(inside)))
    return ends[0], ends[1]


# ------------------------------------------------------------------ configured airframes


def force_and_torque_radii(M, lower, upper) -> tuple[float, float]:
    """(F_min N, T_min N m) of an N-rotor effectiveness matrix (rows [tau; f]) with its thrust limits."""
    M = np.asarray(M, dtype=float)
    F = zonotope_inscribed_radius(M[3:].T, lower, upper)
    T = zonotope_inscribed_radius(M[:3].T, lower, upper)
    return float(F), float(T)


def _zero_torque_slice(M):
    """(Z, A): orthonormal basis Z (N x d) of the null space of the torque rows, and A = U Z."""
    M = np.asarray(M, dtype=float)
    T, U = M[:3], M[3:]
    _, _, Vt = np.linalg.svd(T)
    Z = Vt[matrix_rank(T):].T
    return Z, U @ Z


def zero_torque_force_radius(M, lower, upper) -> tuple[float, str]:
    """Largest force every body direction can get while the torque is exactly zero; (radius N, method).

    The set is P = {U lambda : T lambda = 0, lower <= lambda <= upper}. With Z a basis of the
    null space of T, lambda = Z z and P = (U Z) Q, Q = {z : lower <= Z z <= upper}.
    - dim Z = 3 and U Z invertible (six rotors with invertible M): lambda = B f with
      B = Z (U Z)^-1 (= the force columns of M^-1), so P is {f : lower <= B f <= upper} and the
      radius is min_k min(upper_k, -lower_k) / |B_k|.
    - dim Z > 3 (more than six rotors): P is the convex hull of the images of the vertices of Q
      (`zero_torque_force_vertices`); the radius is its smallest facet distance.
    Returns 0 when zero-torque forces do not span 3-D (e.g. a conventional hexarotor).
    """
    n = np.asarray(M).shape[1]
    lower = np.broadcast_to(np.asarray(lower, dtype=float), (n,))
    upper = np.broadcast_to(np.asarray(upper, dtype=float), (n,))
    Z, A = _zero_torque_slice(M)
    d = Z.shape[1]
    if d < 3 or matrix_rank(A) < 3:
        return 0.0, "zero-torque forces span fewer than 3 dimensions"
    if d == 3:
        B = Z @ np.linalg.inv(A)
        row = np.linalg.norm(B, axis=1)
        used = row > 1e-12 * row.max()
        r = np.min(np.minimum(upper[used], -lower[used]) / row[used])
        return max(float(r), 0.0), "closed form: min_k limit_k / |row k of M^-1[:, 3:]|"
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(zero_torque_force_vertices(M, lower, upper))
    except QhullError:
        return 0.0, "zero-torque forces span fewer than 3 dimensions"
    r = float(np.min(-hull.equations[:, 3]))
    return max(r, 0.0), f"exact: convex hull of the vertices of the {d}-D zero-torque thrust slice"


def zero_torque_force_vertices(M, lower, upper) -> np.ndarray:
    """Forces (K x 3) at the vertices of Q = {z : lower <= Z z <= upper} (see zero_torque_force_radius).

    Q is bounded, so each vertex is a basic feasible point: d = dim Z independent bounds active.
    All C(N, d) 2^d choices are solved at once and the feasible ones kept.
    """
    n = np.asarray(M).shape[1]
    lower = np.broadcast_to(np.asarray(lower, dtype=float), (n,))
    upper = np.broadcast_to(np.asarray(upper, dtype=float), (n,))
    Z, A = _zero_torque_slice(M)
    d = Z.shape[1]
    if d == 0:
        return np.zeros((1, 3))
    n_cand = math.comb(n, d) * 2**d
    if n_cand > MAX_VERTEX_CANDIDATES:
        raise HexaError(
            f"zero-torque analysis: {n} rotors give {n_cand} vertex candidates, "
            f"more than the {MAX_VERTEX_CANDIDATES} this exact method handles"
        )
    subsets = np.array(list(itertools.combinations(range(n), d)))
    choice = np.array(list(itertools.product((0, 1), repeat=d)), dtype=bool)
    verts = []
    for S in np.array_split(subsets, max(1, len(subsets) // 256)):
        Zs = Z[S]  # (k, d, d)
        ok = np.abs(np.linalg.det(Zs)) > 1e-12
        Zs, S = Zs[ok], S[ok]
        if not len(S):
            continue
        rhs = np.where(choice[None, :, :], upper[S][:, None, :], lower[S][:, None, :])  # (k, 2^d, d)
        z = np.linalg.solve(Zs[:, None, :, :], rhs[..., None])[..., 0]
        lam = z @ Z.T
        feasible = np.all((lam >= lower - 1e-9) & (lam <= upper + 1e-9), axis=-1)
        verts.append(z[feasible] @ A.T)
    return np.concatenate(verts)


def max_force_along(M, lower, upper, direction, zero_torque=False) -> float:
    """Largest force component along `direction`; with zero_torque, subject to T lambda = 0.

    Torque free it is the support function sum_k max(g_k upper_k, g_k lower_k); at zero torque it
    is a linear programme, solved exactly as the best vertex of the zero-torque slice.
    """
    M = np.asarray(M, dtype=float)
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    if zero_torque:
        return float(np.max(zero_torque_force_vertices(M, lower, upper) @ d))
    gain = d @ M[3:]
    return float(np.sum(np.maximum(gain * np.asarray(upper), gain * np.asarray(lower))))


def max_torque_along(M, lower, upper, direction) -> float:
    """Largest torque component about `direction` (unit), forces unconstrained."""
    M = np.asarray(M, dtype=float)
    d = np.asarray(direction, dtype=float)
    gain = (d / np.linalg.norm(d)) @ M[:3]
    return float(np.sum(np.maximum(gain * np.asarray(upper), gain * np.asarray(lower))))


@dataclass(frozen=True)
class AirframeReport:
    name: str
    source: str
    effectiveness: np.ndarray
    rank: int
    F_min: float  # N, any direction, torque free
    T_min: float  # N m, any axis, force free
    zero_torque_force_radius: float  # N, any direction, torque exactly zero
    zero_torque_method: str
    weight: float  # N
    hover_margin: float  # zero-torque radius / weight; > 1 hovers at every orientation
    max_up_force: float  # N, torque free
    max_up_force_zero_torque: float  # N
    max_yaw_torque: float  # N m about the body's vertical axis


def airframe_report(af: Airframe, gravity: float = 9.81) -> AirframeReport:
    """Wrench-set figures of a configured airframe (body FRD: up is -z); works at any rank."""
    M, lo, hi = af.effectiveness, af.thrust_min, af.thrust_max
    F, T = force_and_torque_radii(M, lo, hi)
    r0, method = zero_torque_force_radius(M, lo, hi)
    weight = af.mass * gravity
    up = np.array([0.0, 0.0, -1.0])
    return AirframeReport(
        name=af.name,
        source=af.source,
        effectiveness=M,
        rank=af.rank,
        F_min=F,
        T_min=T,
        zero_torque_force_radius=r0,
        zero_torque_method=method,
        weight=weight,
        hover_margin=r0 / weight,
        max_up_force=max_force_along(M, lo, hi, up),
        max_up_force_zero_torque=max_force_along(M, lo, hi, up, zero_torque=True),
        max_yaw_torque=max_torque_along(M, lo, hi, up),
    )


@dataclass(frozen=True)
class HexagonSummary:
    """Flight-relevant figures of the paper's hexagon at one tilt (paper z-up frame, up = +z)."""

    alpha: float
    beta: float
    rank: int
    F_min: float
    T_min: float
    zero_torque_force_radius: float
    max_up_force: float
    max_up_force_zero_torque: float
    max_yaw_torque: float


def hexagon_summary(alpha, beta, arm_length=1.0, gamma=0.0, spins=DEFAULT_SPINS, lambda_max=1.0) -> HexagonSummary:
    """Summary at one tilt; alpha = beta = 0 is the conventional hexarotor (rank 3, or 4 with drag)."""
    M = hexagon_effectiveness(alpha, beta, arm_length, gamma, spins)
    lo, hi = -lambda_max, lambda_max
    F, T = force_and_torque_radii(M, lo, hi)
    up = np.array([0.0, 0.0, 1.0])
    return HexagonSummary(
        alpha=float(alpha),
        beta=float(beta),
        rank=matrix_rank(M),
        F_min=F,
        T_min=T,
        zero_torque_force_radius=zero_torque_force_radius(M, lo, hi)[0],
        max_up_force=max_force_along(M, lo, hi, up),
        max_up_force_zero_torque=max_force_along(M, lo, hi, up, zero_torque=True),
        max_yaw_torque=max_torque_along(M, lo, hi, up),
    )
