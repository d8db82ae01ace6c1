"""The px4-1.14 profile over real UDP on 127.0.0.1, lockstep (every time below is simulated):

* an outside pymavlink client (not our service) that packs SET_ATTITUDE_TARGET with thrust_body
  itself: OFFBOARD, arming, a level vehicle accelerating sideways on x/y thrust, a soft landing
  when it stops streaming; a #139 stream gets no OFFBOARD; DO_SET_ACTUATOR moves no motor;
* our service with control.output attitude_thrust: the mission, side by side with the per-motor
  flight on px4-1.13; a lateral step of the reference at level attitude (side force, no tilt);
* the fc-setup file loaded into a vehicle that starts from PX4's defaults: it flies, and the
  service killed in flight (SIGKILL) is landed level and softly by the simulated PX4.
(The px4-1.13 failsafe's crash: tests/test_sim_flight.py.)
"""

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from hexa_offboard.config import load_deployment
from hexa_offboard.fc_setup import px4 as fc_px4
from hexa_offboard.flightlog import flight_metrics
from hexa_offboard.service import Mode
from sim import SimulatorThread
from sim.autopilots.px4_common import decode_custom_mode
from sim.client import MavClient, loopback_config
from px4_helpers import pack_attitude_target, roll_pitch_deg
from sitl_helpers import ROOT, STEP, active, deployment_dict, fly, flight_log_of, write_deployment

pytestmark = pytest.mark.slow

CLIENT_STEP = 0.01
FAST_STREAMS = {"HEARTBEAT": 4.0, "ATTITUDE_QUATERNION": 250.0, "LOCAL_POSITION_NED": 250.0}
LAND_ON_LOSS = {"COM_OBL_RC_ACT": 4}  # what fc-setup writes; PX4's default (Position) hovers without RC
ATTITUDE_THRUST = {"output": "attitude_thrust"}
SHORT_PAPER = {
    "takeoff": {"height_m": 0.8, "duration_s": 1.0},
    "trajectory": {"type": "paper", "duration_s": 4.0, "ramp_s": 1.0, "radius_m": 0.5, "omega_rad_s": 0.8},
    "land": {"stop_s": 0.5, "level_s": 0.5, "speed_m_s": 1.0, "settle_s": 0.5},
}


# ---------------------------------------------------------------------------- an outside client


@pytest.fixture
def client_sim():
    client = MavClient()
    handle = SimulatorThread(loopback_config(client.port, lockstep_step=CLIENT_STEP, autopilot="px4-1.14", params=LAND_ON_LOSS)).start()
    client.connect(handle.addresses["companion"])
    yield client, handle
    handle.stop()
    client.close()


def _att(client, thrust, q=(1.0, 0.0, 0.0, 0.0)):
    return pack_attitude_target(client.mav, 0, q, thrust)


def _stream(client, seconds, frame=None):
    t = math.nan
    for _ in range(int(round(seconds / CLIENT_STEP))):
        t = client.tick(*(() if frame is None else (frame(),)))
    return t


def _command(client, cmd, *params, frame=None):
    client.command_long(cmd, *params)
    extra = () if frame is None else (frame(),)
    return client.wait_for("COMMAND_ACK", lambda m: m.command == cmd, tick=lambda: client.tick(*extra)).result


def test_an_outside_client_flies_offboard_sideways_level_and_is_landed_softly_when_it_stops(client_sim):
    client, handle = client_sim
    client.send(client.mav.param_request_read_encode(1, 1, b"MPC_THR_HOVER", -1))
    hover = client.wait_for("PARAM_VALUE", tick=client.tick).param_value
    client.command_long(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    v = client.wait_for("AUTOPILOT_VERSION", tick=client.tick).flight_sw_version
    assert (v >> 24, (v >> 16) & 0xFF) == (1, 14)
    idle = lambda: _att(client, (0.0, 0.0, 0.0))  # noqa: E731
    _stream(client, 0.3, idle)
    assert _command(client, mav.MAV_CMD_DO_SET_MODE, 1, 6, frame=idle) == mav.MAV_RESULT_ACCEPTED
    assert _command(client, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, frame=idle) == mav.MAV_RESULT_ACCEPTED
    hb = client.wait_for("HEARTBEAT", tick=lambda: client.tick(idle()))
    assert decode_custom_mode(hb.custom_mode) == (6, 0) and hb.base_mode == 145  # custom | stabilize | armed
    _stream(client, 1.0, lambda: _att(client, (0.0, 0.0, -1.15 * hover)))  # climb
    _stream(client, 0.3, lambda: _att(client, (0.0, 0.0, -hover)))
    before = handle.snapshot()
    assert before.position[2] < -0.3 and not before.landed
    client.clear()
    _stream(client, 1.0, lambda: _att(client, (0.0, 0.04, -hover)))  # a push to the right, level
    after = handle.snapshot()
    assert after.velocity[1] - before.velocity[1] > 0.5 and abs(after.velocity[0]) < 0.05
    tilts = [max(map(abs, roll_pitch_deg(_rot(m)))) for m in client.of("ATTITUDE_QUATERNION")]
    assert tilts and max(tilts) < 1.0  # the side force came with no tilt
    # it stops streaming: COM_OF_LOSS_T, then Land with PX4's own position controller, disarm
    client.clear()
    t_last = client.tick()
    fs = client.wait_for("STATUSTEXT", lambda m: "Failsafe" in m.text, tick=client.tick, timeout=30)
    assert fs.severity <= mav.MAV_SEVERITY_CRITICAL and client.tick() - t_last >= 1.0
    hb = client.wait_for("HEARTBEAT", tick=client.tick)
    assert decode_custom_mode(hb.custom_mode) == (4, 6) and hb.base_mode == 157 and hb.system_status == mav.MAV_STATE_CRITICAL
    client.wait_for("STATUSTEXT", lambda m: "Landing detected, disarmed" in m.text, tick=client.tick, timeout=60)
    snap = handle.snapshot()
    assert snap.landed and not snap.armed and 0.0 < snap.max_touchdown_speed < 1.0
    descent = [m for m in client.of("LOCAL_POSITION_NED") if m.z < -0.05]
    assert max(m.vz for m in descent[len(descent) // 2:]) < 0.9  # MPC_LAND_SPEED 0.7 near the ground


def _rot(m):
    from hexa_offboard.se3 import quat_to_rot

    return quat_to_rot((m.q1, m.q2, m.q3, m.q4))


def test_a_139_stream_gets_no_offboard_and_do_set_actuator_moves_no_motor(client_sim):
    client, handle = client_sim
    c139 = lambda: client.actuator_target([0.6] * 6)  # noqa: E731
    _stream(client, 0.5, c139)
    # disarmed, the switch itself is accepted (PX4 always allows it), but arming is not
    assert _command(client, mav.MAV_CMD_DO_SET_MODE, 1, 6, frame=c139) == mav.MAV_RESULT_ACCEPTED
    assert _command(client, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, frame=c139) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("No offboard signal" in m.text for m in client.of("STATUSTEXT"))
    # armed in Hold on the ground, the #139 stream still does not make OFFBOARD available
    assert _command(client, mav.MAV_CMD_DO_SET_MODE, 1, 4, 3, frame=c139) == mav.MAV_RESULT_ACCEPTED
    assert _command(client, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, frame=c139) == mav.MAV_RESULT_ACCEPTED
    assert _command(client, mav.MAV_CMD_DO_SET_MODE, 1, 6, frame=c139) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    sa = lambda: client.mav.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_ACTUATOR, 0, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0)  # noqa: E731
    _stream(client, 1.0, sa)
    snap = handle.snapshot()
    assert snap.landed and snap.armed and np.all(np.abs(np.nan_to_num(snap.commands)) < 0.05)
    core = handle.simulator.core
    assert core.autopilot.counts["ignored_139"] >= 50 and core.autopilot.actuator_set == pytest.approx([0.9] * 6)


# ---------------------------------------------------------------------------- our service


def _sim(**keys):
    keys.setdefault("streams", FAST_STREAMS)
    return SimulatorThread(loopback_config(None, lockstep_step=STEP, **keys))


UNLED = dict(ATTITUDE_THRUST, attitude_thrust={"lead": False})


def _fly_missions(tmp_path, mission, runs):
    """`mission` flown once per (name, autopilot, control, verdict): per-motor #139 on px4-1.13,
    attitude + 3-D thrust on px4-1.14; {name: (exit code, verdict, metrics, truth)}."""
    out = {}
    for name, fc, control, verdict in runs:
        (tmp_path / name).mkdir()
        with _sim(autopilot=fc, params=LAND_ON_LOSS if fc == "px4-1.14" else {}) as sim:
            port = sim.addresses["companion"][1]
            data = deployment_dict(f"udpout:127.0.0.1:{port}", mission=mission, control=control, **({"verdict": verdict} if verdict else {}))
            service, code, _ = fly(tmp_path / name, data)
            truth = sim.snapshot()
        assert service.machine.mode == Mode.DONE, (name, service.machine.reason)
        out[name] = (code, service.summary_data["verdict"], flight_metrics(flight_log_of(service)), truth)
    return out


def test_the_mission_on_attitude_thrust_tracks_like_the_per_motor_flight(tmp_path):
    """The paper's path with a tenth of its tumbling (attitude_scale 0.1, up to 18 deg of attitude
    reference): both outputs track it within the default verdict."""
    gentle = {**SHORT_PAPER, "trajectory": {**SHORT_PAPER["trajectory"], "attitude_scale": 0.1}}
    r = _fly_missions(tmp_path, gentle, (("motors", "px4-1.13", {}, None), ("attitude_thrust", "px4-1.14", ATTITUDE_THRUST, None)))
    for name, (code, verdict, _, truth) in r.items():
        assert code == 0 and verdict["ok"] and truth.landed and not truth.armed and truth.crash is None, (name, verdict)
    m, a = r["motors"][2], r["attitude_thrust"][2]
    assert a["tracked_ticks"] > 3.0 / STEP and a["saturated_fraction"] == 0.0
    assert a["position_rms_m"] < 1.5 * max(m["position_rms_m"], 0.01) and a["position_rms_m"] < 0.05
    assert m["attitude_rms_deg"] < 1.0 and a["attitude_rms_deg"] < 10.0


def test_the_paper_tumbling_on_attitude_thrust_is_led_but_not_ok_with_weak_reverse_thrust(tmp_path):
    """The paper's whole tumbling reference (up to 4.9 rad/s). Per-motor, the service's allocator
    knows the A2807's reverse thrust is 0.6 of its forward (config/airframes/tilted_hex_1p5kg.yaml)
    and flies it. On attitude + 3-D thrust PX4 tracks the attitude with its P law alone (the
    attitude branch of SET_ATTITUDE_TARGET takes no roll/pitch rate feed-forward), so a setpoint
    that is just the reference lags by about omega / MC_ROLL_P: measured 27 deg RMS, 55 peak; led
    by omega_D / P (autopilots.px4.attitude_lead, the default) 5.8 deg RMS, 14 peak. The position
    is another matter: PX4's allocator has no reverse-thrust figure (CA_ROTORn_CT is one for both
    directions), every reversing rotor gives 0.6 of what it allocated, and the flight saturates
    (22 % of ticks) and drifts 2.2 m, judged not ok led or not (with the old symmetric +-12 N
    rotors, on main before the physics, it tracked to < 5 cm)."""
    r = _fly_missions(tmp_path, SHORT_PAPER, (
        ("motors", "px4-1.13", {}, None),
        ("attitude_thrust", "px4-1.14", ATTITUDE_THRUST, {"max_attitude_error_deg": 90.0}),
        ("unled", "px4-1.14", UNLED, {"max_attitude_error_deg": 90.0}),
    ))
    code, verdict, m, truth = r["motors"]
    # (~2 deg RMS: the rotors' aerodynamic damping the service does not model, as in test_sitl.py)
    assert code == 0 and verdict["ok"] and m["attitude_rms_deg"] < 2.5 and m["position_rms_m"] < 0.05, verdict
    assert truth.landed and not truth.armed and truth.crash is None
    (_, _, a, _), (_, _, u, _) = r["attitude_thrust"], r["unled"]
    assert a["attitude_rms_deg"] < 8.0 and u["attitude_rms_deg"] > 15.0  # the lead takes out PX4's P-law lag
    for name in ("attitude_thrust", "unled"):
        code, verdict, metrics, _ = r[name]
        assert code != 0 and not verdict["ok"] and any("position error" in why for why in verdict["reasons"]), (name, verdict)
        assert metrics["saturated_fraction"] > 0.05, name


def test_a_lateral_step_of_the_reference_moves_the_vehicle_sideways_without_tilting_it(tmp_path):
    mission = {
        "takeoff": {"height_m": 1.0, "duration_s": 1.5},
        "trajectory": {"type": "waypoints", "points": [{"position_m": [0.0, 1.0, -1.0], "transit_s": 0.5, "hold_s": 2.0}]},
        "land": {"stop_s": 0.5, "level_s": 0.5, "speed_m_s": 1.0, "settle_s": 0.5},
    }
    marks = {}

    async def mark(service):
        marks["active"] = await service.clock.when(active(service))

    with _sim(autopilot="px4-1.14", params=LAND_ON_LOSS) as sim:
        port = sim.addresses["companion"][1]
        service, code, _ = fly(tmp_path, deployment_dict(f"udpout:127.0.0.1:{port}", mission=mission, control=ATTITUDE_THRUST), mark)
    assert code == 0 and service.machine.mode == Mode.DONE, service.machine.reason
    log = flight_log_of(service)
    t = log["t_s"] + service.t0
    step = (t >= marks["active"]) & (t <= marks["active"] + 2.5)
    east = log["p_e_m"][step]
    assert east[-1] - east[0] > 0.8  # a metre to the right
    q = np.stack([log[f"q_{a}"][step] for a in "wxyz"], axis=1)
    roll = np.degrees(np.arctan2(2 * (q[:, 0] * q[:, 1] + q[:, 2] * q[:, 3]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)))
    pitch = np.degrees(np.arcsin(np.clip(2 * (q[:, 0] * q[:, 2] - q[:, 3] * q[:, 1]), -1, 1)))
    assert np.nanmax(np.abs(roll)) < 2.0 and np.nanmax(np.abs(pitch)) < 2.0  # it slid, level
    v_e = np.gradient(east, t[step])
    assert np.nanmax(v_e) > 1.0  # and fast: a multirotor would have had to roll to do this


# ---------------------------------------------------------------------------- fc-setup + kill


def test_the_fc_setup_file_flies_and_the_killed_service_is_landed_level_and_softly(tmp_path):
    """The simulated PX4 starts from PX4's defaults (CA_ROTOR_COUNT 0: no motors) and gets its
    airframe only from the generated px4.params (COM_OF_LOSS_T 0.5, COM_OBL_RC_ACT Land).
    `hexa-offboard run` is SIGKILLed hovering at 1.5 m; the simulated PX4 lands it."""
    mission = {"takeoff": {"height_m": 1.5, "duration_s": 2.0}, "trajectory": {"type": "hover", "duration_s": 30.0},
               "land": {"speed_m_s": 1.0}}
    path = write_deployment(tmp_path, deployment_dict("udpout:127.0.0.1:9", mission=mission, control=ATTITUDE_THRUST))
    written = fc_px4.write_files(load_deployment(path), tmp_path / "fc")
    params_file = str(tmp_path / "fc" / "px4.params")
    assert params_file in written
    with _sim(autopilot="px4-1.14", airframe_params=False, params={"CA_METHOD": 0}) as bare:
        assert bare.simulator.core.params["CA_ROTOR_COUNT"] == 0  # PX4's default: nothing to fly with
    with _sim(autopilot="px4-1.14", airframe_params=False, params_file=params_file) as sim:
        p = sim.simulator.core.params
        assert p["CA_ROTOR_COUNT"] == 6 and p["COM_OF_LOSS_T"] == 0.5 and p["COM_OBL_RC_ACT"] == 4 and p["CA_METHOD"] == 0
        port = sim.addresses["companion"][1]
        env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""), PYTHONUNBUFFERED="1")
        cmd = [sys.executable, "-m", "hexa_offboard", "run", "--config", path, "--connection", f"udpout:127.0.0.1:{port}",
               "--lockstep", "--log-dir", str(tmp_path / "logs")]
        run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        for line in run.stdout:
            if "-> ACTIVE" in line:
                break
        t_active = sim.snapshot().time
        while sim.snapshot().time < t_active + 3.0:  # simulated time: take-off (2 s) done, hovering
            assert run.poll() is None, run.stdout.read()
            time.sleep(0.005)
        run.kill()
        run.communicate(timeout=30)
        killed = sim.snapshot()
        assert killed.armed and killed.mode == "OFFBOARD" and killed.position[2] < -1.2
        # nobody streams any more: move lockstep time on with TIMESYNC-only datagrams
        client = MavClient()
        client.connect(sim.addresses["companion"])
        tilt, modes = 0.0, set()
        for _ in range(int(20.0 / STEP)):
            assert client.step()  # the simulator's partner is the dead service: only the step marker comes back
            s = sim.snapshot()
            modes.add(s.mode)
            if not s.landed:
                tilt = max(tilt, *map(abs, roll_pitch_deg(s.R)))
            if not s.armed:
                break
        client.close()
        final = sim.snapshot()
    assert run.returncode == -signal.SIGKILL
    assert "AUTO.LAND" in modes and final.landed and not final.armed
    assert final.max_touchdown_speed < 1.0 and tilt < 5.0
    np.testing.assert_allclose(final.position[:2], killed.position[:2], atol=0.3)  # landed where it was
