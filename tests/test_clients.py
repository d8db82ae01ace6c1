"""Real outside clients against the px4-1.14 profile over UDP on 127.0.0.1, real time: MAVSDK
(the native binding, `mavsdk` >= 4 from PyPI, its C++ core bundled in the wheel), MAVProxy (run
as a child, commands on its stdin) and pymavlink's own mavutil connection. Each sees what a
ground station sees of a PX4: a connected, armable vehicle with finite attitude, a global
position, home, battery and health, whose mode it can read and set and which it can arm.
Skipped with the reason when a client is not installed (they are in the `test` extra)."""

import importlib.util
import math
import socket
import subprocess
import sys
import threading
import time

import pytest

from sim import SimulatorThread, protocol
from sim.autopilots.px4_common import decode_custom_mode
from sim.client import loopback_config

pytestmark = pytest.mark.slow

HOME = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def gcs_sim():
    """A real-time px4-1.14 simulator whose `gcs` link (PX4's normal-mode rates) sends to a port
    the client listens on."""
    port = _free_port()
    cfg = loopback_config(None, lockstep_step=None, autopilot="px4-1.14", home=HOME,
                          links={"gcs": {"bind": "127.0.0.1:0", "send_to": f"127.0.0.1:{port}"}})
    with SimulatorThread(cfg) as handle:
        yield port, handle


def _wait(pred, timeout, step=0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(step)
    return pred()


@pytest.mark.skipif(importlib.util.find_spec("mavsdk") is None, reason="mavsdk (>= 4, the native binding) is not installed")
def test_mavsdk_sees_a_connected_armable_vehicle_with_finite_telemetry(gcs_sim):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry

    port, handle = gcs_sim
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(10.0)
        assert system is not None and system.is_connected()
        tel = Telemetry(system)
        # ATTITUDE at 15 Hz, GLOBAL_POSITION_INT 5 Hz, HOME_POSITION 0.5 Hz: all within 3 s
        health = _wait(lambda: (h := tel.health()).is_armable and h.is_home_position_ok and h, 6.0)
        assert health.is_global_position_ok and health.is_local_position_ok and health.is_armable and health.is_home_position_ok
        att = tel.attitude_euler()
        assert all(math.isfinite(x) for x in (att.roll_deg, att.pitch_deg, att.yaw_deg))  # NaN before: no ATTITUDE
        pos = tel.position()
        assert pos.latitude_deg == pytest.approx(HOME["lat_deg"], abs=1e-6) and pos.longitude_deg == pytest.approx(HOME["lon_deg"], abs=1e-6)
        assert pos.absolute_altitude_m == pytest.approx(HOME["alt_m"], abs=0.01) and abs(pos.relative_altitude_m) < 0.01
        home = tel.home()
        assert home.latitude_deg == pytest.approx(HOME["lat_deg"], abs=1e-6)
        bat = tel.battery()
        assert 16.0 < bat.voltage_v < 17.0 and bat.remaining_percent == pytest.approx(100.0)  # a full 4S pack at rest
        assert tel.gps_info().fix_type == 3 and tel.health_all_ok()
        assert tel.flight_mode().name == "HOLD" and not tel.armed()  # PX4 boots in AUTO.LOITER
        Action(system).arm()
        assert _wait(lambda: handle.snapshot().armed, 3.0) and _wait(lambda: tel.armed(), 3.0)
        Action(system).disarm()
        assert _wait(lambda: not handle.snapshot().armed, 3.0)
    finally:
        m.destroy()


@pytest.mark.skipif(importlib.util.find_spec("MAVProxy") is None, reason="MAVProxy is not installed")
def test_mavproxy_gets_the_parameters_without_the_ftp_wait_sets_the_mode_and_arms(gcs_sim, tmp_path, monkeypatch):
    """MAVProxy asks for `@PARAM/param.pck` over MAVLink FTP first and falls back to the
    parameter protocol only when the FTP download has failed (mavproxy_param.py ftp_callback).
    Without an answer it retransmits the open until its FTP timeout (12 s on main); with the NAK
    its first PARAM_REQUEST_LIST follows one FTP open, never a retransmission: counted at the
    simulator, not timed. Its `mode NAME` is broken for PX4 in MAVProxy 1.8.75 with pymavlink
    2.4.50 (it passes PX4's (base, main, sub) tuple as one float), so the mode is set with its
    `long` command."""
    port, handle = gcs_sim
    received: list = []  # (message, FTP opcode or None) as the simulator handles them
    for kind in ("FILE_TRANSFER_PROTOCOL", "PARAM_REQUEST_LIST"):
        def record(core, link, msg, _kind=kind, _handler=protocol._HANDLERS[kind]):
            received.append((_kind, msg.payload[3] if _kind == "FILE_TRANSFER_PROTOCOL" else None))
            return _handler(core, link, msg)
        monkeypatch.setitem(protocol._HANDLERS, kind, record)
    cmd = [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}", "--nowait",
           f"--state-basedir={tmp_path}", "--source-system=250"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.PIPE, text=True, cwd=tmp_path)
    lines: list = []
    threading.Thread(target=lambda: [lines.append(line) for line in p.stdout], daemon=True).start()

    def seen(text):
        return next((line for line in lines if text in line), None)

    try:
        got = _wait(lambda: seen("parameters"), 30.0)
        assert got and "Received" in got and "(ftp)" not in got, lines
        assert int(got.split()[1]) == len(handle.simulator.core.params)
        first_list = [k for k, _ in received].index("PARAM_REQUEST_LIST")
        opens = [op for k, op in received[:first_list] if k == "FILE_TRANSFER_PROTOCOL" and op == protocol.FTP_OPEN_RO]
        assert opens == [protocol.FTP_OPEN_RO], received  # one open, answered: no retransmission, no timeout
        assert not seen("FTP: request timed out")
        p.stdin.write("long DO_SET_MODE 1 4 6\n")  # custom mode AUTO.LAND
        p.stdin.flush()
        assert _wait(lambda: handle.snapshot().mode == "AUTO.LAND", 10.0)
        p.stdin.write("arm throttle\n")
        p.stdin.flush()
        assert _wait(lambda: handle.snapshot().armed, 10.0), lines
        p.stdin.write("disarm\n")
        p.stdin.flush()
        assert _wait(lambda: not handle.snapshot().armed, 10.0)
    finally:
        p.kill()
        p.wait(10)


def test_pymavlink_mavutil_reads_the_px4_streams_and_arms(gcs_sim):
    from pymavlink import mavutil

    port, handle = gcs_sim
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250)
    try:
        hb = conn.wait_heartbeat(timeout=10)
        assert hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        seen = {}
        end = time.monotonic() + 4.0
        while time.monotonic() < end and len(seen) < 8:
            msg = conn.recv_match(type=["ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "VFR_HUD", "ALTITUDE", "SYS_STATUS",
                                        "HOME_POSITION", "BATTERY_STATUS"], blocking=True, timeout=0.5)
            if msg is not None:
                seen[msg.get_type()] = msg
        assert len(seen) == 8, sorted(seen)
        assert seen["GLOBAL_POSITION_INT"].lat == round(HOME["lat_deg"] * 1e7) and seen["GPS_RAW_INT"].fix_type == 3
        assert seen["ALTITUDE"].altitude_amsl == pytest.approx(HOME["alt_m"])
        hud = seen["VFR_HUD"]  # on the ground, disarmed; no airspeed sensor: NaN, as PX4 sends it
        assert math.isnan(hud.airspeed) and hud.groundspeed < 0.01 and hud.throttle == 0 and hud.alt == pytest.approx(HOME["alt_m"])
        att = seen["ATTITUDE"]
        assert all(math.isfinite(x) and abs(x) < 1e-6 for x in (att.roll, att.pitch, att.yaw))  # standing level, facing north
        st = seen["SYS_STATUS"]
        assert st.onboard_control_sensors_health & mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
        assert not st.onboard_control_sensors_present & mavutil.mavlink.MAV_SYS_STATUS_GEOFENCE
        assert abs(st.voltage_battery - 4 * seen["BATTERY_STATUS"].voltages[0]) <= 4  # the pack = 4 cells (mV)
        # the parameter protocol and FTP answered at once
        conn.mav.file_transfer_protocol_send(0, 1, 1, list(b"\x00\x00\x00\x04\x00\x00\x00\x00" + bytes(243)))
        nak = conn.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=2.0)
        assert nak is not None and nak.payload[3] == 129 and nak.payload[5] == 4 and list(nak.payload[12:14]) == [2, 2]
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3.0)
        assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        hb = conn.recv_match(type="HEARTBEAT", condition="HEARTBEAT.base_mode & 128", blocking=True, timeout=3.0)
        assert hb is not None and decode_custom_mode(hb.custom_mode) == (4, 3)
    finally:
        conn.close()
