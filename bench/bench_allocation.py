"""Control allocation and motor map costs, beside scipy / plain-numpy baselines.

Run: python -m bench.bench_allocation [--quick] [--json]

Wrenches are drawn once from a fixed seed on the 1.5 kg tilted hexarotor
(config/airframes/tilted_hex_1p5kg.yaml): torques ~ N(0, (0.1..3 N m)^2), forces ~ N(0, (5..60 N)^2),
split into those the box can meet exactly (feasible) and those it cannot (saturated).

- feasible:        ours (generated straight-line M^-1 w + box check) vs plain numpy (M^-1 @ w,
                   np.all box check, result arrays).
- saturated, none: one level (the weighted wrench error) vs scipy lsq_linear(method="bvls") on the
                   same objective: the same problem, solved by both.
- saturated, torque_first (with/without the gravity priority force): our lexicographic allocator
                   vs lsq_linear on the single-level problem (scipy has no lexicographic solver,
                   so its baseline solves an easier problem).
- general solver:  the numpy active set every case falls back to (level 1 unreachable, > 6 rotors).
- octorotor:       8-rotor omnidirectional test airframe, feasible (min-norm) and saturated.
- motor map:       thrust_to_command / command_to_thrust, ours (scalar) vs vectorised numpy.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
from scipy.optimize import lsq_linear

from bench.timing import bench_main, summary_us, time_calls
from hexa_offboard.airframe import Airframe, Rotor, load_airframe
from hexa_offboard.allocation import Allocator
from hexa_offboard.motors import MotorMap

AIRFRAME = "config/airframes/tilted_hex_1p5kg.yaml"


def _octorotor() -> Airframe:
    rotors = []
    L = 0.3
    for k, s in enumerate(itertools.product((-1, 1), repeat=3)):
        p = np.array(s) * L / math.sqrt(3.0)
        e = np.eye(3)[k % 3]
        axis = np.cross(p, e) + 0.3 * np.cross(p, np.cross(p, e)) / L
        rotors.append(Rotor(tuple(p), tuple(axis / np.linalg.norm(axis)), 0.01 * (-1) ** k, -8.0, 8.0))
    return Airframe("omni-octo", 2.0, np.diag([0.05] * 3), tuple(rotors))


def _wrenches(alloc, n, seed=0):
    rng = np.random.default_rng(seed)
    feas, sat = [], []
    while len(feas) < n or len(sat) < n:
        w = np.concatenate([rng.normal(size=3) * rng.uniform(0.1, 3), rng.normal(size=3) * rng.uniform(5, 60)])
        (feas if alloc.allocate(w).exact else sat).append(w)
    return feas[:n], sat[:n]


def _numpy_exact(Minv, lo, hi):
    def run(w):
        x = Minv @ w
        if np.all(x >= lo) and np.all(x <= hi):
            return x, w.copy(), np.zeros(6), np.zeros(x.size, dtype=bool), True
        return None

    return run


def run(quick: bool = False) -> dict:
    n = 100 if quick else 400
    reps = 2 if quick else 5
    af = load_airframe(AIRFRAME)
    M, lo, hi = af.effectiveness, af.thrust_min, af.thrust_max
    alloc = Allocator.from_airframe(af)
    flat = Allocator.from_airframe(af, priorities="none")
    feas, sat = _wrenches(alloc, n)
    pf = np.array([0.0, 0.0, -af.mass * 9.81])
    out = {}

    ours = time_calls(alloc.allocate, [(w,) for w in feas], repeats=reps)
    base = time_calls(_numpy_exact(np.linalg.inv(M), lo, hi), [(w,) for w in feas], repeats=reps)
    out["allocation_feasible_hex"] = summary_us(ours, base)

    def scipy_bvls(w):
        return lsq_linear(M, w, bounds=(lo, hi), method="bvls")

    scipy_s = time_calls(scipy_bvls, [(w,) for w in sat[: max(20, n // 4)]], warmup=5)
    out["allocation_saturated_none_hex"] = summary_us(time_calls(flat.allocate, [(w,) for w in sat], repeats=reps), scipy_s)
    out["allocation_saturated_torque_first_hex"] = summary_us(
        time_calls(alloc.allocate, [(w,) for w in sat], repeats=reps), scipy_s
    )
    out["allocation_saturated_torque_first_gravity_hex"] = summary_us(
        time_calls(lambda w: alloc.allocate(w, priority_force=pf), [(w,) for w in sat], repeats=reps), scipy_s
    )
    out["allocation_general_solver_hex"] = summary_us(
        time_calls(lambda w: alloc._saturated(w, None), [(w,) for w in sat[: max(20, n // 4)]], warmup=5), scipy_s
    )

    failed = Allocator.from_airframe(af)
    t0 = time.perf_counter()
    failed.set_rotor_failed(2)
    rebuild = time.perf_counter() - t0
    out["allocation_saturated_one_rotor_failed_hex"] = summary_us(
        time_calls(lambda w: failed.allocate(w, priority_force=pf), [(w,) for w in sat], repeats=reps)
    )
    out["allocation_rotor_failure_rebuild"] = {"median": rebuild * 1e3, "p99": None, "unit": "ms", "baseline_median": None}

    octo = _octorotor()
    oalloc = Allocator.from_airframe(octo)
    ofeas, osat = _wrenches(oalloc, max(20, n // 4), seed=1)
    opinv = np.linalg.pinv(octo.effectiveness)
    out["allocation_feasible_octo"] = summary_us(
        time_calls(oalloc.allocate, [(w,) for w in ofeas], repeats=reps),
        time_calls(_numpy_exact(opinv, octo.thrust_min, octo.thrust_max), [(w,) for w in ofeas], repeats=reps),
    )
    out["allocation_saturated_octo"] = summary_us(
        time_calls(oalloc.allocate, [(w,) for w in osat], warmup=5),
        time_calls(
            lambda w: lsq_linear(octo.effectiveness, w, bounds=(octo.thrust_min, octo.thrust_max), method="bvls"),
            [(w,) for w in osat],
            warmup=5,
        ),
    )

    mm = MotorMap.from_airframe(af)
    thrusts = [alloc.allocate(w).thrusts for w in feas + sat]
    tmax, tneg = af.thrust_max, -af.thrust_min

    def numpy_map(t):
        t = np.where(np.isfinite(t), t, 0.0)
        u = np.where(t >= 0, np.sqrt(np.clip(t / tmax, 0, 1)), -np.sqrt(np.clip(-t / tneg, 0, 1)))
        return np.where(np.abs(u) < mm.dead_band, 0.0, u)

    out["motor_thrust_to_command"] = summary_us(
        time_calls(mm.thrust_to_command_list, [(t,) for t in thrusts], repeats=reps),
        time_calls(numpy_map, [(t,) for t in thrusts], repeats=reps),
    )
    def numpy_inverse(u):
        u = np.where(np.isnan(u), 0.0, np.clip(u, -1.0, 1.0))
        u = np.where(np.abs(u) < mm.dead_band, 0.0, u)
        sq = u * np.abs(u)
        return np.where(sq >= 0.0, tmax * sq, tneg * sq)

    cmds = [(np.array(mm.thrust_to_command_list(t)),) for t in thrusts[:n]]
    out["motor_command_to_thrust"] = summary_us(
        time_calls(mm.command_to_thrust_list, cmds, repeats=reps), time_calls(numpy_inverse, cmds, repeats=reps)
    )
    return out


def main() -> None:
    bench_main("bench.bench_allocation", run, __doc__)


if __name__ == "__main__":
    main()
