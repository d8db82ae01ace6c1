"""Design-tool cost: the full Fig. 5 surfaces and the default `hexa-offboard design` computation.

Run: python -m bench.bench_design [--quick] [--json]

Fig. 5 is zeta (eq. 13) over alpha, beta = 0..90 deg at 1-degree steps (91 x 91 points) for the
three weights c_F = 1, 0, 0.5. Ours: hexa_offboard.design.wrench_radii on the whole grid at once
(F_min and T_min are shared by the three cases). Baseline: a plain per-point loop transcribing
eq. 1-2, 5, 11-12 with numpy (rotation matrices, np.cross over the 15 pairs), as one would first
write it. Both give the same surfaces (the largest difference is printed).
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

from hexa_offboard import design
from hexa_offboard.se3 import rot_x, rot_y, rot_z
from bench.timing import bench_main

CASES = (1.0, 0.0, 0.5)
PAIRS = np.array(list(itertools.combinations(range(6), 2)))


def grid_deg(step):
    return np.arange(0.0, 90.0 + step / 2, step)


def surfaces_vectorised(deg):
    A, B = np.meshgrid(np.radians(deg), np.radians(deg), indexing="ij")
    F, T = design.wrench_radii(A, B)
    return np.stack([design.objective(F, T, c) for c in CASES])


def _radius_per_point(G):
    """eq. 11 for one generator set: the 15 pair normals at once, parallel pairs skipped."""
    C = np.cross(G[PAIRS[:, 0]], G[PAIRS[:, 1]])
    n = np.linalg.norm(C, axis=1)
    ok = n > 1e-9
    if not ok.any() or np.linalg.matrix_rank(G) < 3:
        return 0.0
    return float(np.min(np.abs(C[ok] @ G.T).sum(axis=1) / n[ok]))


def surfaces_baseline(deg):
    Z = np.empty((len(CASES), deg.size, deg.size))
    e1, e3 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    for ia, a in enumerate(np.radians(deg)):
        for ib, b in enumerate(np.radians(deg)):
            u, t = np.empty((6, 3)), np.empty((6, 3))
            for k in range(6):
                s = 1.0 if k % 2 == 0 else -1.0
                Rz = rot_z(k * math.pi / 3.0)
                u[k] = Rz @ rot_x(s * a) @ rot_y(s * b) @ e3
                t[k] = np.cross(Rz @ e1, u[k])
            F, T = _radius_per_point(u), _radius_per_point(t)
            for ic, c in enumerate(CASES):
                Z[ic, ia, ib] = c * F + (1.0 - c) * T
    return Z


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def run(quick: bool = False) -> dict:
    step = 2.0 if quick else 1.0  # quick: a 46 x 46 grid, same comparison, a quarter of the points
    deg = grid_deg(step)
    ours, Z = _median_time(lambda: surfaces_vectorised(deg), 5 if quick else 15)
    base, Zb = _median_time(lambda: surfaces_baseline(deg), 1 if quick else 3)
    diff = float(np.max(np.abs(Z - Zb)))
    from hexa_offboard.commands.design import compute

    default, _ = _median_time(lambda: compute([1.0, 0.0, 0.5]), 1 if quick else 3)
    n = deg.size
    return {
        "design_fig5_surfaces": {
            "median": ours,
            "unit": "s",
            "baseline_median": base,
            "note": f"{n} x {n} x 3 zeta surface ({step:g} deg grid); baseline: per-point loop; agree to {diff:.1e}",
        },
        "design_default_command_compute": {
            "median": default,
            "unit": "s",
            "baseline_median": None,
            "note": "Tables I-II and all Section II claims (about 30 tilt optimisations, 26 of them batched)",
        },
    }


def main() -> None:
    bench_main("bench.bench_design", run, __doc__)


if __name__ == "__main__":
    main()
