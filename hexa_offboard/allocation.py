"""Control allocation: body wrench [tau; f] -> rotor thrusts inside their limits.

    alloc = Allocator.from_airframe(airframe)
    res = alloc.allocate(wrench, priority_force=m * R.T @ -g)   # the -W_g force, body coordinates
    res.thrusts, res.allocated, res.unallocated, res.saturated, res.exact
    res.thrust_list, res.allocated_list          # the same as Python floats (cheaper on the hot path)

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
optimality, not a large-weight approximation).

Solvers (docs/allocation.md), each stopping only on a proof of optimality:
  reachable      generated straight-line M^-1 w and the box check (~1.5 us of Python)
  saturated      level 1 reachable: level 2 is a Euclidean projection in N - 3 dimensions, by
                 the dual method of Goldfarb-Idnani (`project`)
  torque out     projection onto the torque zonotope, then level 2 over the face's free thrusts
  of reach
  general        primal active-set bounded least squares per level, earlier levels as equality
                 constraints, KKT-certified (_bounded_ls): > 6 rotors, torque-lift trade-offs
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from hexa_offboard.errors import ConfigError
from hexa_offboard.geometry import RANK_TOL, Capability, matrix_rank, wrench_capability, zonotope_facets

# Requests larger than this (largest component, N or N m) are scaled down to it, direction kept, so the
# solver's arithmetic cannot overflow; no airframe is within many orders of magnitude of it.
MAX_REQUEST_NORM = 1e9
_ZERO6 = np.zeros(6)
_ZERO6.flags.writeable = False  # shared by every exact result: nothing left unallocated


class AllocationResult(NamedTuple):
    """An exact result shares one read-only zero `unallocated` and all-False `saturated` array."""
    thrusts: np.ndarray  # (N,) N, inside [thrust_min, thrust_max]; 0 for a failed rotor
    allocated: np.ndarray  # (6,) M @ thrusts
    unallocated: np.ndarray  # (6,) requested - allocated
    saturated: np.ndarray  # (N,) bool: rotor at a thrust limit
    exact: bool  # the request was met (to rounding)
    finite_input: bool = True  # False: the request had NaN/Inf; thrusts follow `nonfinite` policy


    @property
    def thrust_list(self) -> list:
        """The thrusts as Python floats (what the output stages and the log take)."""
        return self.thrusts.tolist()

    @property
    def allocated_list(self) -> list:
        return self.allocated.tolist()


class ExactAllocation:
    """AllocationResult for a request met exactly inside the box (normal flight), built on the
    hot path without numpy: `thrust_list` and `allocated_list` are Python floats, and the numpy
    fields (thrusts, allocated, unallocated, saturated) are made on first use."""

    __slots__ = ("thrust_list", "allocated_list", "_saturated", "_arrays")
    exact = True
    finite_input = True
    unallocated = _ZERO6

    def __init__(self, thrust_list: list, wrench: tuple, saturated: np.ndarray):
        self.thrust_list, self.allocated_list, self._saturated, self._arrays = thrust_list, wrench, saturated, None

    def _views(self) -> tuple:
        if self._arrays is None:
            self._arrays = (np.array(self.thrust_list), np.array(self.allocated_list, dtype=float))
        return self._arrays

    thrusts = property(lambda self: self._views()[0])
    allocated = property(lambda self: self._views()[1])
    saturated = property(lambda self: self._saturated)

    def __repr__(self) -> str:
        return f"ExactAllocation(thrusts={self.thrust_list!r}, allocated={self.allocated_list!r})"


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
        rank = matrix_rank(Ma) if act.size else 0
        # M^-1 for a square invertible M, else the minimum-norm (least-squares) pseudo-inverse.
        if act.size == 6 and rank == 6:
            self._P = np.linalg.inv(Ma)
        elif act.size:
            self._P = np.linalg.pinv(Ma, rcond=RANK_TOL)
        else:
            self._P = np.zeros((0, 6))
        self._need_min_norm = act.size > rank
        # Orthonormal basis of range(Ma): "same wrench" as an equality with independent rows.
        if act.size:
            U_ = np.linalg.svd(Ma, full_matrices=False)[0]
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
        self._build_fast_paths(rank)
        self._warm = None  # the general solver's last working set (per working-rotor set)
        self._warm_w = None  # and the request it solved
        return wrench_capability(Ma, self._lo, self._hi, failed=tuple(int(i) for i in np.flatnonzero(self._failed)))

    def _build_fast_paths(self, rank: int) -> None:
        """Python-float data for the hot paths (a small numpy op costs about 1-2 us here).

        Torque-first fast path, for working rotors with M of full column rank (six rotors, or
        five after a failure) and rank(T) = 3: with the torque held, x = T^+ tau + Zc v where the
        columns of Zc span null(T) and U Zc = Q has orthonormal columns, so the force error is
        ||v - Q^T (f - U T^+ tau)||^2 + const: level 2 is a Euclidean projection in d = N - 3
        dimensions onto the polytope the thrust box (and the gravity floor) cut out.
        """
        n = self.n_rotors
        na = self._act.size
        self._nosat = np.zeros(n, dtype=bool)
        self._nosat.flags.writeable = False
        self._exact_fn = _make_exact_fn(self._P, self._act, n, self._lo, self._hi) if rank == 6 else None
        Ma = self._Ma
        self._lo_l = self._lo.tolist()
        self._hi_l = self._hi.tolist()
        self._Mrows = Ma.tolist()
        self._fast_none = self.priorities == "none" and na == 6 and rank == 6
        if self._fast_none:
            PD = (self._P / self._weights[None, :]).tolist()
            self._Prows = self._P.tolist()
            self._cons_all = [r for row in PD for r in (row, [-v for v in row])]
            self._w_l = self._weights.tolist()
            self._project_6 = _projector(6)
        self._fast_qp = (
            self.priorities == "torque_first" and 4 <= na <= 6 and rank == na and matrix_rank(Ma[:3]) == 3
        )
        if not self._fast_qp:
            return
        T, U = Ma[:3], Ma[3:]
        Tp = np.linalg.pinv(T)
        Z = np.linalg.svd(T)[2][3:].T  # na x d, orthonormal basis of null(T)
        Q, R = np.linalg.qr(U @ Z)
        Zc = Z @ np.linalg.inv(R)
        self._d = na - 3
        self._Tp = Tp.tolist()
        self._Zc = [tuple(r) for r in Zc.tolist()]
        self._cons_v = [r for row in self._Zc for r in (row, tuple(-v for v in row))]
        self._Qt = Q.T.tolist()  # d x 3
        self._QUTp = (Q.T @ U @ Tp).tolist()  # d x 3
        self._UTp = (U @ Tp).tolist()  # 3 x 3
        self._Q = Q.tolist()  # 3 x d
        self._T_l = T.tolist()
        self._U_l = U.tolist()
        # Facets of the weighted torque zonotope Wt T.box (normals t_i x t_j): rows for the
        # projection as -nu . z >= -h(nu), and nu . t_k per rotor to read off the face's thrusts.
        wt = self._weights[:3]
        normals, support, dots = zonotope_facets(wt[:, None] * T, self._lo, self._hi)
        self._tz_rows = [tuple(r) for r in (-normals).tolist()]
        self._tz_rhs = (-support).tolist()
        self._tz_dots = dots.tolist()
        self._project_v = _projector(self._d)  # bound once: the hot path skips the dispatch
        self._faces: dict = {}  # free-rotor sets of torque-zonotope faces -> _face_data
        self._wt_l = wt.tolist()
        self._project_3 = _projector(3)

    # -- the hot path
    def allocate_exact(self, wrench):
        """The allocation of `wrench`, the controller's tuple of six floats, if every thrust it
        needs is strictly inside its limits; else None. The hot path's first try: no numpy, and
        no priority force, which changes nothing when the request is met. NaN fails the
        generated bound checks, so a non-finite request never returns here."""
        if self._exact_fn is not None and type(wrench) is tuple and len(wrench) == 6:
            xs = self._exact_fn(*wrench)
            if xs is not None:
                self._last = xs
                return ExactAllocation(xs, wrench, self._nosat)
        return None

    def allocate(self, wrench, priority_force=None) -> AllocationResult:
        exact = self.allocate_exact(wrench)
        if exact is not None:
            return exact
        w = np.asarray(wrench, dtype=float)
        wl = w.tolist()
        if w.shape != (6,):
            raise ConfigError(f"wrench must have 6 components [tau; f], got shape {w.shape}", source="allocator")
        if self._exact_fn is not None:
            xs = self._exact_fn(*wl)
            if xs is not None:
                thrusts = np.array(xs)
                self._last = thrusts
                # exact: the allocated wrench is the request (to rounding)
                return AllocationResult(thrusts, w.copy(), _ZERO6, self._nosat, True)
        if not all(map(math.isfinite, wl)):
            return self._nonfinite_result(w)
        if priority_force is not None:
            priority_force = np.asarray(priority_force, dtype=float)
            pl = priority_force.tolist()
            if priority_force.shape != (3,) or not all(map(math.isfinite, pl)):
                priority_force = None
            else:
                big = max(map(abs, pl))
                if big > MAX_REQUEST_NORM:  # keep its norm finite; only its direction and g matter
                    priority_force = priority_force * (MAX_REQUEST_NORM / big)
        if (self._fast_qp or self._fast_none) and max(map(abs, wl)) <= MAX_REQUEST_NORM:
            res = self._fast_saturated(w, wl, priority_force)
            if res is not None:
                return res
        return self._saturated(w, priority_force)

    def _fast_saturated(self, w, wl, priority_force):
        """Level 2 as a small Euclidean projection (see _build_fast_paths) by the dual method.

        Returns None when level 1 is not reachable (the projection's constraints are then
        inconsistent) or on numerical doubt: the general solver runs instead.
        """
        lo, hi = self._lo_l, self._hi_l
        if self._fast_none:
            D = self._w_l
            c = [D[k] * wl[k] for k in range(6)]
            rhs = [v for l, h in zip(lo, hi) for v in (l, -h)]
            z = self._project_6(c, self._cons_all, rhs, 60, None)
            if z is None:
                return None
            y = [z[k] / D[k] for k in range(6)]
            x = [r[0] * y[0] + r[1] * y[1] + r[2] * y[2] + r[3] * y[3] + r[4] * y[4] + r[5] * y[5] for r in self._Prows]
        else:
            t0, t1, t2, f0, f1, f2 = wl
            xp = [r[0] * t0 + r[1] * t1 + r[2] * t2 for r in self._Tp]
            c = [q[0] * f0 + q[1] * f1 + q[2] * f2 - (m[0] * t0 + m[1] * t1 + m[2] * t2)
                 for q, m in zip(self._Qt, self._QUTp)]
            rhs = [v for a, l, h in zip(xp, lo, hi) for v in (l - a, a - h)]
            rows = self._cons_v
            floor = False
            if priority_force is not None:
                p0, p1, p2 = priority_force.tolist()
                pn = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
                if pn > 1e-12:
                    n0, n1, n2 = p0 / pn, p1 / pn, p2 / pn
                    g = min(n0 * f0 + n1 * f1 + n2 * f2, pn)
                    fp = [m[0] * t0 + m[1] * t1 + m[2] * t2 for m in self._UTp]  # force of x_p
                    Q = self._Q
                    rows = rows + [tuple(n0 * Q[0][k] + n1 * Q[1][k] + n2 * Q[2][k] for k in range(self._d))]
                    rhs.append(g - (n0 * fp[0] + n1 * fp[1] + n2 * fp[2]))
                    floor = ((n0, n1, n2), g)
            z = self._project_v(c, rows, rhs, 60, None)
            if z is None:
                x = self._torque_out_of_reach(wl, floor)
                if x is None:
                    return None
                return self._finish(w, wl, x)
            if self._d == 3:
                z0, z1, z2 = z
                x = [a + r0 * z0 + r1 * z1 + r2 * z2 for a, (r0, r1, r2) in zip(xp, self._Zc)]
            else:
                x = [a + sum(rk * zk for rk, zk in zip(r, z)) for a, r in zip(xp, self._Zc)]
        return self._finish(w, wl, x)

    def _torque_out_of_reach(self, wl, floor):
        """Level 1 and 2 when the torque is out of reach (the usual saturated case otherwise).

        tau* = the projection of tau onto the torque zonotope T.box (Wt metric, facets
        precomputed). The thrusts giving tau* are those with every rotor the face's normals see at
        the bound that maximises them, and the others (F) solving T_F x_F = r inside their limits.
        If that set keeps the gravity floor (`floor` = (n, g), or False), (tau*, no shortfall) is
        the level-1 optimum, and level 2 is a projection over the face's free thrusts (often one
        dimension), by the same dual method. Returns the thrusts (list) or None: the general
        solver then decides (for instance when torque and lift must be traded).
        """
        wt = self._wt_l
        c = [wt[0] * wl[0], wt[1] * wl[1], wt[2] * wl[2]]
        active: list[int] = []
        z = self._project_3(c, self._tz_rows, self._tz_rhs, 60, active)
        if z is None or not active:
            return None  # no zonotope facet active: tau is reachable, the floor was the problem
        tau_star = [z[0] / wt[0], z[1] / wt[1], z[2] / wt[2]]
        na = len(self._lo_l)
        lo, hi = self._lo_l, self._hi_l
        x = [None] * na
        for a in active:  # every rotor a normal sees sits at the bound that maximises it
            for k, ck in enumerate(self._tz_dots[a]):
                if abs(ck) > 1e-9:
                    b = hi[k] if ck > 0.0 else lo[k]
                    if x[k] is not None and x[k] != b:
                        return None
                    x[k] = b
        free = tuple(k for k in range(na) if x[k] is None)
        face = self._face_data(free)
        if face is None:
            return None
        Tp, Zc, Qt, d = face
        T, U = self._T_l, self._U_l
        fixed = [k for k in range(na) if x[k] is not None]
        r = [tau_star[i] - sum(T[i][k] * x[k] for k in fixed) for i in range(3)]
        xp = [sum(row[i] * r[i] for i in range(3)) for row in Tp]  # particular x_F
        for k, v in zip(free, xp):
            x[k] = v
        # the particular solution must reproduce tau* (the face is consistent)
        scale = 1.0 + max(map(abs, tau_star))
        for i in range(3):
            if abs(sum(T[i][k] * x[k] for k in range(na)) - tau_star[i]) > 1e-9 * scale:
                return None
        if d == 0:
            if any(not lo[k] - 1e-9 <= x[k] <= hi[k] + 1e-9 for k in free):
                return None
        else:
            fres = [wl[3 + i] - sum(U[i][k] * x[k] for k in range(na)) for i in range(3)]
            cv = [sum(q[i] * fres[i] for i in range(3)) for q in Qt]
            rows, rhs = [], []
            for k, zr in zip(free, Zc):
                rows.append(zr)
                rhs.append(lo[k] - x[k])
                rows.append(tuple(-v for v in zr))
                rhs.append(x[k] - hi[k])
            if floor:
                (n0, n1, n2), g = floor
                nU = [n0 * U[0][k] + n1 * U[1][k] + n2 * U[2][k] for k in range(na)]
                rows.append(tuple(sum(nU[k] * zr[j] for k, zr in zip(free, Zc)) for j in range(d)))
                rhs.append(g - sum(nU[k] * x[k] for k in range(na)))
            v = project(cv, rows, rhs)
            if v is None:
                return None
            for k, zr in zip(free, Zc):
                x[k] += sum(a * b for a, b in zip(zr, v))
            return x
        if floor:
            (n0, n1, n2), g = floor
            U = self._U_l
            up = sum((n0 * U[0][k] + n1 * U[1][k] + n2 * U[2][k]) * x[k] for k in range(na))
            if up < g - 1e-9 * (1.0 + abs(g)):
                return None  # torque and lift must be traded: the general solver does it
        return x

    def _face_data(self, free):
        """Cached per set of free rotors F: (T_F^+ rows, Zc rows, Q^T rows, d) with Zc spanning
        null(T_F) scaled so that U_F Zc = Q has orthonormal columns; None if U_F is singular there."""
        cached = self._faces.get(free)
        if cached is not None or free in self._faces:
            return cached
        F = list(free)
        TF, UF = self._Ma[:3, F], self._Ma[3:, F]
        rt = matrix_rank(TF) if F else 0
        Tp = np.linalg.pinv(TF, rcond=RANK_TOL) if F else np.zeros((0, 3))
        d = len(F) - rt  # the face's free directions (the free torques span the face's plane)
        data = (Tp.tolist(), [], [], 0)
        if d:
            Z = np.linalg.svd(TF)[2][rt:].T
            Qm, Rm = np.linalg.qr(UF @ Z)
            data = None  # a force-blind free direction: level 3 needed, the general solver does it
            if matrix_rank(Rm) == d:
                data = (Tp.tolist(), [tuple(r) for r in (Z @ np.linalg.inv(Rm)).tolist()], Qm.T.tolist(), d)
        self._faces[free] = data
        return data

    def _finish(self, w, wl, x) -> AllocationResult:
        """Result arrays for the working rotors' thrusts x (a list), snapped into the box."""
        lo, hi = self._lo_l, self._hi_l
        na = len(x)
        tol = self._thrust_tol * 1e3
        sat = [False] * na
        for i in range(na):
            if x[i] >= hi[i] - tol:
                x[i] = min(x[i], hi[i])  # rounding only: the projection keeps x in the box
                sat[i] = True
            elif x[i] <= lo[i] + tol:
                x[i] = max(x[i], lo[i])
                sat[i] = True
        if na == 6:
            x0, x1, x2, x3, x4, x5 = x
            alloc = [m0 * x0 + m1 * x1 + m2 * x2 + m3 * x3 + m4 * x4 + m5 * x5 for m0, m1, m2, m3, m4, m5 in self._Mrows]
        else:
            alloc = [sum(mi * xi for mi, xi in zip(m, x)) for m in self._Mrows]
        unalloc = [wl[k] - alloc[k] for k in range(6)]
        exact = max(map(abs, unalloc)) <= self._wrench_tol
        if self._all_active:
            thrusts = np.array(x)
            saturated = np.array(sat)
        else:
            thrusts = np.zeros(self.n_rotors)
            thrusts[self._act] = x
            saturated = np.zeros(self.n_rotors, dtype=bool)
            saturated[self._act] = sat
        self._last = thrusts
        return AllocationResult(thrusts, np.array(alloc), np.array(unalloc), saturated, exact)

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
        thrusts = np.zeros(self.n_rotors) if self.nonfinite == "zero" else np.array(self._last, dtype=float)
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
        state = np.zeros(nz, dtype=np.int8)
        wl = w.tolist()
        near = self._warm is not None and max(abs(a - b) for a, b in zip(wl, self._warm_w)) <= 0.1 * (1.0 + max(map(abs, wl)))
        self._warm_w = wl
        if near:
            # A request close to the last one (closed loop): start from the last solution's rotors at
            # limits, the active set changes by a rotor or two (any feasible start is valid).
            state[:n] = self._warm
            z[:n] = np.where(self._warm < 0, self._lo, np.where(self._warm > 0, self._hi, np.clip(x_ls, self._lo, self._hi)))
        else:
            z[:n] = np.minimum(np.maximum(x_ls, self._lo), self._hi)
            state[:n] = np.where(x_ls <= self._lo, -1, np.where(x_ls >= self._hi, 1, 0))
        if nz > n:  # slacks consistent with the hard equality
            along = float(E[0, :n] @ z[:n])
            z[n] = max(0.0, e0[0] - along)
            z[n + 1] = along + z[n] - e0[0]
            state[n] = -1 if z[n] == 0.0 else 0
            state[n + 1] = -1 if z[n + 1] == 0.0 else 0
        if self._need_min_norm:
            # Level 3 over the thrusts only: the slacks are fixed by the thrusts and level 1.
            A3 = np.zeros((n, nz))
            A3[:, :n] = np.eye(n)
            E3 = np.zeros((self._range_rows.shape[0], nz))
            E3[:, :n] = self._range_rows
            levels = levels + [(A3, np.zeros(n))]
        zl, sl, lol, hil = z.tolist(), state.tolist(), lo.tolist(), hi.tolist()
        El = E.tolist()
        for k, (A, b) in enumerate(levels):
            if k == 2:  # level 3 holds the wrench (independent rows) and the shortfall slack
                El = E.tolist() + E3.tolist() + ([[0.0] * n + [1.0, 0.0]] if nz > n else [])
            Al = A.tolist()
            zl, sl, capped = _bounded_ls(Al, b.tolist(), El, zl, sl, lol, hil, self._range, self._thrust_tol, self._max_iter)
            self.hit_iteration_limit += capped
            El = El + Al
        x = np.minimum(np.maximum(np.array(zl[:n]), self._lo), self._hi)  # rounding only: steps stay in the box
        self._warm = np.array(sl[:n], dtype=np.int8)
        return self._result(x, w, exact=None)


def _bounded_ls(A, b, E, x, state, lo, hi, x_range, step_tol, max_iter):
    """min ||A x - b||^2 over lo <= x <= hi with E x held at its current value (lists of floats).

    Primal active set from the feasible x; `state[i]` is -1 / +1 for a variable held at its
    lower / upper bound, 0 for a free one. Each step solves the KKT system of the free variables;
    a bound is released only on a negative multiplier, and the loop ends when every bound
    multiplier has the right sign: a KKT certificate, so the point is a minimiser. Returns
    (x, state, capped); capped (the iteration cap, never seen in tests) still leaves x feasible.
    In pure Python: the systems are at most ~16 x 16 and numpy's per-call cost dominates there.
    """
    nz = len(x)
    k_rows = len(A)
    m = len(E)
    H = [[sum(A[r][i] * A[r][j] for r in range(k_rows)) for j in range(nz)] for i in range(nz)]
    Atb = [sum(A[r][i] * b[r] for r in range(k_rows)) for i in range(nz)]
    x = list(x)
    state = list(state)
    a_max = max((abs(v) for row in A for v in row), default=0.0)
    b_max = max(map(abs, b), default=0.0)
    h_max = max((abs(v) for row in H for v in row), default=0.0)
    mult_tol = 1e-10 * (h_max * x_range + max(map(abs, Atb), default=0.0) + 1e-300)
    obj_floor = (1e-13 * (a_max * x_range + b_max)) ** 2
    for _ in range(max_iter):
        res = [sum(a * v for a, v in zip(row, x)) - bi for row, bi in zip(A, b)]
        obj = sum(v * v for v in res)
        if obj <= obj_floor:
            return x, state, False  # the level's target is met: nothing better exists
        g = [sum(h * v for h, v in zip(row, x)) - c for row, c in zip(H, Atb)]
        F = [i for i in range(nz) if state[i] == 0]
        nf = len(F)
        step = None
        if m == 0 and nf >= k_rows:
            # No equalities: the minimum-norm step p = -A_F^+ res, through the small k x k system
            # (A_F A_F^T) y = res when A_F has full row rank (else the KKT system below).
            AF = [[row[i] for i in F] for row in A]
            y = _solve_small([[sum(a * b for a, b in zip(ra, rb)) for rb in AF] for ra in AF], res)
            if y is not None:
                p = [-sum(AF[r][a_] * y[r] for r in range(k_rows)) for a_ in range(nf)]
                step = p, [], sum(sum(a * v for a, v in zip(ra, p)) ** 2 for ra in AF)
        if step is None:
            step = _kkt_step(H, E, F, g)
        # decrease = p'Hp (twice the objective's decrease along p); a singular Hessian lets p carry
        # a zero-curvature direction, so stationarity is judged by the decrease, not by |p|.
        p, mu, decrease = step
        if nf == 0 or decrease <= 1e-13 * obj or max(map(abs, p)) <= step_tol:
            worst, k = -mult_tol, -1
            for i in range(nz):
                if state[i]:
                    s = g[i] + sum(E[r][i] * mu[r] for r in range(m))
                    nu = -s * state[i]  # the bound multiplier: s at a lower bound, -s at an upper
                    if nu < worst:
                        worst, k = nu, i
            if k < 0:
                return x, state, False
            state[k] = 0
            continue
        # Longest step along p that stays in the box (at most the full step).
        alpha, blk = 1.0, -1
        for a_, i in enumerate(F):
            pa = p[a_]
            if pa > 0.0:
                t = (hi[i] - x[i]) / pa
            elif pa < 0.0:
                t = (lo[i] - x[i]) / pa
            else:
                continue
            if t < alpha:
                alpha, blk = max(t, 0.0), a_
        for a_, i in enumerate(F):
            x[i] += alpha * p[a_]
        if blk >= 0:
            i = F[blk]
            if p[blk] > 0.0:
                state[i], x[i] = 1, hi[i]
            else:
                state[i], x[i] = -1, lo[i]
    return x, state, True


def _kkt_step(H, E, F, g):
    """(p, mu, p'Hp) from the KKT system of the free variables F with E_F p = 0."""
    nf, m = len(F), len(E)
    size = nf + m
    K = [[0.0] * size for _ in range(size)]
    for a_, i in enumerate(F):
        Hi = H[i]
        Ka = K[a_]
        for c_, j in enumerate(F):
            Ka[c_] = Hi[j]
        for r in range(m):
            Ka[nf + r] = K[nf + r][a_] = E[r][i]
    sol = _solve_consistent(K, [-g[i] for i in F] + [0.0] * m)
    p = sol[:nf]
    return p, sol[nf:], sum(p[a_] * sum(K[a_][c_] * p[c_] for c_ in range(nf)) for a_ in range(nf))


def _solve_consistent(K, rhs):
    """A solution of the symmetric, consistent (possibly singular) system K y = rhs.

    Gaussian elimination with partial pivoting; a column without a usable pivot is a free
    variable set to 0 (the KKT systems here are always consistent: rhs is orthogonal to null(K)).
    """
    n = len(rhs)
    if n == 0:
        return []
    if n > 8:  # here numpy's LAPACK call beats Python elimination despite its ~20 us overhead
        Ka, ra = np.array(K), np.array(rhs)
        try:
            y = np.linalg.solve(Ka, ra)
            if np.all(np.isfinite(y)) and np.max(np.abs(Ka @ y - ra)) <= 1e-10 * (1.0 + np.max(np.abs(ra))):
                return y.tolist()
        except np.linalg.LinAlgError:
            pass
        return np.linalg.lstsq(Ka, ra, rcond=None)[0].tolist()  # singular: the minimum-norm solution
    M = [row[:] + [rhs[i]] for i, row in enumerate(K)]
    scale = max(max(abs(v) for v in row) for row in M) or 1.0
    tiny = 1e-12 * scale
    pivots = []
    r = 0
    for col in range(n):
        if r == n:
            break
        piv = max(range(r, n), key=lambda q: abs(M[q][col]))
        if abs(M[piv][col]) <= tiny:
            continue
        M[r], M[piv] = M[piv], M[r]
        Mr = M[r]
        pv = Mr[col]
        for q in range(r + 1, n):
            Mq = M[q]
            f = Mq[col] / pv
            if f != 0.0:
                for c in range(col, n + 1):
                    Mq[c] -= f * Mr[c]
        pivots.append(col)
        r += 1
    y = [0.0] * n
    for row in range(len(pivots) - 1, -1, -1):
        col = pivots[row]
        Mr = M[row]
        acc = Mr[n] - sum(Mr[c] * y[c] for c in range(col + 1, n))
        y[col] = acc / Mr[col]
    return y


def _make_exact_fn(P, act, n, lo, hi):
    """Straight-line Python for x = P w with the box check: about 1.5 us against ~8 us in numpy.

    Returns f(w0..w5) -> the N thrusts as a list (0.0 for failed rotors), or None when any thrust
    is not strictly inside its limits (or is NaN).
    """
    lines = ["def exact(w0, w1, w2, w3, w4, w5):"]
    out = ["0.0"] * n
    for k, i in enumerate(act):
        terms = " + ".join(f"{float(P[k, j])!r} * w{j}" for j in range(6))
        lines.append(f"    x{k} = {terms}")
        lines.append(f"    if not ({float(lo[k])!r} < x{k} < {float(hi[k])!r}):")
        lines.append("        return None")
        out[int(i)] = f"x{k}"
    lines.append(f"    return [{', '.join(out)}]")
    namespace: dict = {}
    exec("\n".join(lines), namespace)  # noqa: S102 - generated from numbers we computed
    return namespace["exact"]


def project(c, rows, rhs, max_iter: int = 60, active_out=None):
    """argmin ||z - c||^2 subject to rows[j] . z >= rhs[j] (z, c and every row of one length d):
    the dual active-set method of Goldfarb and Idnani (1983), with the Hessian the identity.

    Starts at the unconstrained minimum c and adds the most violated constraint until none is;
    every iterate is dual feasible (multipliers >= 0, z - c = sum u_i a_i), so a stop with all
    constraints met is the optimum. Returns z (a list), or None if the constraints are
    inconsistent, on the iteration cap, or if the final KKT check fails (the caller then uses the
    general solver). If `active_out` is a list, the indices of the constraints active at the
    optimum are put in it.

    One algorithm for every d, run as straight-line Python generated for each d (`_projector`):
    the torque-first hot path projects in 3-D about 40 000 times a second, and loops over
    coordinates cost it more than twice the unrolled arithmetic.
    """
    return _projector(len(c))(c, rows, rhs, max_iter, active_out)


@functools.lru_cache(maxsize=None)
def _projector(d: int):
    """`project` for vectors of length d, generated once: the template below with every vector
    operation written out over the coordinates 0..d-1."""
    if d < 1:
        raise ValueError(f"projection needs at least one dimension, got {d}")
    ks = range(d)

    def vec(name):  # "z0, z1, z2" (a trailing comma makes d = 1 a tuple too)
        return ", ".join(f"{name}{k}" for k in ks) + ("," if d == 1 else "")

    def dot(a, b):  # "a0 * b0 + a1 * b1 + a2 * b2", a and b formats of k
        return " + ".join(f"{a.format(k=k)} * {b.format(k=k)}" for k in ks)

    def each(fmt):  # one statement per coordinate, on its own line
        return "\n".join(fmt.format(k=k) for k in ks)

    src = f"""
def project_{d}(c, rows, rhs, max_iter, active_out):
    {vec("z")} = c
    scale = 1.0 + max(map(abs, rhs)) + {" + ".join(f"abs(z{k})" for k in ks)}
    tol = 1e-12 * scale
    active = []
    u = []
    for _ in range(max_iter):
        worst, p = -tol, -1
        j = 0
        for {vec("a")} in rows:
            s = {dot("a{k}", "z{k}")} - rhs[j]
            if s < worst:
                worst, p = s, j
            j += 1
        if p < 0:
            break
        {vec("n")} = rows[p]
        nn = {dot("n{k}", "n{k}")}
        u_p = 0.0
        while True:
            q = len(active)
            if q == 0:
                r = ()
                {vec("d")} = {vec("n")}
            else:
                A = [rows[i] for i in active]
                h = [{dot("ai[{k}]", "n{k}")} for ai in A]
                if q == 1:  # Gram systems of one or two active normals in closed form
                    {vec("a")} = A[0]
                    r = [h[0] / ({dot("a{k}", "a{k}")})]
                elif q == 2:
                    ({vec("a")}), ({vec("b")}) = A
                    gaa, gbb, gab = {dot("a{k}", "a{k}")}, {dot("b{k}", "b{k}")}, {dot("a{k}", "b{k}")}
                    det = gaa * gbb - gab * gab
                    if det <= 1e-13 * gaa * gbb:
                        return None
                    r = [(h[0] * gbb - h[1] * gab) / det, (gaa * h[1] - gab * h[0]) / det]
                else:
                    G = [[{dot("ai[{k}]", "aj[{k}]")} for aj in A] for ai in A]
                    r = _solve_small(G, h)
                    if r is None:
                        return None
                {vec("d")} = {vec("n")}
                for ri, ai in zip(r, A):
{_indent(each("d{k} -= ri * ai[{k}]"), 20)}
            t_dual, blk = math.inf, -1
            for i in range(q):
                ri = r[i]
                if ri > 1e-14 and u[i] / ri < t_dual:
                    t_dual, blk = u[i] / ri, i
            curv = {dot("d{k}", "n{k}")}
            if curv > 1e-12 * nn:
                viol = {dot("n{k}", "z{k}")} - rhs[p]
                t_primal = max(-viol / curv, 0.0)
                t = t_primal if t_primal <= t_dual else t_dual
{_indent(each("z{k} += t * d{k}"), 16)}
                for i in range(q):
                    u[i] -= t * r[i]
                u_p += t
                if t_primal <= t_dual:
                    active.append(p)
                    u.append(u_p)
                    break
            else:
                if blk < 0:
                    return None  # a_p is a combination of active normals that cannot be relaxed
                for i in range(q):
                    u[i] -= t_dual * r[i]
                u_p += t_dual
            del active[blk]
            del u[blk]
    else:
        return None
    # KKT check: stationarity z - c = sum u_i a_i with u >= 0 (feasibility was checked above).
{_indent(each("g{k} = z{k} - c[{k}]"), 4)}
    for ui, i in zip(u, active):
        if ui < -1e-9 * scale:
            return None
        a = rows[i]
{_indent(each("g{k} -= ui * a[{k}]"), 8)}
    if max({", ".join(f"abs(g{k})" for k in ks)}{", 0.0" if d == 1 else ""}) > 1e-8 * scale:
        return None
    if active_out is not None:
        active_out[:] = active
    return [{vec("z").rstrip(",")}]
"""
    namespace = {"math": math, "_solve_small": _solve_small}
    exec(src, namespace)  # noqa: S102 - generated from the template above
    return namespace[f"project_{d}"]


def _indent(text: str, n: int) -> str:
    return "\n".join(" " * n + line for line in text.splitlines())


def _solve_small(G, h):
    """Gaussian elimination with partial pivoting for the tiny Gram systems; None if singular."""
    n = len(h)
    A = [row[:] + [h[i]] for i, row in enumerate(G)]
    tiny = 1e-13 * max((abs(v) for row in G for v in row), default=0.0)
    for col in range(n):
        piv = max(range(col, n), key=lambda r: abs(A[r][col]))
        if abs(A[piv][col]) <= tiny:
            return None
        A[col], A[piv] = A[piv], A[col]
        pv = A[col][col]
        for r in range(col + 1, n):
            f = A[r][col] / pv
            if f:
                Ar, Ac = A[r], A[col]
                for k in range(col, n + 1):
                    Ar[k] -= f * Ac[k]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        x[i] = (A[i][n] - sum(A[i][k] * x[k] for k in range(i + 1, n))) / A[i][i]
    return x
