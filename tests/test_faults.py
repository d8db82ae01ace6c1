"""The fault campaign of issue 7: the service against the loopback simulator over real UDP on
127.0.0.1 while things go wrong, each case checking the documented behaviour (docs/safety.md),
that the flight log is complete to its last tick, and that no command was computed from a state
older than telemetry.max_state_age_s.

Lockstep time (tests/sitl_helpers.py) with fixed seeds makes every flight repeatable (to about a
millimetre: docs/safety.md, "How the fault tests run"); every time below is simulated time.
"""

import asyncio
import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from hexa_offboard.flightlog import flight_metrics, read_flight_log
from hexa_offboard.mavlink.receiver import new_mavlink
from hexa_offboard.offboard import LockstepClock
from hexa_offboard.service import MachineConfig, Mode, ServiceMachine
from sim import SimulatorThread
from sim.client import MavClient, loopback_config
from sitl_helpers import (
    ROOT,
    STEP,
    DropoutProxy,
    deployment_dict,
    flight_log_of,
    fly,
    make_service,
    never_stale,
    new_parser,
    ours,
    read_tlog,
    write_deployment,
    PacedClock,
    active,
)

pytestmark = pytest.mark.slow

# ---------------------------------------------------------------------------- the lockstep clock


def _stamps_in_step(k, slow_hz):
    """What the simulator stamps while it handles a datagram in step k (physics at 1 kHz, stamps in
    whole ms): a stream at the step rate at the step's start, and a slower stream (PX4's default
    30 Hz position, or any rate the FC keeps) at the first physics tick after each of its periods."""
    out = [k * STEP]
    first_ms = round(k * STEP * 1000)
    for ms in range(first_ms, first_ms + round(STEP * 1000)):
        if math.floor(ms * slow_hz / 1000 - 1e-9) != math.floor((ms - 1) * slow_hz / 1000 - 1e-9):
            out.append(ms / 1000)
    return out


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(st.integers(0, 5000), st.sampled_from([30.0, 40.0, 50.0, 70.0]), st.lists(st.booleans(), min_size=20, max_size=200))
def test_lockstep_clock_recognises_a_reply_wherever_it_falls_in_the_step(k0, slow_hz, fast_lost):
    """Lost telemetry must not make the clock wait out its timeout on every later tick: a reply
    stamped at the start of its step counts as much as one stamped 3 ms into it."""
    clock = LockstepClock(STEP, step_markers=False)  # the telemetry-stamp rule a simulator without markers gets
    for n, lost in enumerate(fast_lost, start=1):
        clock.on_send()  # our n-th datagram: the simulator handles it in step k0 + n - 1
        assert not clock._caught_up()
        stamps = _stamps_in_step(k0 + n - 1, slow_hz)
        for s in stamps[1:] if lost else stamps:
            clock.observe(s)
            assert clock._caught_up()


def _marker_offset(clock):
    """The simulator's step end of our datagram 0 by the clock's anchor: 0 when it maps right."""
    t_a, n_a = clock._marker_anchor
    return round(t_a / STEP) - n_a


def test_lockstep_clock_maps_markers_right_however_late_the_first_one_is_read():
    """If the first marker were taken for our latest datagram and came only after the next send
    (the first reply's telemetry ended that wait a loop turn ahead of its marker), the clock
    would count every later marker one datagram early and tick on the previous step's state.
    The first marker answers our first datagram (the simulator answers each, in order); a marker
    beyond our latest datagram's step (the simulator stepped for someone else) re-anchors."""
    clock = LockstepClock(STEP)
    clock.on_send()
    clock.on_send()  # the second datagram leaves before the first one's marker is read
    clock.on_step_marker(1 * STEP)  # answers datagram 1
    assert _marker_offset(clock) == 0 and not clock._caught_up()
    clock.on_step_marker(2 * STEP)  # answers datagram 2
    assert _marker_offset(clock) == 0 and clock._caught_up()
    for n in range(3, 8):
        clock.on_send()
        assert not clock._caught_up(), n  # the previous datagram's marker is not this one's
        clock.on_step_marker(n * STEP)
        assert clock._caught_up(), n
    clock.on_send()
    clock.on_step_marker(6 * STEP)  # a late duplicate of an earlier step moves nothing
    assert _marker_offset(clock) == 0 and not clock._caught_up()
    clock.on_step_marker(10 * STEP)  # someone else's datagrams stepped the simulator: re-anchored
    assert _marker_offset(clock) == 10 - 8 and clock._caught_up()
    clock.on_send()
    assert not clock._caught_up()


def test_lockstep_clock_rides_out_a_cut_in_the_step_markers_and_is_exact_again_after():
    """Markers that stop mid-flight (a cut, or the simulator gone): the first wait gives up after
    MARKER_TIMEOUT_S, every later one after REPLY_TIMEOUT_S only, and time goes on a step a tick;
    the first marker back answers our latest datagram and the waits are exact again. (The SITL
    dropout flights pass the markers through their cut, so this path is tested here.) Markers come
    by loop turns, not time; a wait that used the long timeout where the short one is due fails
    on the outer 5 s limit."""

    async def main():
        clock = LockstepClock(STEP)
        clock.REPLY_TIMEOUT_S = 0.0
        loop = asyncio.get_running_loop()

        async def tick(marker):  # one datagram out; its marker: None, "now" or "later" (loop turns on)
            clock.on_send()
            n = clock._n
            if marker == "now":
                clock.on_step_marker(n * STEP)
            elif marker == "later":
                loop.call_soon(loop.call_soon, clock.on_step_marker, n * STEP)
            await asyncio.wait_for(clock.wait_until(clock.now()), 5.0)
            return clock._caught_up()

        clock.MARKER_TIMEOUT_S = 30.0  # a marker that comes is waited for
        assert all([await tick("later") for _ in range(3)]) and clock.now() == pytest.approx(3 * STEP)
        clock.MARKER_TIMEOUT_S = 0.0  # the cut: the first wait gives up at once
        assert not await tick(None) and clock._marker_silent
        clock.MARKER_TIMEOUT_S = 30.0  # from here a long wait would hit the outer limit
        assert not any([await tick(None) for _ in range(4)]) and clock._marker_silent
        assert clock.now() == pytest.approx(8 * STEP)  # time went on, one step a tick
        assert await tick("now") and not clock._marker_silent  # datagram 9's marker: back in step
        assert all([await tick("later") for _ in range(3)]) and _marker_offset(clock) == 0

    asyncio.run(main())


def test_lockstep_clock_waits_for_the_first_marker_behind_the_first_telemetry():
    """The first reply's telemetry alone does not end the first wait while the simulator sends
    step markers: the marker that follows it anchors on the datagram it answers. Without markers
    the clock waits once, then goes by the telemetry stamps alone."""

    async def first_tick(send_marker):
        clock = LockstepClock(STEP)
        clock.MARKER_TIMEOUT_S = 30.0 if send_marker else 0.01  # the marker comes by loop turns, not time
        clock.on_send()
        loop = asyncio.get_running_loop()
        loop.call_soon(clock.observe, 0.0)  # the reply's telemetry, stamped in step 0

        def later(turns):  # its marker 20 loop turns behind it
            loop.call_soon(later, turns - 1) if turns else clock.on_step_marker(STEP)

        if send_marker:
            loop.call_soon(later, 20)
        await clock.wait_until(STEP)
        return clock, clock._marker_anchor  # as the first tick finds it

    with_markers, anchor = asyncio.run(first_tick(True))
    assert anchor == (STEP, 1) and not with_markers._markers_absent
    without, anchor = asyncio.run(first_tick(False))
    assert anchor is None and without._markers_absent
    without.on_send()
    without.observe(STEP)  # step 1's stamp: the stamps' rule, no further marker wait
    assert without._caught_up()


# ---------------------------------------------------------------------------- shared pieces

HOVER = {
    "takeoff": {"height_m": 1.0, "duration_s": 1.5},
    "trajectory": {"type": "hover", "duration_s": 3.0},
    "land": {"stop_s": 0.5, "level_s": 0.5, "speed_m_s": 1.0, "settle_s": 0.5},
}
PAPER = {
    "takeoff": {"height_m": 0.8, "duration_s": 1.0},
    "trajectory": {"type": "paper", "duration_s": 4.0, "ramp_s": 1.0, "radius_m": 0.5, "omega_rad_s": 0.8},
    "land": {"stop_s": 0.5, "level_s": 0.5, "speed_m_s": 1.0, "settle_s": 0.5},
}
MAX_AGE_S = 0.05  # telemetry.max_state_age_s (the default) in every deployment here


# The rates the service asks for from the start, and heartbeats at 4 Hz instead of PX4's 1 Hz:
# the handshake waits for heartbeats, so this takes seconds off every flight, nothing else.
FAST_STREAMS = {"HEARTBEAT": 4.0, "ATTITUDE_QUATERNION": 250.0, "LOCAL_POSITION_NED": 250.0}


# Where the flight controller's own failsafe must land the vehicle, the flight runs on the px4-1.14
# profile with attitude + 3-D thrust (PX4 v1.13's #139 path has no safe fallback: a pass-through
# mixer turns its failsafe's roll/pitch/yaw/thrust into motor commands, tests/test_px4_sitl.py);
# COM_OBL_RC_ACT 4 (Land), as fc-setup writes it. The other cases fly #139 on px4-1.13.
PX4_1_14 = {"autopilot": "px4-1.14", "params": {"COM_OBL_RC_ACT": 4}}
ATTITUDE_THRUST = {"output": "attitude_thrust"}


@contextlib.contextmanager
def simulator(**simulator_keys):
    simulator_keys.setdefault("streams", FAST_STREAMS)
    simulator_keys.setdefault("autopilot", "px4-1.13")
    with SimulatorThread(loopback_config(None, lockstep_step=STEP, **simulator_keys)) as sim:
        yield sim


def checked_log(service, code):
    """What every case checks: summary and logs written and consistent, one flight-log row per
    tick up to the last one, no command from a state older than max_state_age_s."""
    with open(os.path.join(service.run_dir, "summary.json")) as fh:
        summary = json.load(fh)
    assert summary["final_mode"] == service.machine.mode.name and summary["exit_code"] == code
    log = flight_log_of(service)
    assert len(log["t_s"]) == service.ticks == summary["ticks"]
    assert log["mode"][-1] == int(service.machine.mode)  # the last row is the last tick
    assert service.dep.telemetry.max_state_age_s == MAX_AGE_S and never_stale(log, MAX_AGE_S)
    assert read_tlog(os.path.join(service.run_dir, "flight.tlog"))
    return log


def after_fc_time(log, t):
    """Rows whose state the flight controller stamped at or after simulated time t."""
    return np.nan_to_num(log["fc_time_s"], nan=-1.0) >= t


SETPOINT_MESSAGES = ("SET_ACTUATOR_CONTROL_TARGET", "SET_ATTITUDE_TARGET")


def _actuator_datagram(data):
    msgs = new_parser().parse_buffer(data) or []
    return any(m.get_type() in SETPOINT_MESSAGES for m in msgs)


def tick_simulator(sim, seconds):
    """Move a lockstep simulator on by `seconds`: one step per datagram from a client that sends
    no setpoints (TIMESYNC requests, without waiting for answers a lossy link may drop)."""
    client = MavClient()
    client.connect(sim.addresses["companion"])
    steps = round(seconds / STEP)
    deadline = time.monotonic() + 60.0
    while steps > 0:
        batch = min(50, steps)
        target = sim.snapshot().time + (batch - 0.5) * STEP
        for _ in range(batch):
            client.send(client.timesync_request())
        while sim.snapshot().time < target:
            client.poll(0.001)  # keep our socket drained
            assert time.monotonic() < deadline, "the simulator stopped answering"
        steps -= batch
    client.close()


def settled(sim):
    """The vehicle after the service is done: on the ground and disarmed, by the service's disarm
    request or, where that was lost, delayed or refused (still touching down), by the flight
    controller's own offboard-loss failsafe and landing detection (COM_OF_LOSS_T +
    COM_DISARM_LAND). Lockstep time stops with the service, so it is moved on here (8 s at most)."""
    for _ in range(16):
        truth = sim.snapshot()
        if truth.landed and not truth.armed:
            return truth
        tick_simulator(sim, 0.5)
    raise AssertionError(f"still {'armed' if truth.armed else 'disarmed'} in {truth.mode} at {truth.position}")


# ---------------------------------------------------------------------------- link faults


def test_20_percent_loss_each_way_keeps_flying_with_bounded_tracking(tmp_path):
    with simulator(faults={"seed": 7, "rx": {"loss": 0.2}, "tx": {"loss": 0.2}}) as sim:
        port = sim.addresses["companion"][1]
        service, code, _ = fly(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}", mission=PAPER))
        truth = settled(sim)
    assert code == 0 and service.machine.mode == Mode.DONE, service.machine.reason
    log = checked_log(service, code)
    c = truth.counters
    assert 0.15 < c["rx_lost"] / c["rx_datagrams"] < 0.25 and 0.15 < c["tx_lost"] / (c["tx_lost"] + c["tx_datagrams"]) < 0.25
    m = flight_metrics(log)
    assert m["tracked_ticks"] > 2.5 / STEP and m["saturated_fraction"] == 0.0
    # (attitude: ~2 deg RMS without loss too, the rotors' unmodelled damping: see test_sitl.py)
    assert m["position_rms_m"] < 0.05 and m["max_position_error_m"] < 0.10 and m["attitude_rms_deg"] < 3.0


def test_20_ms_latency_with_jitter_keeps_flying(tmp_path):
    faults = {"seed": 11, "rx": {"latency": 0.02, "jitter": 0.01}, "tx": {"latency": 0.02, "jitter": 0.01}}
    with simulator(faults=faults) as sim:
        port = sim.addresses["companion"][1]
        # 40-60 ms round trip on the paper's tumbling reference: the attitude error peaked at
        # 25.1 deg on main's ideal physics; on top of the A2807's 50 ms rotor lag it peaks at
        # 38.8 deg (lockstep with step markers repeats it exactly), so it is judged at 60
        data = deployment_dict(f"udpout:127.0.0.1:{port}", mission=PAPER, verdict={"max_attitude_error_deg": 60.0})
        service, code, _ = fly(tmp_path, data)
        settled(sim)
    assert code == 0 and service.machine.mode == Mode.DONE, (service.machine.reason, service.summary_data["verdict"])
    log = checked_log(service, code)
    m = flight_metrics(log)
    # 40-60 ms round trip: the error grows but stays bounded. On top
    # of the A2807's ~50 ms rotor lag (sim/physics) the attitude loop has little phase margin left:
    # 4-7 deg RMS from run to run here (2 deg with a 20 ms motor); a diverging loop gives 30+.
    assert m["tracked_ticks"] > 2.5 / STEP
    assert m["position_rms_m"] < 0.15 and m["max_position_error_m"] < 0.30 and m["attitude_rms_deg"] < 10.0


def test_telemetry_dropouts_ride_through_0_3_s_and_fail_safe_after_3_s(tmp_path):
    """on_telemetry_loss: descend. 0.3 s: commands pause after max_state_age_s, resume after.
    3 s: FAILSAFE after telemetry_timeout_s (a descent, but no telemetry to fly it on: nothing is
    sent), STALE_TELEMETRY after telemetry_lost_s; the flight controller's own offboard-loss
    failsafe (COM_OF_LOSS_T 1 s) has taken over meanwhile and lands."""
    marks = {}
    late = []  # setpoints that reached the simulator during a cut, by time into the cut
    clock = None

    with simulator(**PX4_1_14) as sim:
        proxy = DropoutProxy(sim.addresses["companion"])
        clock = PacedClock(STEP)

        def watch(data):
            if proxy.blocked and _actuator_datagram(data):
                late.append(clock.now() - marks["cut"])

        async def outages(service):
            clock = service.clock
            t = await clock.when(active(service))
            marks["cut"] = marks["short"] = await clock.until(t + 2.0)  # hovering
            proxy.blocked = True
            marks["short_end"] = await clock.until(marks["short"] + 0.3)
            proxy.blocked = False
            marks["cut"] = marks["long"] = await clock.until(marks["short_end"] + 1.0)
            marks["mode_before_long"] = service.machine.mode
            proxy.blocked = True
            await clock.until(marks["long"] + 3.0)
            proxy.blocked = False

        async def main():
            port = await proxy.start()
            proxy.on_service_datagram = watch
            failsafe = {"telemetry_timeout_s": 0.5, "telemetry_lost_s": 2.0, "on_telemetry_loss": "descend"}
            data = deployment_dict(f"udpout:127.0.0.1:{port}", mission=HOVER, failsafe=failsafe, control=ATTITUDE_THRUST)
            service = make_service(tmp_path, data, clock=clock)
            helper = asyncio.create_task(outages(service))
            code = await asyncio.wait_for(service.run(), 300)
            helper.cancel()
            return service, code

        service, code = asyncio.run(main())
        at_exit = sim.snapshot()
        tick_simulator(sim, 5.0)
        final = sim.snapshot()

    assert marks["mode_before_long"] == Mode.ACTIVE  # the short dropout was ridden through
    assert service.machine.mode == Mode.STALE_TELEMETRY and code == 1
    log = checked_log(service, code)
    (t_failsafe,) = [tr.time for tr in service.machine.transitions if tr.new == Mode.FAILSAFE]
    t_exit = service.machine.transitions[-1].time
    assert 0.5 <= t_failsafe - marks["long"] <= 0.5 + 3 * STEP
    assert 2.0 <= t_exit - marks["long"] <= 2.0 + 3 * STEP
    # on the simulator's side: setpoints during a cut only from states received before it
    assert late and max(late) <= MAX_AGE_S + 2 * STEP
    t = log["t_s"] + service.t0
    sent = log["sent"] > 0
    short_gap = (t > marks["short"] + MAX_AGE_S + 2 * STEP) & (t < marks["short_end"] - 0.5 * STEP)
    assert short_gap.any() and not sent[short_gap].any()
    resumed = (t > marks["short_end"] + 0.1) & (t < marks["long"])
    assert sent[resumed].all()
    assert not sent[t > marks["long"] + MAX_AGE_S + 2 * STEP].any()  # FAILSAFE without telemetry: silent
    # the flight controller's failsafe: landing already when the service gave up, then landed
    # (the service's hand-over to AUTO.LAND then makes Land the user's mode: PX4's failsafe
    # framework clears the fallback, so `failsafe` may be off by now)
    assert at_exit.mode == "AUTO.LAND" and at_exit.armed
    assert final.landed and not final.armed


# ---------------------------------------------------------------------------- vehicle faults


def test_rotor_failing_in_flight_is_not_detected_and_the_loop_holds_position_by_tilting(tmp_path):
    """The service has no rotor-failure input (the FC's STATUSTEXT is logged, nothing else): its
    allocator keeps all six rotors. With rotor 2 of tilted_hex_1p5kg dead in hover, feedback
    finds a tilted attitude at which the five others hold the position: the attitude reference is
    given up, the position held, and the mission lands."""
    t_fail = 3.5  # simulated time: inside the hover (checked below)
    with simulator(events=[{"type": "rotor_failure", "at": t_fail, "rotor": 2}]) as sim:
        port = sim.addresses["companion"][1]
        service, code, lines = fly(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}", mission=HOVER))
        truth = settled(sim)
    assert service.machine.mode == Mode.DONE, service.machine.reason
    assert [tr.new for tr in service.machine.transitions][-3:] == [Mode.ACTIVE, Mode.LANDING, Mode.DONE]
    # landed, but not the flight it was asked for: the verdict says so and the exit code is 1
    v = service.summary_data["verdict"]
    assert code == 1 and not service.summary_data["ok"] and not v["ok"]
    assert any(r.startswith("attitude error reached") for r in v["reasons"]) and v["max_attitude_error_deg"] > 30.0
    log = checked_log(service, code)
    after = after_fc_time(log, t_fail) & (log["sent"] > 0) & np.isin(log["mode"], [int(Mode.ACTIVE), int(Mode.LANDING)])
    first = np.flatnonzero(after)[0]
    assert log["phase"][first] == 2  # hover
    airborne = after & (log["phase"] < 8)  # until the descent begins
    assert np.nanmax(log["att_err_deg"][airborne]) > 30.0  # the attitude is given up ...
    assert np.nanmax(log["pos_err_m"][airborne]) < 1.0  # ... the position is held
    assert np.nanmax(np.abs(log["p_d_m"] - log["ref_p_d_m"])[airborne]) < 0.3
    assert np.linalg.norm(truth.position[:2]) < 1.0


def test_impulse_disturbance_is_recovered(tmp_path):
    t_hit = 3.5
    impulse = {"type": "impulse", "at": t_hit, "force": [0.0, 8.0, 0.0], "torque": [0.3, 0.0, 0.0], "duration": 0.1}
    with simulator(events=[impulse]) as sim:
        port = sim.addresses["companion"][1]
        service, code, _ = fly(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}", mission=HOVER))
        truth = settled(sim)
    assert code == 0 and service.machine.mode == Mode.DONE, service.machine.reason
    log = checked_log(service, code)
    hover = (log["phase"] == 2) & (log["sent"] > 0)
    fc_t = log["fc_time_s"]
    before, hit, recovered = hover & (fc_t < t_hit), hover & (fc_t >= t_hit), hover & (fc_t >= t_hit + 2.0)
    assert before.any() and hit.any() and recovered.any()
    # Hovering, the battery's sag leaves ~4 % of the thrust short (sim/physics) and nothing in the
    # controller integrates: a steady altitude offset of about 0.04 m g / kp2 = 1.5 cm, which the
    # kick must leave as it found it.
    assert np.nanmax(log["pos_err_m"][before]) < 0.03
    assert np.nanmax(log["pos_err_m"][hit]) > 0.04 and np.nanmax(log["att_err_deg"][hit]) > 1.0  # it hit
    assert np.nanmax(log["pos_err_m"][recovered]) < 0.02 and np.nanmax(log["att_err_deg"][recovered]) < 0.2  # and passed
    assert np.linalg.norm(truth.position[:2]) < 0.02


def test_an_exception_inside_a_tick_stops_streaming_and_the_log_still_ends_at_that_tick(tmp_path):
    """A bug in the tick (here the controller raising in flight): FAULT, nothing more sent, the
    traceback in events.log, exit 1, and the faulting tick's row closes the flight log."""
    marks = {}

    async def bug(service):
        t = await service.clock.when(active(service))
        await service.clock.until(t + 1.0)

        def broken(x, r):
            raise ZeroDivisionError("a bug in the controller")

        marks["sent"] = service.commands_sent
        service.controller.evaluate_flat = broken

    with simulator() as sim:
        port = sim.addresses["companion"][1]
        service, code, _ = fly(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}", mission=HOVER), bug)
    assert service.machine.mode == Mode.FAULT and code == 1 and "ZeroDivisionError" in service.machine.reason
    assert service.commands_sent == marks["sent"]
    with open(os.path.join(service.run_dir, "events.log")) as fh:
        events = fh.read()
    assert "Traceback" in events and "a bug in the controller" in events
    checked_log(service, code)


def test_an_exception_in_the_receive_path_drops_that_datagram_and_the_flight_goes_on(tmp_path):
    """A bug in the receiver (here one datagram in five of telemetry makes it raise): each is
    dropped and counted, the first three are reported, and the flight ends as it would have."""
    marks = {}

    async def bug(service):
        t = await service.clock.when(active(service))
        await service.clock.until(t + 0.5)
        feed, calls = service.receiver.feed, [0]

        def broken(data, *args):
            if data[7:10] != b"\x02\x00\x00":  # not a step marker: lockstep time needs those
                calls[0] += 1
                if calls[0] % 5 == 0:
                    raise IndexError("a bug in the receive path")
            feed(data, *args)

        service.receiver.feed = broken
        marks["calls"] = calls

    with simulator() as sim:
        port = sim.addresses["companion"][1]
        service, code, lines = fly(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}", mission=HOVER), bug)
    assert code == 0 and service.machine.mode == Mode.DONE, service.machine.reason
    dropped = marks["calls"][0] // 5
    assert dropped > 10 and service.receiver.counters.parser_errors == dropped
    reported = [line for line in lines if "internal error receiving a datagram" in line]
    assert len(reported) == 3 and "a bug in the receive path" in reported[0]
    assert service.summary_data["rx"]["parser_errors"] == dropped
    checked_log(service, code)


# ---------------------------------------------------------------------------- restarts


def test_simulator_restart_mid_flight_is_a_reboot_and_nothing_is_sent_to_the_new_one(tmp_path):
    """The flight controller (the simulator) dies in flight and comes back on the same port a
    moment later, its clock restarted. The service stops commanding once its state is older
    than max_state_age_s; the first telemetry of the new one (time went back) ends the run as
    FC_LOST, before its heartbeat could say "disarmed": no command goes to the new one."""
    sims = [SimulatorThread(loopback_config(None, lockstep_step=STEP, streams=FAST_STREAMS, autopilot="px4-1.13")).start()]
    port = sims[0].addresses["companion"][1]  # the restarted one binds the port the first one held
    # partner: last: the client that moves the new simulator's lockstep time while it boots
    # (tick_simulator) talks to it first; a real rebooted PX4 would take the service, which keeps
    # sending, as its first sender
    links = {"companion": {"bind": f"127.0.0.1:{port}", "partner": "last"}, "gcs": {"bind": "127.0.0.1:0"}}
    cfg = loopback_config(None, lockstep_step=STEP, links=links, streams=FAST_STREAMS, autopilot="px4-1.13")
    marks = {}

    async def restart(service):
        clock = service.clock
        t = await clock.when(active(service))
        await clock.until(t + 2.0)  # hovering
        sims[0].stop()
        marks["down"] = clock.now()
        await clock.until(marks["down"] + 0.2)  # the service ticks on, unanswered
        sims.append(SimulatorThread(cfg).start())
        tick_simulator(sims[1], 0.1)  # booted a moment before the link comes back (heartbeat sent)
        marks["up"] = clock.now()

    try:
        service, code, _ = fly(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}", mission=HOVER), restart)
        new_fc = sims[-1].snapshot()
    finally:
        for sim in sims:
            sim.stop()
    assert len(sims) == 2 and service.machine.mode == Mode.FC_LOST and code == 1
    assert "rebooted" in service.machine.reason and service.decoder.reboots == 1
    log = checked_log(service, code)
    t = log["t_s"] + service.t0
    sent = log["sent"] > 0
    assert not sent[t > marks["down"] + MAX_AGE_S + 2 * STEP].any()  # nothing from the old state
    # the wire: after the new flight controller's first frame, nothing of ours but heartbeats
    msgs = read_tlog(os.path.join(service.run_dir, "flight.tlog"))
    stamps = [(k, m.time_boot_ms) for k, m in enumerate(msgs) if m.get_type() == "ATTITUDE_QUATERNION"]
    k_new = next(k for (k, t_ms), (_, before) in zip(stamps[1:], stamps) if t_ms < before)
    assert {m.get_type() for m in ours(msgs[k_new:])} <= {"HEARTBEAT"}
    assert not new_fc.armed and np.all(np.isnan(new_fc.commands))  # never commanded


def _run_command(path, port, log_dir):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""), PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "hexa_offboard", "run", "--config", path, "--connection", f"udpout:127.0.0.1:{port}", "--lockstep", "--log-dir", log_dir]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


def test_service_killed_in_flight_then_restarted(tmp_path):
    """SIGKILL mid-climb: no landing, no summary, nothing more sent. The flight controller's
    offboard-loss failsafe (COM_OF_LOSS_T) lands the vehicle. The service restarted while that
    descent is under way (auto_offboard and auto_arm on) neither streams setpoints to the armed
    vehicle nor asks for OFFBOARD: it waits until the flight controller has landed and disarmed,
    then does the handshake and flies its mission again from where the vehicle stands."""
    mission = {"takeoff": {"height_m": 2.0, "duration_s": 2.0}, "trajectory": {"type": "hover", "duration_s": 0.5}, "land": HOVER["land"]}
    params = {"COM_DISARM_LAND": 0.5, **PX4_1_14["params"]}
    # The restarted service sends from a new port: PX4 would keep answering the first one
    # (mavlink_receiver.cpp), so a real set-up restarts on a fixed port (PX4 SITL's 14540);
    # here the link follows its latest sender instead (links.companion.partner: last).
    links = {"companion": {"bind": "127.0.0.1:0", "partner": "last"}, "gcs": {"bind": "127.0.0.1:0"}}
    with simulator(autopilot="px4-1.14", params=params, links=links) as sim:
        port = sim.addresses["companion"][1]
        path = write_deployment(tmp_path, deployment_dict("udpout:127.0.0.1:9", mission=mission, control=ATTITUDE_THRUST))
        first = _run_command(path, port, str(tmp_path / "logs"))
        for line in first.stdout:
            if "-> ACTIVE" in line:
                break
        while sim.snapshot().position[2] > -1.2:  # climbing through 1.2 m
            time.sleep(0.005)
        first.kill()
        first.communicate(timeout=30)
        killed = sim.snapshot()
        tick_simulator(sim, 1.2)  # no setpoints for COM_OF_LOSS_T (1 s): the FC's failsafe
        descending = sim.snapshot()
        second = _run_command(path, port, str(tmp_path / "logs"))
        out, _ = second.communicate(timeout=120)
        final = sim.snapshot()
    assert first.returncode == -signal.SIGKILL
    assert descending.mode == "AUTO.LAND" and descending.failsafe and descending.armed and descending.position[2] < -0.8
    killed_dir, second_dir = sorted(os.path.join(tmp_path, "logs", d) for d in os.listdir(tmp_path / "logs"))
    # the killed run's log: parseable, complete up to its last flush before the kill
    assert not os.path.exists(os.path.join(killed_dir, "summary.json"))
    log = read_flight_log(os.path.join(killed_dir, "flight.csv"))
    flush_s = 0.2  # logging.flush_interval_s
    assert killed.time - flush_s - 2 * STEP <= np.nanmax(log["fc_time_s"]) <= killed.time
    assert never_stale(log, MAX_AGE_S) and read_tlog(os.path.join(killed_dir, "flight.tlog"))

    assert second.returncode == 0, out
    assert "flight controller armed in AUTO.LAND: no setpoints and no OFFBOARD request until it disarms" in out
    assert "flight controller says: Landing detected, disarmed" in out and "LANDING -> DONE: landed" in out
    with open(os.path.join(second_dir, "summary.json")) as fh:
        summary = json.load(fh)
    assert summary["final_mode"] == "DONE" and [t["to"] for t in summary["transitions"]][-3:] == ["ACTIVE", "LANDING", "DONE"]
    log = read_flight_log(os.path.join(second_dir, "flight.csv"))
    assert len(log["t_s"]) == summary["ticks"] and log["mode"][-1] == Mode.DONE and never_stale(log, MAX_AGE_S)
    # on the wire: not one setpoint nor OFFBOARD request while the FC said armed outside OFFBOARD
    armed_elsewhere = False
    for m in read_tlog(os.path.join(second_dir, "flight.tlog")):
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
            armed_elsewhere = bool(m.base_mode & 128) and (m.custom_mode >> 16) & 0xFF != 6
        elif m.get_srcComponent() == 191 and (m.get_type() in SETPOINT_MESSAGES or getattr(m, "command", None) in (176, 400)):
            assert not armed_elsewhere, m  # 176 DO_SET_MODE, 400 ARM_DISARM
    assert final.landed and not final.armed and final.touchdowns >= 2  # the FC's landing, then ours


# ---------------------------------------------------------------------------- flood


def _hostile_datagrams(n, seed):
    """n datagrams of six kinds with what each must add to the service's counters."""
    rng = np.random.default_rng(seed)
    fc, other = new_mavlink(1, 1), new_mavlink(2, 1)
    frame = bytes(mavlink2.MAVLink_attitude_quaternion_message(1, 1, 0, 0, 0, 0, 0, 0, [0] * 4).pack(fc))
    out, want = [], Counter()
    for k in range(n):
        kind = ("garbage", "bad_crc", "truncated", "unknown_id", "foreign", "nonfinite")[k % 6]
        if kind == "garbage":
            raw = rng.integers(0, 256, size=int(rng.integers(1, 200)), dtype=np.uint8)
            data = raw[(raw != 0xFD) & (raw != 0xFE)].tobytes() or b"\x00"
        elif kind == "bad_crc":
            data = bytearray(frame)
            data[int(rng.integers(10, len(frame)))] ^= 0x5A
        elif kind == "truncated":
            data = frame[: int(rng.integers(1, len(frame)))]
        elif kind == "unknown_id":
            data = bytes([0xFD, 4, 0, 0, k % 256, 1, 1]) + (60000 + k % 1000).to_bytes(3, "little") + rng.bytes(6)
        elif kind == "foreign":  # another vehicle's heartbeat saying POSCTL: a takeover, if believed
            data = bytes(mavlink2.MAVLink_heartbeat_message(13, 12, 129, 3 << 16, 4, 3).pack(other))
        else:  # the FC's own ids, a NaN quaternion
            data = bytes(mavlink2.MAVLink_attitude_quaternion_message(k, math.nan, 0, 0, 0, 0, 0, 0, [0] * 4).pack(fc))
        out.append(bytes(data))
        want[kind] += 1
    return out, want


FLOOD_PER_DATAGRAM = 8  # 6000 datagrams over the first ~750 ticks (3 s) of a ~6.5 s flight


def test_a_flood_of_bad_datagrams_into_the_service_changes_nothing_in_flight(tmp_path):
    """Thousands of bad datagrams on the path to the service while it flies, and junk from a
    foreign address at its port: the flight is the same as without them, to the last command,
    and each kind is counted."""
    flood, want = _hostile_datagrams(6000, seed=5)

    def flight(with_flood):
        with simulator() as sim:
            proxy = DropoutProxy(sim.addresses["companion"])
            stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            stranger.bind(("127.0.0.1", 0))

            sent = [0]  # flood datagrams injected so far

            def pace_flood(service):
                # Paced by what the service does, not by the wall clock: with each datagram the
                # service sends once it flies, FLOOD_PER_DATAGRAM bad datagrams reach it from the
                # simulator's side of the path and one from a stranger's address. A lockstep
                # flight then sees the same flood at the same simulated times on any machine.
                def on_service_datagram(data):
                    if sent[0] >= len(flood) or service.machine is None or service.machine.mode != Mode.ACTIVE:
                        return
                    batch = flood[sent[0] : sent[0] + FLOOD_PER_DATAGRAM]
                    for d in batch:
                        proxy.inject(d)
                    stranger.sendto(batch[0], service.link.local_address)
                    sent[0] += len(batch)

                proxy.on_service_datagram = on_service_datagram

            async def main():
                port = await proxy.start()
                mission = dict(HOVER, trajectory={"type": "hover", "duration_s": 1.5})
                service = make_service(tmp_path / ("flood" if with_flood else "calm"), deployment_dict(f"udpout:127.0.0.1:{port}", mission=mission))
                if with_flood:
                    pace_flood(service)
                code = await asyncio.wait_for(service.run(), 300)
                if with_flood:
                    assert sent[0] == len(flood), f"the flight ended after {sent[0]} of {len(flood)} flood datagrams"
                return service, code

            service, code = asyncio.run(main())
            stranger.close()
            settled(sim)
        return service, code, proxy

    (tmp_path / "calm").mkdir()
    (tmp_path / "flood").mkdir()
    calm, calm_code, _ = flight(False)
    flooded, code, proxy = flight(True)
    assert calm_code == code == 0 and flooded.machine.mode == Mode.DONE, flooded.machine.reason
    a, b = checked_log(calm, calm_code), checked_log(flooded, code)
    # Lockstep with the simulator's step markers: every tick of both flights sees exactly what the
    # simulator sent for it, so the flood must change nothing but the wall-clock columns.
    assert len(a["t_s"]) == len(b["t_s"])
    for name in a:
        if name not in ("lateness_us", "compute_us", "state_age_us"):
            assert np.array_equal(a[name], b[name], equal_nan=True), name
    ma, mb = flight_metrics(a), flight_metrics(b)
    assert mb["tracked_ticks"] == ma["tracked_ticks"] and abs(mb["position_rms_m"] - ma["position_rms_m"]) < 0.001
    assert flooded.skipped_stale == calm.skipped_stale == 0 and flooded.commands_sent == calm.commands_sent
    rx, rejected = flooded.summary_data["rx"], flooded.summary_data["telemetry_rejected"]
    calm_rx, calm_rejected = calm.summary_data["rx"], calm.summary_data["telemetry_rejected"]
    for kind in ("garbage", "bad_crc", "truncated", "unknown_id"):
        assert rx[kind] - calm_rx[kind] == want[kind], kind
    # other systems' frames: dropped by the kernel's socket filter once the flight controller is
    # pinned (link kernel_drops; nothing else overflows here), by the receive path's header
    # pre-filter (rx "foreign") or the decoder before that
    link, calm_link = flooded.summary_data["link"], calm.summary_data["link"]
    foreign = rejected["foreign"] + rx["foreign"] + link["kernel_drops"]
    assert foreign - calm_rejected["foreign"] - calm_rx["foreign"] - calm_link["kernel_drops"] == want["foreign"]
    assert rejected["nonfinite"] - calm_rejected["nonfinite"] == want["nonfinite"]
    assert rx["handler_errors"] == rx["parser_errors"] == 0
    # the stranger's datagrams never reached the service (its UDP socket is connected to the FC's address)
    assert flooded.link.counters.rx_chunks <= proxy.delivered


# ---------------------------------------------------------------------------- the machine's part


def test_an_armed_flight_controller_gets_no_idle_setpoints_and_no_offboard_request():
    """What the restarted service relies on, at the state machine: while the FC says armed in
    another mode (its failsafe, or the pilot flying) the handshake streams nothing and asks for
    nothing; once it disarms, a full stream_before_offboard_s of idle setpoints precedes the
    OFFBOARD request. A reboot seen before take-off starts over."""
    cfg = MachineConfig(auto_offboard=True, auto_arm=True, stream_before_offboard_s=1.0)
    m = ServiceMachine(cfg, 0.0)
    decisions = []

    def run(t0, t1, armed, offboard=False, mode="AUTO.LAND"):
        t = t0
        while t < t1 - 1e-9:
            t = round(t + STEP, 9)
            if round(t / STEP) % 25 == 0:  # 10 Hz heartbeats
                m.heartbeat(t, armed, offboard, mode)
            d = m.tick(t, 0.001)
            if ("version",) in d.requests:  # PX4 v1.13.3 answers at once
                m.autopilot_version(t, 12, (1 << 24) | (13 << 16) | (3 << 8))
            decisions.append((t, m.mode, d))
        return t

    t = run(0.0, 3.0, armed=True)
    assert m.mode == Mode.READY
    assert all(d.command is None for _, _, d in decisions)
    assert not [r for _, _, d in decisions for r in d.requests if r[0] in ("offboard", "arm")]
    t_disarmed = t
    t = run(t, t + 3.0, armed=False, mode="AUTO.LOITER")
    streamed = [tt for tt, mode, d in decisions if tt > t_disarmed and d.command == "idle"]
    asked = [tt for tt, _, d in decisions for r in d.requests if r[0] == "offboard"]
    assert streamed and asked and asked[0] - streamed[0] >= 1.0 - 1e-9
    m.fc_reboot(t)
    assert m.mode == Mode.WAIT_FC and "rebooted" in m.reason


# ---------------------------------------------------------------------------- the disk


def test_a_full_disk_in_flight_stops_the_flight_log_not_flight_control(tmp_path):
    """The flight log's file hits ENOSPC (it is swapped for /dev/full a second after ACTIVE):
    before, the uncaught OSError in the flush ended the loop and summary.json came out empty;
    now it is one event, the flight goes on and lands, the CSV on disk holds whole rows only,
    and the summary says which log stopped and why."""
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    marks = {}

    async def fill_the_disk(service):
        t = await service.clock.when(active(service))
        await service.clock.until(t + 1.0)
        f = service.flight_log.file
        f.flush()
        marks["rows_on_disk"] = f.records
        os.close(f._fd)
        f._fd = os.open("/dev/full", os.O_WRONLY)

    with simulator() as sim:
        port = sim.addresses["companion"][1]
        service, code, lines = fly(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}", mission=HOVER), fill_the_disk)
        truth = settled(sim)
    assert code == 0 and service.machine.mode == Mode.DONE, service.machine.reason
    with open(os.path.join(service.run_dir, "summary.json")) as fh:
        summary = json.load(fh)
    assert summary["log_failures"] == {"flight.csv": "flight.csv: No space left on device"}
    assert summary["final_mode"] == "DONE" and summary["ticks"] == service.ticks
    assert any("logging stopped: flight.csv" in line and "flight control goes on" in line for line in lines)
    log = read_flight_log(os.path.join(service.run_dir, "flight.csv"))  # whole rows, parseable
    assert len(log["t_s"]) == marks["rows_on_disk"] < service.ticks
    assert truth.landed and not truth.armed
