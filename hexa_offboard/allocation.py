"""Control allocation: body wrench [tau; f] -> rotor thrusts inside their limits.

    alloc = Allocator.from_airframe(airframe)
    res = alloc.allocate(wrench, priority_force=m * R.T @ -g)   # the -W_g force, body coordinates
    res.thrusts, res.allocated, res.unallocated, res.saturated, res.exact

Feasible requests (the wrench is reachable inside the thrust box) are met exactly:
M^-1 W for six rotors, the minimum-norm M^+ W for more; when M^+ W leaves the box but the wrench
is still reachable, the minimum-norm thrusts that meet it inside the box (null-space use).

Infeasible requests: the thrusts in the box that are lexicographically optimal for the priority
levels (docs/allocation.md):
  level 1  || Wt (tau_a - tau) ||^2 + wf^2 max(0, g - n.f_a)^2   the torque, and the force along
           n = priority_force/|priority_force| up to g = min(|priority_force|, n.f): gravity support
  level 2  wf^2 || f_a - f ||^2                                  the rest of the force
  level 3  || thrusts ||^2                                       only when thrusts are not yet unique
Without a priority force, level 1 is the torque and level 2 the force. Each level is
minimised over the thrusts that keep every earlier level at its optimum (exact lexicographic
optimality, not a large-weight approximation). Each level is a bounded least-squares problem with
the earlier levels as equality constraints, solved by a primal active-set method: it stops only on
a KKT certificate (every bound multiplier of the right sign), so a stop is a proven optimum.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import numpy as np

from hexa_offboard.errors import ConfigError

# Requests larger than this (largest component, N or N m) are scaled down to it, direction kept, so the
# solver's arithmetic cannot overflow; no airframe is within many orders of magnitude of it.
MAX_REQUEST_NORM = 1e9
_RANK_TOL = 1e-9


class AllocationResult(NamedTuple):
    thrusts: np.ndarray  # (N,) N, inside [thrust_min, thrust_max]; 0 for a failed rotor
    allocated: np.ndarray  # (6,) M @ thrusts
    unallocated: np.ndarray  # (6,) requested - allocated
    saturated: np.ndarray  # (N,) bool: rotor at a thrust limit
    exact: bool  # the request was met (to rounding)
    finite_input: bool = True  # False: the request had NaN/Inf; thrusts follow `nonfinite` policy


class Capability(NamedTuple):
    """What the working rotors can still do (radii are of balls about the origin, 0 if none)."""

    rank: int  # rank of the effectiveness matrix of the working rotors
    lost_rank: int  # 6 - rank: wrench directions that can no longer be produced at all
    force_radius: float  # N: every force of this norm is reachable (eq. 11, torque left free)
    torque_radius: float  # N m: every torque of this norm is reachable (eq. 12, force left free)
    hover_force_radius: float  # N: every force of this norm is reachable with zero torque
    failed: tuple  # indices of failed rotors


class Allocator:
    """Wrench -> thrusts for an effectiveness matrix M (6 x N, rows [tau; f]) and thrust limits.

    priorities: "torque_first" (the levels above) or "none" (one level: the weighted wrench error).
    torque_weight (scalar or 3-vector, 1/(N m)), force_weight (scalar, 1/N): row weights inside a
      level; they matter only where a level mixes torque and force (level 1 with a priority force,
      or priorities="none").
    nonfinite: what to return for a request with NaN/Inf: "zero" thrusts or "hold" the last ones.
    """

    def __init__(
        self,
        M,
        thrust_min,
        thrust_max,
        *,
        priorities: str = "torque_first",
        torque_weight=1.0,
        force_weight=1.0,
        nonfinite: str = "zero",
        max_iterations: int | None = None,
    ):
        M = np.array(M, dtype=float)
        if M.ndim != 2 or M.shape[0] != 6 or M.shape[1] < 1:
            raise ConfigError(f"effectiveness matrix must be 6 x N, got shape {M.shape}", source="allocator")
        n = M.shape[1]
        lo = np.broadcast_to(np.asarray(thrust_min, dtype=float), (n,)).copy()
        hi = np.broadcast_to(np.asarray(thrust_max, dtype=float), (n,)).copy()
        if not (np.all(np.isfinite(M)) and np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ConfigError("effectiveness matrix and thrust limits must be finite", source="allocator")
        if np.any(lo > 0.0) or np.any(hi < 0.0) or np.any(hi <= lo):
            raise ConfigError("thrust limits must satisfy thrust_min <= 0 <= thrust_max, min < max", source="allocator")
        if priorities not in ("torque_first", "none"):
            raise ConfigError(f"priorities must be 'torque_first' or 'none', got {priorities!r}", source="allocator")
        if nonfinite not in ("zero", "hold"):
            raise ConfigError(f"nonfinite must be 'zero' or 'hold', got {nonfinite!r}", source="allocator")
        wt = np.broadcast_to(np.asarray(torque_weight, dtype=float), (3,))
        wf = np.full(3, float(force_weight))
        if np.any(~np.isfinite(wt)) or np.any(wt <= 0) or not (math.isfinite(wf[0]) and wf[0] > 0):
            raise ConfigError("torque_weight and force_weight must be positive", source="allocator")
        self.M = M
        self.n_rotors = n
        self.thrust_min = lo
        self.thrust_max = hi
        self.priorities = priorities
        self.nonfinite = nonfinite
        self._weights = np.concatenate([wt, wf])
        self._max_iter = int(max_iterations) if max_iterations else 6 * n + 20
        self._failed = np.zeros(n, dtype=bool)
        self._last = np.zeros(n)
        self.hit_iteration_limit = 0  # count of solves stopped by the iteration cap (never expected)
        self.nominal = None
        self.capability = self._rebuild()
        self.nominal = self.capability

    @classmethod
    def from_airframe(cls, airframe, **kwargs) -> "Allocator":
        return cls(airframe.effectiveness, airframe.thrust_min, airframe.thrust_max, **kwargs)

    # -- rotor failure: everything that depends on the working set is recomputed here, not per call
    @property
    def failed(self) -> np.ndarray:
        return self._failed.copy()

    def set_rotor_failed(self, index: int, failed: bool = True) -> Capability:
        """Mark rotor `index` failed (thrust 0) or working again; returns what remains possible."""
        if not 0 <= int(index) < self.n_rotors:
            raise ConfigError(f"rotor index {index} out of range 0..{self.n_rotors - 1}", source="allocator")
        self._failed[int(index)] = bool(failed)
        self.capability = self._rebuild()
        return self.capability

    def _rebuild(self) -> Capability:
        act = np.flatnonzero(~self._failed)
        self._act = act
        self._all_active = act.size == self.n_rotors
        Ma = self.M[:, act]
        self._Ma = Ma
        self._lo = self.thrust_min[act]
        self._hi = self.thrust_max[act]
        self._mid = 0.5 * (self._lo + self._hi)
        self._half = 0.5 * (self._hi - self._lo)
        rank = _rank(Ma) if act.size else 0
        self._full_rank = rank == 6
        # M^-1 for a square invertible M, else the minimum-norm (least-squares) pseudo-inverse.
        if act.size == 6 and rank == 6:
            self._P = np.linalg.inv(Ma)
        elif act.size:
            self._P = np.linalg.pinv(Ma, rcond=_RANK_TOL)
        else:
            self._P = np.zeros((0, 6))
        self._need_min_norm = act.size > rank
        # Orthonormal basis of range(Ma): "same wrench" as an equality with independent rows.
        if act.size:
            U_, s_, _ = np.linalg.svd(Ma, full_matrices=False)
            self._range_rows = (U_[:, :rank].T @ Ma) if rank else np.zeros((0, act.size))
        else:
            self._range_rows = np.zeros((0, 0))
        Dw = self._weights[:, None] * Ma
        self._A_torque = Dw[:3]
        self._A_force = Dw[3:]
        self._A_all = Dw
        scale = float(np.max(np.abs(Ma))) if act.size else 1.0
        bound = float(np.max(np.maximum(-self._lo, self._hi))) if act.size else 1.0
        self._wrench_tol = 1e-9 * max(scale * bound * max(act.size, 1), 1.0)
        self._thrust_tol = 1e-12 * max(bound, 1.0)
        self._range = max(float(np.max(self._hi - self._lo)) if act.size else 1.0, 1.0)
        return wrench_capability(Ma, self._lo, self._hi, failed=tuple(int(i) for i in np.flatnonzero(self._failed)))

    # -- the hot path
    def allocate(self, wrench, priority_force=None) -> AllocationResult:
        w = wrench if type(wrench) is np.ndarray and wrench.dtype == np.float64 else np.asarray(wrench, dtype=float)
        if w.shape != (6,):
            raise ConfigError(f"wrench must have 6 components [tau; f], got shape {w.shape}", source="allocator")
        if self._full_rank:
            with np.errstate(all="ignore"):
                x = self._P @ w
            # NaN fails this comparison, so a non-finite request always takes the slow path.
            if np.max(np.abs(x - self._mid) - self._half) <= 0.0:
                return self._result(x, w, exact=True)
        if not np.all(np.isfinite(w)):
            return self._nonfinite_result(w)
        if priority_force is not None:
            priority_force = np.asarray(priority_force, dtype=float)
            if priority_force.shape != (3,) or not np.all(np.isfinite(priority_force)):
                priority_force = None
        return self._saturated(w, priority_force)

    def _result(self, x, w, exact: bool | None = None) -> AllocationResult:
        if self._all_active:
            thrusts = x
        else:
            thrusts = np.zeros(self.n_rotors)
            thrusts[self._act] = x
        saturated = np.zeros(self.n_rotors, dtype=bool)
        tol = self._thrust_tol * 1e3
        saturated[self._act] = (x >= self._hi - tol) | (x <= self._lo + tol)
        allocated = self._Ma @ x
        unallocated = w - allocated
        if exact is None:
            exact = bool(np.max(np.abs(unallocated)) <= self._wrench_tol)
        self._last = thrusts
        return AllocationResult(thrusts, allocated, unallocated, saturated, exact)

    def _nonfinite_result(self, w) -> AllocationResult:
        thrusts = np.zeros(self.n_rotors) if self.nonfinite == "zero" else self._last.copy()
        thrusts[self._failed] = 0.0
        allocated = self.M @ thrusts
        saturated = (thrusts >= self.thrust_max) | (thrusts <= self.thrust_min)
        saturated &= ~self._failed
        return AllocationResult(thrusts, allocated, w - allocated, saturated, False, False)

    def _problem(self, w, priority_force):
        """The lexicographic problem in z-space for the working rotors.

        Returns (lo, hi, E0, e0, levels): bounds of z, hard equalities E0 z = e0, and [(A, b)]
        per level. z = x (thrusts), plus, with a priority force, two slacks (s, e) >= 0 with
        n.f_a + s - e = g: s is the shortfall of the force along n below g (penalised in level 1),
        e the excess (free).
        """
        n_x = self._act.size
        wt, wf = self._weights[:3], self._weights[3]
        if self.priorities == "none":
            return self._lo, self._hi, np.zeros((0, n_x)), np.zeros(0), [(self._A_all, self._weights * w)]
        pf_norm = float(np.linalg.norm(priority_force)) if priority_force is not None else 0.0
        if pf_norm <= 1e-12:
            return (self._lo, self._hi, np.zeros((0, n_x)), np.zeros(0),
                    [(self._A_torque, wt * w[:3]), (self._A_force, wf * w[3:])])
        nvec = priority_force / pf_norm
        g = min(float(nvec @ w[3:]), pf_norm)  # the gravity part, or all the request asks along n
        lo = np.concatenate([self._lo, [0.0, 0.0]])
        hi = np.concatenate([self._hi, [np.inf, np.inf]])
        E0 = np.zeros((1, n_x + 2))
        E0[0, :n_x] = nvec @ self._Ma[3:]
        E0[0, n_x:] = (1.0, -1.0)
        A1 = np.zeros((4, n_x + 2))
        A1[:3, :n_x] = self._A_torque
        A1[3, n_x] = wf
        A2 = np.zeros((3, n_x + 2))
        A2[:, :n_x] = self._A_force
        return lo, hi, E0, np.array([g]), [(A1, np.concatenate([wt * w[:3], [0.0]])), (A2, wf * w[3:])]

    def _saturated(self, w, priority_force) -> AllocationResult:
        n = self._act.size
        if n == 0:
            return self._result(np.zeros(0), w, exact=None)
        target = w
        wn = float(np.max(np.abs(w)))
        if wn > MAX_REQUEST_NORM:
            target = w * (MAX_REQUEST_NORM / wn)
        lo, hi, E, e0, levels = self._problem(target, priority_force)
        nz = lo.size
        x_ls = self._P @ target
        z = np.zeros(nz)
        z[:n] = np.minimum(np.maximum(x_ls, self._lo), self._hi)
        state = np.zeros(nz, dtype=np.int8)
        state[:n] = np.where(x_ls <= self._lo, -1, np.where(x_ls >= self._hi, 1, 0))
        if nz > n:  # slacks consistent with the hard equality
            along = float(E[0, :n] @ z[:n])
            z[n] = max(0.0, e0[0] - along)
            z[n + 1] = along + z[n] - e0[0]
            state[n] = -1 if z[n] == 0.0 else 0
            state[n + 1] = -1 if z[n + 1] == 0.0 else 0
        for A, b in levels:
            z, state = self._active_set(A, b, E, z, state, lo, hi)
            E = np.vstack([E, A])
        if self._need_min_norm:
            # Level 3 over the thrusts only: the slacks are fixed by the thrusts and level 1.
            A3 = np.zeros((n, nz))
            A3[:, :n] = np.eye(n)
            E3 = np.zeros((self._range_rows.shape[0], nz))
            E3[:, :n] = self._range_rows
            z, state = self._active_set(A3, np.zeros(n), np.vstack([E, E3]), z, state, lo, hi)
        x = np.minimum(np.maximum(z[:n], self._lo), self._hi)  # rounding only: every step stays in the box
        return self._result(x, w, exact=None)

    def _active_set(self, A, b, E, x, state, lo, hi):
        """min ||A x - b||^2 over lo <= x <= hi with E x held at its current value.

        Primal active set from the feasible x; `state` marks rotors held at a bound (-1 lower,
        +1 upper, 0 free). Each step solves the KKT system of the free rotors; a bound is released
        only on a negative multiplier, and the loop ends only when all multipliers certify
        optimality (or, defensively, at the iteration cap, still feasible).
        """
        H = A.T @ A
        Atb = A.T @ b
        m = E.shape[0]
        x = x.copy()
        state = state.copy()
        mult_tol = 1e-10 * (np.abs(H).max() * self._range + np.abs(Atb).max() + 1e-300)
        step_tol = self._thrust_tol
        for _ in range(self._max_iter):
            g = H @ x - Atb
            F = np.flatnonzero(state == 0)
            nf = F.size
            K = np.zeros((nf + m, nf + m))
            K[:nf, :nf] = H[np.ix_(F, F)]
            EF = E[:, F]
            K[:nf, nf:] = EF.T
            K[nf:, :nf] = EF
            rhs = np.zeros(nf + m)
            rhs[:nf] = -g[F]
            sol = _solve_kkt(K, rhs)
            p = sol[:nf]
            mu = sol[nf:]
            if nf == 0 or np.max(np.abs(p)) <= step_tol:
                # Stationary on this working set: check the bound multipliers.
                B = np.flatnonzero(state != 0)
                if B.size == 0:
                    return x, state
                s = g[B] + E[:, B].T @ mu if m else g[B]
                nu = -s * state[B]  # bound multipliers: s_i at a lower bound, -s_i at an upper one
                k = int(np.argmin(nu))
                if nu[k] >= -mult_tol:
                    return x, state
                state[B[k]] = 0
                continue
            # Longest step along p that stays in the box (at most the full step).
            xF = x[F]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(p > 0, (hi[F] - xF) / p, np.where(p < 0, (lo[F] - xF) / p, np.inf))
            t = np.maximum(t, 0.0)
            j = int(np.argmin(t))
            alpha = t[j]
            if alpha >= 1.0:
                x[F] = xF + p
            else:
                x[F] = xF + alpha * p
                i = F[j]
                state[i] = 1 if p[j] > 0 else -1
                x[i] = hi[i] if p[j] > 0 else lo[i]
        self.hit_iteration_limit += 1
        return x, state


def _solve_kkt(K, rhs):
    """Solve the (possibly singular) KKT system; the minimum-norm solution when singular."""
    if K.shape[0] == 0:
        return rhs
    try:
        sol = np.linalg.solve(K, rhs)
        if np.all(np.isfinite(sol)) and np.allclose(K @ sol, rhs, rtol=1e-9, atol=1e-12 * (np.abs(rhs).max() + 1.0)):
            return sol
    except np.linalg.LinAlgError:
        pass
    return np.linalg.lstsq(K, rhs, rcond=None)[0]


def _orthonormal_complement(n):
    """3 x 2 orthonormal basis of the plane perpendicular to the unit vector n."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    q1 = np.cross(n, a)
    q1 /= np.linalg.norm(q1)
    q2 = np.cross(n, q1)
    return np.column_stack([q1, q2])


def _rank(A) -> int:
    s = np.linalg.svd(A, compute_uv=False)
    if s.size == 0 or s[0] == 0.0:
        return 0
    return int(np.sum(s > _RANK_TOL * s[0]))


# ------------------------------------------------------------------ wrench-space capability


def zonotope_inradius(G, lo, hi) -> float:
    """Radius of the largest origin-centred ball inside {G x : lo <= x <= hi} (G is 3 x n).

    Facet normals of a 3-D zonotope are the cross products of generator pairs, so this is eq. 11/12
    generalised to asymmetric limits: min over facets of (support - |offset of the centre|).
    0 if the set is flat or does not contain the origin in its interior.
    """
    G = np.asarray(G, dtype=float)
    if G.shape[1] < 3 or _rank(G) < 3:
        return 0.0
    c = G @ (0.5 * (lo + hi))
    r = 0.5 * (hi - lo)
    best = math.inf
    scale = np.abs(G).max()
    for i, j in itertools.combinations(range(G.shape[1]), 2):
        nrm = np.cross(G[:, i], G[:, j])
        ln = float(np.linalg.norm(nrm))
        if ln <= 1e-12 * scale * scale:
            continue
        nrm /= ln
        d = float(np.sum(r * np.abs(nrm @ G)) - abs(nrm @ c))
        best = min(best, d)
    return max(best, 0.0) if math.isfinite(best) else 0.0


def zero_torque_force_inradius(M, lo, hi) -> float:
    """Radius of the largest origin-centred ball inside {f = U x : T x = 0, lo <= x <= hi}.

    The set is a polytope (a slice of the thrust box mapped to force space, not a zonotope): its
    vertices are images of thrust vectors with all but rank(T) rotors at a limit; the convex hull
    of those gives the facets.
    """
    from scipy.spatial import ConvexHull, QhullError

    M = np.asarray(M, dtype=float)
    n = M.shape[1]
    T, U = M[:3], M[3:]
    if n == 0:
        return 0.0
    rt = _rank(T)
    if rt:
        u_, s_, _ = np.linalg.svd(T, full_matrices=False)
        Tr = u_[:, :rt].T @ T  # independent torque rows
    else:
        Tr = np.zeros((0, n))
    points = []
    for free in itertools.combinations(range(n), rt):
        free = list(free)
        fixed = [k for k in range(n) if k not in free]
        Tf = Tr[:, free]
        if rt and abs(np.linalg.det(Tf)) <= 1e-12 * max(np.abs(Tr).max(), 1.0) ** rt:
            continue
        Tfinv = np.linalg.inv(Tf) if rt else None
        for corner in itertools.product((0, 1), repeat=len(fixed)):
            x = np.empty(n)
            x[fixed] = np.where(np.array(corner, dtype=bool), hi[fixed], lo[fixed])
            if rt:
                x[free] = -Tfinv @ (Tr[:, fixed] @ x[fixed])
                if np.any(x[free] < lo[free] - 1e-9) or np.any(x[free] > hi[free] + 1e-9):
                    continue
            points.append(U @ x)
    if len(points) < 4:
        return 0.0
    try:
        hull = ConvexHull(np.array(points))
    except QhullError:
        return 0.0
    return max(float(np.min(-hull.equations[:, 3])), 0.0)


def wrench_capability(Ma, lo, hi, failed=()) -> Capability:
    """Rank and inscribed radii of what the rotors with effectiveness Ma (6 x n) can produce."""
    n = Ma.shape[1]
    rank = _rank(Ma) if n else 0
    if n == 0:
        return Capability(0, 6, 0.0, 0.0, 0.0, tuple(failed))
    return Capability(
        rank,
        6 - rank,
        zonotope_inradius(Ma[3:], lo, hi),
        zonotope_inradius(Ma[:3], lo, hi),
        zero_torque_force_inradius(Ma, lo, hi),
        tuple(failed),
    )
