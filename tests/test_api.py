"""The Python API (hexa_offboard/api.py) and live setpoints (hexa_offboard/setpoints.py).

The flights run the service in this process on a PacedClock against the lockstep simulator over
real UDP on 127.0.0.1 (tests/sitl_helpers.py); the examples run as child processes.
"""

import asyncio
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from hexa_offboard.api import Attitude, PositionNed, Vehicle
from hexa_offboard.config import load_deployment
from hexa_offboard.se3 import exp_so3, log_so3
from hexa_offboard.setpoints import REFUSALS, Bounds, SetpointGate, SetpointsConfig, Smoother, bounds_from_airframe
from hexa_offboard.step import ControlStep
from hexa_offboard.outputs import make_output
from sim import SimulatorThread
from sim.client import loopback_config
from sitl_helpers import ROOT, STEP, PacedClock, deployment_dict, fly, write_deployment

SITL = os.path.join(ROOT, "config", "sitl.yaml")


@pytest.fixture
def lockstep_sim():
    with SimulatorThread(loopback_config(None, lockstep_step=STEP, autopilot="px4-1.13")) as handle:
        yield handle


# ------------------------------------------------------------------------ pure: gate, bounds, smoother


def _gate(**cfg):
    g = SetpointGate(SetpointsConfig(enabled=True, **cfg), 1, 191)
    g.home = np.zeros(3)
    return g


def test_the_gate_refuses_bad_setpoints_by_reason_and_changes_nothing():
    g = _gate()
    POS = 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048  # position used; velocity, acceleration, yaw, yaw rate ignored
    pos = lambda xyz, ms, frame=1, mask=POS, v=(0, 0, 0), ts=1, tc=191: g.position(0.0, "a", ms, ts, tc, frame, mask, xyz, v, 0.0)  # noqa: E731
    assert pos((0.5, 0.0, -1.0), 1) is None
    assert pos((math.nan, 0.0, -1.0), 2) == "nonfinite"
    assert pos((0.0, math.inf, -1.0), 3) == "nonfinite"
    assert pos((5.5, 0.0, -1.0), 4) == "outside_geofence"  # the default fence: +-5 m north
    assert pos((0.0, 0.0, -0.1), 5) == "outside_geofence"  # below 0.3 m above the take-off point
    assert pos((0.0, 0.0, -1.0), 6, frame=8) == "bad_frame"  # BODY_NED is not taken
    assert pos((0.0, 0.0, -1.0), 7, mask=7) == "unsupported_mask"  # position ignored
    assert pos((0.0, 0.0, -1.0), 8, mask=0, v=(2.0, 0.0, 0.0)) == "too_fast"
    assert pos((0.0, 0.0, -1.0), 9, ts=7) == "not_for_us"
    assert pos((0.0, 0.0, -1.0), 1) == "out_of_order"  # older than the accepted one
    att = lambda q, ms: g.attitude(0.0, "a", ms, 1, 191, 7, q)  # noqa: E731
    tilt = math.radians(40.0)  # beyond max_tilt_deg 30
    assert att((math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0), 1) == "too_tilted"
    assert att((0.5, 0.0, 0.0, 0.0), 2) == "bad_quaternion"
    assert att((math.nan, 0.0, 0.0, 1.0), 3) == "nonfinite"
    yaw = math.radians(90.0)
    assert att((math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)), 4) is None
    assert g.accepted == 2
    assert g.refused == {**{r: 0 for r in REFUSALS}, "nonfinite": 3, "outside_geofence": 2, "bad_frame": 1, "unsupported_mask": 1, "too_fast": 1,
                         "not_for_us": 1, "out_of_order": 1, "too_tilted": 1, "bad_quaternion": 1}  # fmt: skip
    assert np.allclose(g.target.position_ned_m, [0.5, 0.0, -1.0])  # the refused ones changed nothing
    assert np.allclose(g.target.attitude @ [1, 0, 0], [0, 1, 0])
    g.home = None
    assert pos((0.5, 0.0, -1.0), 50) == "not_flying"


def test_the_bounds_keep_the_reference_wrench_inside_what_the_rotors_give():
    """At the derived a_max and alpha_max (and omega_max), in any direction and at any allowed
    tilt, the allocator meets the feed-forward wrench exactly with (1 - share) left over: the
    same wrench scaled by 1 / reference_share is still exactly allocatable."""
    dep = load_deployment(SITL)
    af = dep.airframe
    sp = SetpointsConfig(enabled=True)
    b = bounds_from_airframe(af, 9.81, sp.max_speed_m_s, math.radians(sp.max_rate_deg_s), sp.reference_share, sp.torque_share)
    assert b.accel_m_s2 > 0.3 and b.angular_accel_rad_s2 > 2.0  # usable, for this airframe
    step = ControlStep(af, dep.control.gains, np.array([0.0, 0.0, 9.81]), make_output("motors", af, dep.control.attitude_thrust))
    J = np.asarray(af.inertia, dtype=float)
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(300):
        tilt = math.radians(sp.max_tilt_deg) * rng.uniform()
        axis = rng.normal(size=3)
        R = exp_so3(np.array([axis[0], axis[1], 0.0]) / np.linalg.norm(axis[:2]) * tilt) @ exp_so3(np.array([0, 0, rng.uniform(-3, 3)]))
        a = rng.normal(size=3)
        a *= b.accel_m_s2 / np.linalg.norm(a)
        al = rng.normal(size=3)
        al *= b.angular_accel_rad_s2 / np.linalg.norm(al)
        w = rng.normal(size=3)
        w *= b.rate_rad_s / np.linalg.norm(w)
        f = af.mass * R.T @ (a - np.array([0.0, 0.0, 9.81]))
        tau = J @ al + np.cross(w, J @ w)
        x = (*R.ravel().tolist(), 0, 0, 0, 0, 0, 0, 0, 0, 0)
        # the reference's wrench, and the whole budget: its acceleration and torque scaled by
        # 1 / reference_share (f = m R^T (scale a - g)), which the derivation also guarantees
        for scale in (1.0, 1.0 / sp.reference_share):
            res = step.allocate(x, (*(tau * scale).tolist(), *(af.mass * R.T @ (scale * a - np.array([0.0, 0.0, 9.81]))).tolist()))
            assert res.exact, (scale, a, al)
        worst = max(worst, np.linalg.norm(f))
    assert worst > af.mass * 9.81  # the samples did push the force beyond the weight


def test_docs_api_reference_is_the_generated_one():
    from hexa_offboard.api import DOC_BEGIN, DOC_END, DOC_PATH, api_reference

    text = open(DOC_PATH).read()
    committed = text.split(DOC_BEGIN, 1)[1].split(DOC_END, 1)[0]
    assert committed == "\n" + api_reference(), "docs/api.md is out of date: python -m hexa_offboard.api --write"


def test_the_smoother_stays_within_its_bounds_and_reaches_the_target():
    b = Bounds(1.0, 1.2, math.radians(60), 10.0, "")
    r0 = (*np.eye(3).ravel(), 0.0, 0.0, -1.0, *([0.0] * 12))
    sm = Smoother(b, r0)
    dt = 0.004
    rng = np.random.default_rng(2)
    prev_v = np.zeros(3)
    for k in range(3000):
        if k % 500 == 0:  # a new target far away, with a new attitude: jumps the reference must not copy
            sm.p_target = tuple(rng.uniform(-3, 3, size=3))
            sm.R_target = exp_so3(rng.normal(size=3) * 0.8)
        sm.step(dt)
        assert np.linalg.norm(sm.v) <= b.speed_m_s + 1e-9 and np.linalg.norm(sm.a) <= b.accel_m_s2 + 1e-9
        assert np.linalg.norm(sm.w) <= b.rate_rad_s + 1e-9 and np.linalg.norm(sm.alpha) <= b.angular_accel_rad_s2 + 1e-9
        assert np.linalg.norm(np.subtract(sm.v, prev_v)) <= b.accel_m_s2 * dt + 1e-9  # no velocity jump
        prev_v = np.array(sm.v)
    sm.p_target, sm.R_target = (0.3, 0.2, -1.0), exp_so3(np.array([0.0, 0.0, 1.0]))
    for _ in range(4000):
        sm.step(dt)
    assert sm.at_rest
    assert np.linalg.norm(np.subtract(sm.p, sm.p_target)) < 1e-3 and np.linalg.norm(log_so3(sm.R.T @ sm.R_target)) < 1e-3
    # the flat reference is consistent with the state: R, p, body twist
    f = np.array(sm.flat)
    assert np.allclose(f[:9].reshape(3, 3), sm.R) and np.allclose(f[9:12], sm.p) and np.allclose(f[15:18], sm.R.T @ np.array(sm.v))


def test_live_setpoints_abandon_the_rest_of_the_plan_and_land_from_rest():
    from hexa_offboard.mission import GoTo, Mission

    dep = load_deployment(SITL)
    m = Mission(dep.mission)  # the YAML's: take-off, the paper's trajectory, land
    m.start(0.0, np.eye(4))
    assert m.flight_end < math.inf
    b = Bounds(1.0, 1.2, 1.0, 10.0, "")
    sm = Smoother(b, m.reference_flat(5.0))
    m.engage_live(5.0, sm)
    assert m.phase(5.0) == "live" and m.phase(1e4) == "live"  # nothing planned after now is flown
    assert not m.flight_complete(1e4)  # nor its landing: the stream's timeout lands
    with pytest.raises(ValueError, match="live setpoints"):
        m.queue(GoTo((0.0, 0.0, -1.0), None, 2.0), 6.0)
    sm.p_target = (0.5, 0.0, -1.5)
    for k in range(50):
        sm.step(0.004)
    m.begin_landing(5.2)  # a signal while the reference moves: it comes to rest first
    assert m.live_landing_due() and m.landing is None and m.phase(5.2) == "stopping"
    sm.p_target = sm.stopping_point()
    for k in range(5000):
        sm.step(0.004)
    assert sm.at_rest
    m.land_from_live(30.0)
    assert m.landing is not None and np.allclose(m.reference_flat(30.0)[9:12], sm.p, atol=1e-9)


def test_a_callable_trajectory_gets_its_twist_and_its_derivative_right():
    """Against the closed form: yaw = 0.5 sin t about NED z, position (sin t, 0, -1)."""
    from hexa_offboard.api import _PoseFunction

    traj = _PoseFunction(lambda t: (PositionNed(math.sin(t), 0.0, -1.0), Attitude(yaw_deg=math.degrees(0.5 * math.sin(t)))), np.array([1.0, 2.0, 0.0]))
    for t in (0.0, 0.7, 2.0):
        f = np.array(traj.sample_flat(t))
        yaw = 0.5 * math.sin(t)
        R = f[:9].reshape(3, 3)
        assert np.allclose(f[9:12], [1.0 + math.sin(t), 2.0, -1.0])
        assert np.allclose(R @ [1, 0, 0], [math.cos(yaw), math.sin(yaw), 0.0])
        assert np.allclose(f[12:15], [0.0, 0.0, 0.5 * math.cos(t)], atol=1e-6)  # body rate
        assert np.allclose(R @ f[15:18], [math.cos(t), 0.0, 0.0], atol=1e-6)  # R v_body = d(xi)/dt
        assert np.allclose(f[18:21], [0.0, 0.0, -0.5 * math.sin(t)], atol=1e-4)
        w, v = f[12:15], f[15:18]
        assert np.allclose(R @ (f[21:24] + np.cross(w, v)), [-math.sin(t), 0.0, 0.0], atol=1e-4)  # d2(xi)/dt2


# ------------------------------------------------------------------------ the API in flight


def test_goto_returns_within_tolerance_then_follow_and_land(tmp_path, lockstep_sim):
    port = lockstep_sim.addresses["companion"][1]
    path = write_deployment(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}"))
    clock = PacedClock(STEP)
    seen = {}

    async def main():
        async with await Vehicle.connect(path, log_dir=str(tmp_path / "logs"), clock=clock) as v:
            await v.takeoff(height_m=1.0)
            target = PositionNed(0.5, 0.3, -1.2)
            await v.goto(target, Attitude(roll_deg=10.0, yaw_deg=30.0), tolerance_m=0.05, tolerance_deg=3.0)
            st = v.service.decoder.latest  # the state the API judged, measured independently here
            home = v.service.mission.home[:3, 3]
            seen["pos_err"] = float(np.linalg.norm(st.p - home - target.as_tuple()))
            Rt = Attitude(roll_deg=10.0, yaw_deg=30.0).matrix()
            seen["att_err"] = math.degrees(np.linalg.norm(log_so3(Rt.T @ st.R)))
            seen["t_goto"] = v.service.clock.now()
            async for state in v.telemetry():
                seen["state"] = state
                break
            fig = lambda t: (PositionNed(0.5 * math.cos(t), 0.5 * math.sin(t), -1.2), Attitude(yaw_deg=20.0 * math.sin(t)))  # noqa: E731
            await v.follow(fig, duration_s=6.0)
            await v.land()
        seen["code"] = await v.wait_closed()
        seen["summary"] = v.summary

    asyncio.run(asyncio.wait_for(main(), 300))
    s = seen["summary"]
    assert seen["code"] == 0 and s["final_mode"] == "DONE" and s["verdict"]["ok"], s["reason"]
    # goto came back only once within 5 cm and 3 deg of the target, measured here again
    assert seen["pos_err"] <= 0.05 and seen["att_err"] <= 3.0
    st = seen["state"]
    assert st.mode == "ACTIVE" and st.phase == "hold" and st.home_ned_m is not None
    assert [t["to"] for t in s["transitions"]] == ["READY", "OFFBOARD", "ARMING", "ACTIVE", "LANDING", "DONE"]
    # the whole flight was tracked: every reference here is fed forward at well under 1 m/s^2,
    # so 10 cm would take a 1.35 N unmodelled force against kp2 = 13.5 N/m (measured: ~1 cm)
    assert s["verdict"]["max_position_error_m"] < 0.1 and s["saturated_fraction"] == 0.0


def test_a_pilot_takeover_during_a_goto_raises_and_nothing_more_is_sent(tmp_path):
    from pymavlink.dialects.v20 import common as mavlink2

    from hexa_offboard.api import PilotTakeover
    from sim.client import MavClient
    from sitl_helpers import PX4_AUTO, PX4_AUTO_LOITER

    with SimulatorThread(loopback_config(None, lockstep_step=STEP, autopilot="px4-1.14")) as sim:
        port = sim.addresses["companion"][1]
        path = write_deployment(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}", control={"output": "attitude_thrust"}))
        gcs = MavClient()
        gcs.connect(sim.addresses["gcs"])
        seen = {}

        async def main():
            clock = PacedClock(STEP)
            async with await Vehicle.connect(path, log_dir=str(tmp_path / "logs"), clock=clock) as v:
                await v.takeoff(height_m=1.0)
                motion = v.goto(PositionNed(1.0, 0.0, -1.0), transit_s=6.0)
                await clock.until(clock.now() + 2.0)  # half-way: the pilot presses "Hold"
                gcs.command_long(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_AUTO, PX4_AUTO_LOITER)
                try:
                    await motion
                except PilotTakeover as exc:
                    seen["exc"] = exc
                seen["sent_at_raise"] = v.service.commands_sent
            seen["summary"] = v.summary
            seen["sent_at_end"] = v.service.commands_sent

        asyncio.run(asyncio.wait_for(main(), 300))
        gcs.close()
        assert sim.snapshot().mode == "AUTO.LOITER"
    assert "exc" in seen and seen["exc"].mode == "PILOT_TAKEOVER" and "AUTO.LOITER" in str(seen["exc"])
    s = seen["summary"]
    assert s["final_mode"] == "PILOT_TAKEOVER" and s["ended_by"] == "pilot" and s["exit_code"] == 0
    assert seen["sent_at_end"] == seen["sent_at_raise"]  # leaving the block asked nothing of a pilot who took over


def test_telemetry_lost_during_a_goto_raises_link_lost(tmp_path, lockstep_sim):
    from hexa_offboard.api import LinkLost
    from sitl_helpers import DropoutProxy

    proxy = DropoutProxy(lockstep_sim.addresses["companion"])
    seen = {}

    async def main():
        port = await proxy.start()
        path = write_deployment(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}", failsafe={"telemetry_timeout_s": 0.5, "on_telemetry_loss": "stop"}))
        clock = PacedClock(STEP)
        async with await Vehicle.connect(path, log_dir=str(tmp_path / "logs"), clock=clock) as v:
            await v.takeoff(height_m=1.0)
            motion = v.goto(PositionNed(1.0, 0.0, -1.0), transit_s=6.0)
            seen["cut"] = await clock.until(clock.now() + 1.0)
            proxy.blocked = True  # the flight controller's telemetry stops reaching us, for good
            try:
                await motion
            except LinkLost as exc:
                seen["exc"], seen["at"] = exc, clock.now()
        seen["summary"] = v.summary

    asyncio.run(asyncio.wait_for(main(), 300))
    assert "exc" in seen and seen["exc"].mode == "STALE_TELEMETRY" and "no telemetry" in str(seen["exc"])
    s = seen["summary"]
    assert s["final_mode"] == "STALE_TELEMETRY" and s["exit_code"] == 1
    # raised at the failsafe's own time: telemetry_timeout_s after the cut, to a few ticks
    assert 0.5 <= seen["at"] - seen["cut"] <= 0.5 + 3 * STEP


# ------------------------------------------------------------------------ live setpoints from another process


class StreamerPaced(PacedClock):
    """Lockstep pacing on the streamer's answers: after a tick that sent it a state, wait (by
    datagrams, with a generous wall-clock cap) for its one answer per state, until it exits."""

    def __init__(self, step, service_ref):
        super().__init__(step)
        self.ref, self.proc = service_ref, None

    async def wait_until(self, deadline):
        await super().wait_until(deadline)
        ep = getattr(self.ref.get("service"), "setpoint_endpoint", None)
        if ep is None or self.proc is None or not ep.clients:
            return
        for _ in range(5000):  # <= 5 s of wall time; normally a few hundred microseconds
            if self.proc.poll() is not None or ep.datagrams >= ep.states_sent + 1:  # +1: its first heartbeat
                return
            await asyncio.sleep(0.001)


def test_streamed_setpoints_are_validated_then_the_vehicle_holds_and_lands(tmp_path, lockstep_sim):
    port = lockstep_sim.addresses["companion"][1]
    import socket

    s0 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s0.bind(("127.0.0.1", 0))
    sp_port = s0.getsockname()[1]
    s0.close()
    data = deployment_dict(f"udpout:127.0.0.1:{port}")
    data["mission"]["trajectory"] = {"type": "hover", "duration_s": 60.0}  # the stream takes over long before
    data["setpoints"] = {"enabled": True, "listen": f"127.0.0.1:{sp_port}", "timeout_s": 0.5, "land_after_s": 2.0}
    ref = {}
    clock = StreamerPaced(STEP, ref)
    count = 200  # at 50 Hz of the service's states: 4 s of stream

    async def scenario(service):
        ref["service"] = service
        clock.proc = subprocess.Popen([sys.executable, os.path.join(ROOT, "examples", "stream_setpoints.py"), "--endpoint", f"127.0.0.1:{sp_port}",
                                       "--count", str(count), "--bad"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip

    try:
        service, code, _ = fly(tmp_path, data, scenario, clock=clock)
        out, err = clock.proc.communicate(timeout=60)
    finally:
        if clock.proc is not None and clock.proc.poll() is None:  # never leave the streamer behind
            clock.proc.kill()
            clock.proc.wait()
    assert clock.proc.returncode == 0, err.decode()
    s = service.summary_data
    sp = s["setpoints"]
    assert code == 0 and s["final_mode"] == "DONE", s["reason"]
    # the NaN and the out-of-fence position were refused and counted, nothing else was
    assert sp["refused"]["nonfinite"] == 1 and sp["refused"]["outside_geofence"] == 1
    assert sum(v for k, v in sp["refused"].items() if k not in ("nonfinite", "outside_geofence")) == 0
    assert sp["accepted"] == 2 * count - 2 and sp["timeouts"] == 1
    landing = [t for t in s["transitions"] if t["to"] == "LANDING"]
    assert landing and landing[0]["reason"].startswith("setpoint stream lost")
    # hold: timeout_s after the last setpoint, land land_after_s later (to a tick: the service's clock)
    last = service.live.gate.target.last_accepted - service.t0
    assert abs(landing[0]["t_s"] - (last + 0.5 + 2.0)) <= 2 * STEP
    # During the hold the vehicle stayed where the reference braked to rest, and the live
    # reference was tracked. Bounds by physics, not by today's gains: the reference's
    # acceleration is fed forward and bounded (1.17 m/s^2), so the error is what the feedback
    # leaves of unmodelled force; 3 cm at rest or 10 cm while moving would take a steady
    # 0.4 N / 1.35 N (3 % / 9 % of the weight) against kp2 = 13.5 N/m, and the simulator adds
    # none beyond motor lag (measured: 0.3 mm and 5.5 mm). Stiffer gains only shrink both.
    from sitl_helpers import flight_log_of

    log = flight_log_of(service)
    t = log["t_s"]
    hold = (t > last + 0.5 + 1.0) & (t < landing[0]["t_s"])
    p = np.column_stack([log["p_n_m"], log["p_e_m"], log["p_d_m"]])[hold]
    assert hold.sum() > 100 and float(np.max(np.linalg.norm(p - p.mean(axis=0), axis=1))) < 0.03
    live = log["phase"] == 11  # flightlog PHASES: live
    assert live.sum() > 0.9 * 4.0 / STEP and float(np.nanmax(log["pos_err_m"][live])) < 0.1


def test_the_api_figure_example_flies_in_sitl(tmp_path, lockstep_sim):
    port = lockstep_sim.addresses["companion"][1]
    path = write_deployment(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}"))
    r = subprocess.run([sys.executable, os.path.join(ROOT, "examples", "api_figure.py"), "--config", path, "--lockstep", "--duration", "10",
                        "--log-dir", str(tmp_path / "logs")], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["final_mode"] == "DONE" and res["verdict"]["ok"], res
