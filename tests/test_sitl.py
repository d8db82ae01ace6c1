"""The service against the loopback simulator: real UDP on 127.0.0.1, free ports, lockstep time.

In lockstep the simulator advances one step per datagram the service sends and the service runs
on that clock (offboard.LockstepClock), so these flights are the same on any machine at any load;
every time below is simulated time.
"""

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from hexa_offboard.childproc import Child, child_env
from hexa_offboard.config import load_deployment
from hexa_offboard.flightlog import flight_metrics, read_flight_log
from hexa_offboard.offboard import LockstepClock, OffboardService
from hexa_offboard.service import FLYING, Mode
from sim import SimulatorThread
from sim.client import MavClient, loopback_config
from sitl_helpers import (
    PX4_AUTO,
    PX4_AUTO_LOITER,
    STEP,
    DropoutProxy,
    deployment_dict,
    fly,
    new_parser,
    ours,
    read_tlog,
    write_deployment,
    PacedClock,
    active,
)

pytestmark = pytest.mark.slow


@pytest.fixture
def lockstep_sim():
    # The service's default output is per-motor #139, which only the px4-1.13 profile takes (the
    # attitude + 3-D thrust flights against px4-1.14: tests/test_px4_sitl.py).
    with SimulatorThread(loopback_config(None, lockstep_step=STEP, autopilot="px4-1.13")) as handle:
        yield handle


# ---------------------------------------------------------------------------- the mission


def test_whole_mission_handshake_order_tracking_and_landing(tmp_path, lockstep_sim):
    port = lockstep_sim.addresses["companion"][1]
    service, code, _ = fly(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}"))
    s = service.summary_data
    assert code == 0 and s["final_mode"] == "DONE", s["reason"]
    assert [tr.new for tr in service.machine.transitions] == [Mode.READY, Mode.OFFBOARD, Mode.ARMING, Mode.ACTIVE, Mode.LANDING, Mode.DONE]

    # The handshake on the wire: setpoints first, for a second, then OFFBOARD, then ARM.
    msgs = ours(read_tlog(os.path.join(service.run_dir, "flight.tlog")))
    kinds = [m.get_type() if m.get_type() != "COMMAND_LONG" else m.command for m in msgs]
    first_sp = kinds.index("SET_ACTUATOR_CONTROL_TARGET")
    first_mode = kinds.index(mavlink2.MAV_CMD_DO_SET_MODE)
    first_arm = kinds.index(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
    assert first_sp < first_mode < first_arm
    assert kinds[:first_mode].count("SET_ACTUATOR_CONTROL_TARGET") >= 1.0 / STEP - 5  # ~1 s at 250 Hz
    assert kinds[:first_sp].count(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL) >= 1  # rates asked first
    idle = [m for m in msgs[:first_arm] if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
    assert all(max(abs(c) for c in m.controls) == 0.0 for m in idle)  # idle until armed and OFFBOARD

    # Tracking after convergence (take-off over, descent not begun): centimetres and degrees.
    log = read_flight_log(os.path.join(service.run_dir, "flight.csv"))
    m = flight_metrics(log)
    assert m["tracked_ticks"] > 7.0 / STEP
    assert m["position_rms_m"] < 0.05 and m["max_position_error_m"] < 0.15
    # The rotors damp rotation (inflow at the moving hubs, their H-force; sim/physics: ~0.03-0.05
    # N m s/rad), which the controller does not know: following the tumble at up to 4.9 rad/s costs
    # ~2 deg RMS at Kp1 = 2 N m, and a stiffer Kp1 loses the margin against the 50 ms rotors.
    assert m["attitude_rms_deg"] < 2.5 and m["saturated_fraction"] == 0.0
    # the paper's attitude reference really tumbles the vehicle (up to 2 |a| = 4.9 rad/s)
    omega = np.linalg.norm(np.stack([log[f"omega_{a}_rad_s"] for a in "xyz"]), axis=0)
    assert np.nanmax(omega) > 3.0

    # The flight log: one row per tick, no command from a stale state.
    assert len(log["t_s"]) == service.ticks
    # Lockstep: a tick's packets go as one datagram, one simulator step, so the service keeps its
    # schedule exactly (a separate heartbeat datagram once a second made every tick a step late)
    assert s["tick_lateness_max_us"] == pytest.approx(0.0, abs=1e-3) and s["missed_deadlines"] == 0  # rounding only
    assert s["control_rate_hz"] == pytest.approx(250.0, rel=1e-9)
    sent_track = (log["sent"] > 0) & np.isin(log["mode"], [int(x) for x in FLYING])
    assert np.all(log["state_age_us"][sent_track] <= 0.05e6)

    # The simulator's truth: on the ground below where the trajectory ended, disarmed, and
    # where the service's telemetry said it was.
    truth = lockstep_sim.snapshot()
    assert truth.landed and not truth.armed
    last = np.array([log[f"p_{a}_m"][-1] for a in "ned"])
    np.testing.assert_allclose(truth.position, last, atol=0.01)
    landing_point = service.mission.reference_flat(service.clock.now())[9:12]
    np.testing.assert_allclose(truth.position[:2], landing_point[:2], atol=0.05)
    assert abs(truth.position[2]) < 0.02


def test_odometry_telemetry(tmp_path, lockstep_sim):
    """The other telemetry format: ODOMETRY (PX4 sends its velocity in body FRD), on a short hover."""
    port = lockstep_sim.addresses["companion"][1]
    data = deployment_dict(
        f"udpout:127.0.0.1:{port}",
        telemetry={"source": "odometry"},
        mission={"takeoff": {"height_m": 0.8, "duration_s": 1.5}, "trajectory": {"type": "hover", "duration_s": 1.5}},
    )
    service, code, _ = fly(tmp_path, data)
    assert code == 0 and service.machine.mode == Mode.DONE, service.machine.reason
    msgs = read_tlog(os.path.join(service.run_dir, "flight.tlog"))
    assert len([m for m in ours(msgs) if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]) > 4.0 / STEP
    log = read_flight_log(os.path.join(service.run_dir, "flight.csv"))
    hover = log["phase"] == 2  # flight_log PHASES: hover
    assert hover.any() and np.nanmax(log["pos_err_m"][hover]) < 0.03
    # at the top of the climb the velocity is tiny; while climbing it is straight up in the body (level)
    climbing = (log["phase"] == 1) & (log["v_z_m_s"] < -0.2)
    assert climbing.any() and np.all(np.abs(log["v_x_m_s"][climbing]) < 0.05)
    assert service.decoder.rejected["bad_frame"] == 0 and service.decoder.accepted > 1000


# ---------------------------------------------------------------------------- takeover


@pytest.fixture
def px4_1_14_sim():
    with SimulatorThread(loopback_config(None, lockstep_step=STEP, autopilot="px4-1.14")) as handle:
        yield handle


def test_pilot_takeover_stops_commanding(tmp_path, px4_1_14_sim):
    """On px4-1.14 with attitude + 3-D thrust: PX4 flies Hold itself. (On the px4-1.13 #139 path
    the same takeover hands PX4's roll/pitch/yaw/thrust to motors 1-4 and the vehicle crashes:
    tests/test_sim_flight.py.)"""
    lockstep_sim = px4_1_14_sim
    port = lockstep_sim.addresses["companion"][1]
    gcs = MavClient()
    gcs.connect(lockstep_sim.addresses["gcs"])
    state = {}

    async def pilot(service):
        t_active = await service.clock.when(active(service))
        await service.clock.until(t_active + 3.0)
        state["sent_before"] = service.commands_sent
        # the pilot presses "Hold" on the ground station: AUTO.LOITER, over the GCS link
        gcs.command_long(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_AUTO, PX4_AUTO_LOITER)

    service, code, _ = fly(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}", control={"output": "attitude_thrust"}), pilot)
    gcs.close()
    assert service.machine.mode == Mode.PILOT_TAKEOVER and code == 0, service.summary_data["verdict"]
    assert "AUTO.LOITER" in service.machine.reason
    msgs = read_tlog(os.path.join(service.run_dir, "flight.tlog"))
    fc_modes = [(k, (m.custom_mode >> 16) & 0xFF) for k, m in enumerate(msgs) if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    last_offboard = max(k for k, mode in fc_modes if mode == 6)
    k_hb = next(k for k, mode in fc_modes if k > last_offboard)  # the first heartbeat out of OFFBOARD
    assert fc_modes[[k for k, _ in fc_modes].index(k_hb)][1] == PX4_AUTO
    after = [m for m in ours(msgs[k_hb:]) if m.get_type() != "HEARTBEAT"]
    assert after == []  # not one command after the heartbeat that showed the pilot in charge
    assert lockstep_sim.snapshot().mode == "AUTO.LOITER"
    assert service.commands_sent >= state["sent_before"]


# ---------------------------------------------------------------------------- telemetry loss


def test_telemetry_dropouts_pause_then_stop_commanding(tmp_path, lockstep_sim):
    proxy = DropoutProxy(lockstep_sim.addresses["companion"])
    marks = {}

    async def outages(service):
        clock = service.clock
        t = await clock.when(active(service))
        proxy.blocked, marks["short"] = True, await clock.until(t + 3.0)  # 0.3 s: shorter than the timeout
        marks["short_end"] = await clock.until(marks["short"] + 0.3)
        proxy.blocked = False
        marks["mode_before_long"] = service.machine.mode
        marks["long"] = await clock.until(marks["short_end"] + 1.0)
        proxy.blocked = True  # for good

    async def main():
        port = await proxy.start()  # the proxy lives in the service's event loop
        data = deployment_dict(f"udpout:127.0.0.1:{port}", failsafe={"telemetry_timeout_s": 0.5, "on_telemetry_loss": "stop"})
        dep = load_deployment(write_deployment(tmp_path, data))
        service = OffboardService(dep, log_dir=str(tmp_path / "logs"), out=lambda s: None, clock=PacedClock(STEP), install_signals=False)
        helper = asyncio.create_task(outages(service))
        code = await asyncio.wait_for(service.run(), 300)
        helper.cancel()
        return service, code

    service, code = asyncio.run(main())
    assert marks["mode_before_long"] == Mode.ACTIVE  # the short dropout was ridden out
    assert service.machine.mode == Mode.STALE_TELEMETRY and code == 1
    t_exit = service.machine.transitions[-1].time
    assert 0.5 <= t_exit - marks["long"] <= 0.5 + 3 * STEP
    log = read_flight_log(os.path.join(service.run_dir, "flight.csv"))
    t = log["t_s"] + service.t0  # back to the service clock
    flying = np.isin(log["mode"], [int(x) for x in FLYING])
    sent = log["sent"] > 0
    assert np.all(log["state_age_us"][sent & flying] <= 0.05e6)  # never from a stale state
    gap = (t > marks["short"] + 0.05 + 2 * STEP) & (t < marks["short_end"])
    assert gap.any() and not np.any(sent[gap])  # commands paused during the short dropout
    resumed = (t > marks["short_end"] + 0.1) & (t < marks["long"])
    assert np.all(sent[resumed])  # and resumed after it
    assert proxy.dropped > 0


# ---------------------------------------------------------------------------- signing


def test_signed_link_keeps_an_unkeyed_impostor_out(tmp_path):
    """MAVLink 2 signing on both ends. An attacker on the path (the proxy) injects an unsigned
    heartbeat 'from the flight controller' saying it left OFFBOARD: it must change nothing."""
    from hexa_offboard.signing import generate_key_file

    key = tmp_path / "link.key"
    generate_key_file(str(key))
    signing = {"enabled": True, "key_file": str(key)}
    forger = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)  # the FC's ids, but no key
    forged = forger.heartbeat_encode(mavlink2.MAV_TYPE_HEXAROTOR, mavlink2.MAV_AUTOPILOT_PX4, 129, 3 << 16, 4).pack(forger)
    marks = {}

    def attack(service, proxy):
        # Paced by the service's own datagrams (lockstep: its clock), not by the wall clock: one
        # forged heartbeat with each of five consecutive datagrams, a simulated second after ACTIVE.
        start = []

        def on_service_datagram(data):
            m = service.machine
            if m is None or m.mode != Mode.ACTIVE or marks.get("sent", 0) >= 5:
                return
            if not start:
                start.append(service.clock.now())
            if service.clock.now() > start[0] + 1.0:
                proxy.transport.sendto(forged, proxy.client)
                marks["sent"] = marks.get("sent", 0) + 1

        proxy.on_service_datagram = on_service_datagram

    with SimulatorThread(loopback_config(None, lockstep_step=STEP, signing=signing, autopilot="px4-1.13")) as sim:
        proxy = DropoutProxy(sim.addresses["companion"])

        async def main():
            port = await proxy.start()
            data = deployment_dict(
                f"udpout:127.0.0.1:{port}",
                link={"signing": signing},
                mission={"takeoff": {"height_m": 0.8, "duration_s": 1.5}, "trajectory": {"type": "hover", "duration_s": 2.0}},
            )
            dep = load_deployment(write_deployment(tmp_path, data))
            service = OffboardService(dep, log_dir=str(tmp_path / "logs"), out=lambda s: None, clock=LockstepClock(STEP), install_signals=False)
            attack(service, proxy)
            code = await asyncio.wait_for(service.run(), 300)
            return service, code

        service, code = asyncio.run(main())
    s = service.summary_data
    assert marks.get("sent") == 5 and code == 0 and s["final_mode"] == "DONE", s["reason"]
    assert s["signing"]["enabled"] and s["signing"]["unsigned_rejected"] >= 5
    assert s["signing"]["signed_accepted"] > 1000
    out = [m for m in read_tlog(os.path.join(service.run_dir, "flight.tlog")) if m.get_srcComponent() == 191]
    assert out and all(m.get_msgbuf()[2] & 0x01 for m in out)  # every frame we sent is signed (incompat flag)


# ---------------------------------------------------------------------------- silent FC


def test_flight_controller_that_never_answers(tmp_path):
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    silent.setblocking(False)
    data = deployment_dict(f"udpout:127.0.0.1:{silent.getsockname()[1]}", link={"fc_timeout_s": 1.0})
    from hexa_offboard.offboard import RealClock

    service, code, lines = fly(tmp_path, data, clock=RealClock())
    assert service.machine.mode == Mode.FC_LOST and code == 1
    rx = new_parser()
    got = []
    while True:
        try:
            got += rx.parse_buffer(silent.recv(4096)) or []
        except BlockingIOError:
            break
    silent.close()
    assert got and {m.get_type() for m in got} == {"HEARTBEAT"}  # never a command to nobody
    assert all(m.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER and m.get_srcComponent() == 191 for m in got)
    summary = json.load(open(os.path.join(service.run_dir, "summary.json")))
    assert summary["final_mode"] == "FC_LOST" and summary["commands_sent"] == 0
    assert any("no heartbeat" in line for line in lines)


# ---------------------------------------------------------------------------- SIGTERM


def test_sigterm_of_the_run_process_lands_and_shuts_down_cleanly(tmp_path):
    data = deployment_dict("udpout:127.0.0.1:9", mission={"takeoff": {"height_m": 0.6, "duration_s": 1.5}, "trajectory": {"type": "hover", "duration_s": 30.0}}, logging={"status_interval_s": 0.5})
    data["simulator"] = {"autopilot": "px4-1.13", "links": {"companion": {"bind": "127.0.0.1:0"}, "gcs": {"bind": "127.0.0.1:0"}}, "pacing": {"mode": "lockstep", "lockstep_step": STEP}}
    path = write_deployment(tmp_path, data)
    env = child_env()
    sim = Child([sys.executable, "-m", "sim", "--config", path, "--quiet"])
    try:
        port = sim.wait_ready(60)["companion"][1]
        run = subprocess.Popen(
            [sys.executable, "-m", "hexa_offboard", "run", "--config", path, "--connection", f"udpout:127.0.0.1:{port}", "--lockstep", "--log-dir", str(tmp_path / "logs")],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        out, hovering = [], 0
        for line in run.stdout:  # paced by the service's own status lines (simulated time)
            out.append(line)
            hovering += "| ACTIVE/hover" in line
            if hovering == 2:  # a second into the 30 s hover
                break
        run.send_signal(signal.SIGTERM)
        rest, _ = run.communicate(timeout=120)
        out.append(rest)
    finally:
        sim.stop(timeout=30)
    text = "".join(out)
    assert run.returncode == 0, text
    assert "SIGTERM: landing before shutting down" in text and "LANDING -> DONE: landed" in text
    assert "Traceback" not in text
    (run_dir,) = [os.path.join(tmp_path, "logs", d) for d in os.listdir(tmp_path / "logs")]
    summary = json.load(open(os.path.join(run_dir, "summary.json")))
    assert summary["final_mode"] == "DONE" and [t["to"] for t in summary["transitions"]][-2:] == ["LANDING", "DONE"]
    log = read_flight_log(os.path.join(run_dir, "flight.csv"))  # complete to the last row
    assert len(log["t_s"]) == summary["ticks"] and log["mode"][-1] == Mode.DONE
    assert read_tlog(os.path.join(run_dir, "flight.tlog"))


def test_run_warns_when_it_listens_on_every_interface(tmp_path):
    """check warned about 0.0.0.0 but not about `udpin:0:`, and run warned about neither."""
    data = deployment_dict("udpin:0:0", link={"fc_timeout_s": 0.2})
    service, code, lines = fly(tmp_path, data)
    assert service.machine.mode == Mode.FC_LOST and code == 1
    assert any("listens on every interface (it resolves to 0.0.0.0)" in line for line in lines)


def test_lockstep_clock_maps_markers_to_datagrams_whatever_arrives_when():
    """The first step marker answers our first datagram, however many we had sent by the time it
    arrived (a loaded machine: the first answer later than REPLY_TIMEOUT_S); anchoring on the
    datagrams sent at its arrival ran every later tick one step early. If the first datagrams
    were lost, a timed-out wait after which a marker did arrive re-anchors on that marker."""
    step = 0.004
    clock = LockstepClock(step)
    clock.on_send()
    clock.on_send()  # the first wait gave up before any marker: datagram 2 is out
    clock.on_step_marker(1.000)  # datagram 1's step
    assert not clock._caught_up()  # datagram 2's marker is still to come
    clock.on_step_marker(1.004)
    assert clock._caught_up()
    clock.on_send()
    assert not clock._caught_up()
    clock.on_step_marker(1.008)
    assert clock._caught_up()

    lost = LockstepClock(step)
    lost.MARKER_TIMEOUT_S = 0.0  # the wait below gives up at once: no wall time in this test
    for _ in range(3):
        lost.on_send()  # datagrams 1 and 2 never reached a simulator
    lost.on_step_marker(2.000)  # it answers datagram 3, but is taken for datagram 1's
    assert not lost._caught_up()
    asyncio.run(lost.wait_until(0.0))  # times out with that marker after our latest datagram
    assert lost._caught_up() and not lost._marker_silent
    lost.on_send()
    assert not lost._caught_up()
    lost.on_step_marker(2.004)
    assert lost._caught_up()
