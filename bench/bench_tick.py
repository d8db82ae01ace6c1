"""The service's per-tick work, in process (no sockets): what one control tick costs on a warm CPU.

Run: python -m bench.bench_tick [--quick] [--json]

The deployment is config/sitl.yaml (1.5 kg tilted hexarotor, its gains, NED gravity); states are
small random errors about the mission's reference (take-off and the paper trajectory); the few
whose allocation saturates are left out, so every allocation is exact, as in normal flight.

- controller+allocation: GeometricController.evaluate_flat, then Allocator.allocate with the
  gravity priority force -- the pair the 3 us target is about. Baseline: the same maths in plain
  numpy (hexa_offboard.control_reference.evaluate, then M^-1 @ W with a box check).
- controller+allocation_compiled (and _after_sleep): the same pair with its two kernels in C
  (bench/compiled.py): what an optional compiled kernel would take off a tick. Baseline: the
  Python pair in the same run. Not a target: the figure issue 17's decision on a compiled kernel
  rests on (docs/performance.md, Decisions).
- service_track_tick: OffboardService._track, the whole tracking tick of the service: state
  unpacking, reference, controller, allocation, motor map, packing SET_ACTUATOR_CONTROL_TARGET,
  the log row (the send goes to a link that only counts). Baseline: the numpy transcription of the
  same pipeline (control_reference, M^-1 @ W, a vectorised signed-square map, a new pymavlink
  message per tick).
- service_track_tick_after_sleep: the same _track, each call right after a 4 ms sleep (the
  service's wait at 250 Hz). Baseline: the warm figure again, measured beside it. Not a target:
  it shows how much slower this machine runs the tick after a wake-up than the warm rows say
  (docs/performance.md, "What limits the SITL figures"); run it on the board you fly.
"""

from __future__ import annotations

import os

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bench import compiled
from bench.timing import bench_main, summary_us, time_after_sleep, time_calls
from hexa_offboard import control_reference
from hexa_offboard.config import load_deployment
from hexa_offboard.control import Reference
from hexa_offboard.dynamics import RigidBodyState
from hexa_offboard.mavlink.codec import VehicleState
from hexa_offboard.offboard import OffboardService
from hexa_offboard.se3 import exp_so3

SITL_YAML = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "config", "sitl.yaml")


class _CountingLink:
    class counters:
        tx_packets = 0

    def send(self, buf) -> bool:
        return True


def _cases(service, n, seed=0):
    """(now, VehicleState) pairs: small errors about the mission reference at random times."""
    rng = np.random.default_rng(seed)
    m = service.dep.mission
    span = m.takeoff_duration_s + m.trajectory.duration_s
    out = []
    for _ in range(n):
        now = float(rng.uniform(0.0, span))
        r = service.mission.reference_flat(now)
        R = np.array(r[:9]).reshape(3, 3) @ exp_so3(rng.normal(scale=0.02, size=3))
        p = np.array(r[9:12]) + rng.normal(scale=0.02, size=3)
        out.append((now, VehicleState(R, p, rng.normal(scale=0.05, size=3), rng.normal(scale=0.05, size=3), now, now)))
    return out


def run(quick: bool = False) -> dict:
    n, reps = (200, 5) if quick else (500, 20)
    dep = load_deployment(SITL_YAML)
    s = OffboardService(dep, log_dir=None, out=lambda line: None)
    s.link = _CountingLink()
    s.mission.start(0.0, np.eye(4))
    af, gains, g = dep.airframe, dep.control.gains, s.gravity
    Minv = np.linalg.inv(af.effectiveness)
    lo, hi = af.thrust_min, af.thrust_max
    weight = -af.mass * g
    cases = _cases(s, n)
    flat = [(tuple((*st.R.ravel().tolist(), *st.p.tolist(), *st.omega.tolist(), *st.v.tolist())), s.mission.reference_flat(now), st.R)
            for now, st in cases]  # fmt: skip
    numpy_cases = []
    for now, st in cases:
        a = np.array(s.mission.reference_flat(now))
        H = np.eye(4)
        H[:3, :3], H[:3, 3] = a[:9].reshape(3, 3), a[9:12]
        numpy_cases.append((now, RigidBodyState(st.R, st.p, st.omega, st.v), Reference(H, a[12:18], a[18:24])))

    ctrl, step = s.controller, s.step

    def ours(x, r, R):
        return step.allocate(x, ctrl.evaluate_flat(x, r)[0])

    def numpy_control_allocation(now, st, ref):
        W = control_reference.evaluate(gains, af.mass, af.inertia, g, st, ref)[0]
        thrusts = Minv @ W
        return thrusts, bool(np.all(thrusts >= lo) and np.all(thrusts <= hi)), st.R.T @ weight

    keep = [k for k, c in enumerate(flat) if ours(*c).exact]  # normal flight: nothing saturated
    flat, numpy_cases, cases = [flat[k] for k in keep], [numpy_cases[k] for k in keep], [cases[k] for k in keep]
    base_ca = time_calls(numpy_control_allocation, numpy_cases, repeats=max(1, reps // 4))
    out = {"controller+allocation": summary_us(time_calls(ours, flat, repeats=reps), base_ca)}
    out["controller+allocation"]["note"] = f"evaluate_flat + allocate (exact) on the 1.5 kg hexarotor, {len(flat)} states"
    out["controller+allocation"]["target"] = 3.0  # issue 17
    spare = OffboardService(dep, log_dir=None, out=lambda line: None)
    out.update(compiled.rows(ours, spare, flat, reps, 150 if quick else 500))

    track_args = [(now, st) for now, st in cases]
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    tmax, tneg = hi, -lo

    def numpy_tick(now, st, ref):
        W = control_reference.evaluate(gains, af.mass, af.inertia, g, st, ref)[0]
        t = np.clip(Minv @ W, lo, hi)
        u = np.sign(t) * np.sqrt(np.where(t >= 0, t / tmax, -t / tneg))
        controls = np.zeros(8)
        controls[: u.size] = u
        return mavlink2.MAVLink_set_actuator_control_target_message(int(now * 1e6), 0, 1, 1, controls.tolist()).pack(mav)

    base_tick = time_calls(numpy_tick, numpy_cases, repeats=max(1, reps // 4))
    out["service_track_tick"] = summary_us(time_calls(s._track, track_args, repeats=reps), base_tick)
    out["service_track_tick"]["note"] = "OffboardService._track warm, no socket: reference, controller, allocation, motor map, pack, log row"
    out["service_track_tick"]["target"] = 15.0  # issue 17
    out["service_track_tick_after_sleep"] = _after_sleep(s._track, track_args, 150 if quick else 500)
    out.update(_live_and_api(dep, s, reps))
    return out


def _after_sleep(fn, args_list, n: int, period: float = 0.004) -> dict:
    """fn(*args) timed right after a sleep of one 250 Hz period, as every tick of the service
    runs; the baseline is the same calls back to back (warm). The ratio is what a wake-up does
    to this machine's caches and predictors: on this VM the first ~0.1 ms after one runs at a
    third of warm speed, which is why a tick in flight costs several times its warm figure."""
    (cold,) = time_after_sleep([fn], args_list, n, period)
    warm = time_calls(fn, args_list[: min(n, len(args_list))], repeats=max(1, n // len(args_list)))
    out = summary_us(cold, warm)
    out["note"] = f"OffboardService._track right after a {period * 1e3:g} ms sleep ({n} ticks); baseline the same calls warm, back to back"
    return out


def _live_and_api(dep, s, reps) -> dict:
    """What live setpoints and the API's follow() add to a tick (no baseline: nothing did it before)."""
    import math
    from dataclasses import replace

    from hexa_offboard.api import Attitude, PositionNed, _PoseFunction
    from hexa_offboard.setpoints import LiveSetpoints, bounds_from_airframe

    sp = replace(dep.setpoints, enabled=True)
    b = bounds_from_airframe(dep.airframe, float(s.gravity[2]), sp.max_speed_m_s, math.radians(sp.max_rate_deg_s), sp.reference_share, sp.torque_share)
    live = LiveSetpoints(sp, b, 1, 191)
    live.start_flight(np.zeros(3))
    live.engage(0.0, s.mission.reference_flat(4.0))
    from hexa_offboard.se3 import rot_to_quat

    rng = np.random.default_rng(3)
    args = []
    for k in range(200):
        q = exp_so3(rng.normal(scale=0.2, size=3))
        args.append((k * 0.004, k, tuple(rng.uniform(-1, 1, size=2).tolist()) + (-1.2,), tuple(rot_to_quat(q).tolist())))

    def live_tick(now, ms, xyz, q):  # one setpoint pair in, one reference step out
        live.gate.position(now, "b", ms, 1, 191, 1, 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048, xyz, (0.0, 0.0, 0.0), 0.0)
        live.gate.attitude(now, "b", ms, 1, 191, 7, q)
        live.step(now, 0.004)

    fig = _PoseFunction(lambda t: (PositionNed(0.6 * math.sin(t), 0.3 * math.sin(2 * t), -1.2), Attitude(roll_deg=8 * math.sin(t), yaw_deg=30 * math.sin(t))), np.zeros(3))
    return {
        "live_setpoint_tick": {**summary_us(time_calls(live_tick, args, repeats=reps)), "note": "SetpointGate position + attitude, then LiveSetpoints.step (the Smoother)"},
        "api_follow_sample": {**summary_us(time_calls(fig.sample_flat, [(0.01 * k,) for k in range(200)], repeats=reps)),
                              "note": "a callable trajectory's flat reference (5 poses, central differences): what follow() adds to a tick"},  # fmt: skip
    }


def main() -> None:
    bench_main("bench.bench_tick", run, __doc__)


if __name__ == "__main__":
    main()
