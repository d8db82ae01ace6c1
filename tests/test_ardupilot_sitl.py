"""The ardupilot profile over real UDP on 127.0.0.1, lockstep (every time below is simulated), with
the files `fc-setup --fc ardupilot` writes for the deployment: the parameter file loaded into a
vehicle that starts from ArduPilot's defaults, the frame script and the bridge on its SD card,
run in the real Lua 5.4 interpreter. The bytes the service sends reach the bridge's decoder as
ArduPilot hands them to scripts, and the bridge's overrides are what the motors get.

* our service's handshake against the profile (GUIDED by DO_SET_MODE, arming, NAV_TAKEOFF
  flown by ArduPilot's controller, the bridge engaging only in the air, the mission, the forced
  disarm) and the paper mission tracked as on px4-1.13's per-motor path;
* the stop paths: `hexa-offboard run` SIGKILLed in flight -> the bridge's LAND hand-back and
  ArduPilot's own 6-DoF controller lands it; the bridge stopped by ArduPilot mid-flight -> its
  overrides lapse into GUIDED's hold without a mode change, and only ArduPilot's GCS failsafe
  (FS_GCS_ENABLE 5, the parameter file's) lands it once the ground station's heartbeats stop.
"""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from hexa_offboard.config import load_deployment
from hexa_offboard.fc_setup import ardupilot as fc
from hexa_offboard.flightlog import flight_metrics
from hexa_offboard.service import Mode
from sim import SimulatorThread
from sim.client import MavClient, loopback_config
from px4_helpers import roll_pitch_deg
from sitl_helpers import ROOT, STEP, active, deployment_dict, fly, flight_log_of, write_deployment

pytestmark = pytest.mark.slow

SHORT_PAPER = {
    "takeoff": {"height_m": 1.0, "duration_s": 1.0},
    "trajectory": {"type": "paper", "duration_s": 6.0, "ramp_s": 1.5, "radius_m": 0.5, "omega_rad_s": 0.8},
    "land": {"stop_s": 0.5, "level_s": 0.5, "speed_m_s": 0.6, "settle_s": 0.5},
}
HOVER = {"takeoff": {"height_m": 1.5, "duration_s": 1.0}, "trajectory": {"type": "hover", "duration_s": 60.0}, "land": {"speed_m_s": 0.6}}
# the service's sections as config/ardupilot_sitl.yaml has them (the bridge takes #139 from 1/191)
ARDUPILOT = {"link": {"system_id": 1, "component_id": 191, "fc_system_id": 1, "fc_component_id": 1},
             "telemetry": {"source": "attitude_position", "rate_hz": 250}, "control": {"output": "motors"}}
# the bridge's refusal counters (docs/ardupilot.md "The bridge: what it accepts")
REFUSALS = ("foreign", "target", "malformed", "nonfinite", "range", "replay", "stale", "disarmed", "mode", "latched", "landed")
NO_RC = {"FS_THR_ENABLE": 0}  # the simulated vehicle has no RC receiver (ArduPilot refuses to arm with the RC failsafe on)


def _data(connection, mission, **sections):
    d = deployment_dict(connection, mission=mission, **ARDUPILOT)
    for name, value in sections.items():
        d.setdefault(name, {}).update(value)
    return d


def _sd_card(tmp_path, data):
    """fc-setup's files for this deployment: (deployment path, params file, scripts folder)."""
    path = write_deployment(tmp_path, data)
    fc.write_files(load_deployment(path), tmp_path / "sd")
    return path, str(tmp_path / "sd" / "hexa_offboard.param"), str(tmp_path / "sd" / "scripts")


def _sim(params_file, scripts, **keys):
    keys.setdefault("params", dict(NO_RC))
    return SimulatorThread(loopback_config(None, lockstep_step=STEP, autopilot="ardupilot", airframe_params=False,
                                           params_file=params_file, ardupilot_scripts=scripts, **keys))


def _tick_until_disarmed(sim, seconds=30.0):
    """Nobody streams: lockstep time moves on by TIMESYNC-only datagrams until ArduPilot has
    disarmed; the largest descent speed in the air."""
    client = MavClient()
    client.connect(sim.addresses["companion"])
    vz_max = 0.0
    for _ in range(int(seconds / STEP)):
        assert client.step()  # the simulator answers only its first sender (the service): the step marker comes to any
        s = sim.snapshot()
        if not s.landed:
            vz_max = max(vz_max, float(s.velocity[2]))
        if not s.armed:
            break
    client.close()
    return vz_max


def _bridge(sim):
    return sim.snapshot().autopilot["bridge"]


def test_the_service_flies_the_mission_through_the_bridge_after_ardupilots_own_takeoff(tmp_path):
    data = _data("udpout:127.0.0.1:9", SHORT_PAPER)
    _, params_file, scripts = _sd_card(tmp_path, data)
    seen = []  # (service mode, simulator snapshot) at each of the service's ticks

    async def watch(service):
        def record():
            if service.machine is not None:
                seen.append((service.machine.mode, sim.snapshot()))
            return False

        await service.clock.when(record)

    with _sim(params_file, scripts) as sim:
        port = sim.addresses["companion"][1]
        data["link"]["connection"] = f"udpout:127.0.0.1:{port}"
        service, code, _ = fly(tmp_path, data, watch)
        final = sim.snapshot()
    assert code == 0 and service.machine.mode == Mode.DONE, (service.machine.reason, service.summary_data["verdict"])
    assert final.landed and not final.armed and final.max_touchdown_speed < 1.0
    bridge = final.autopilot["bridge"]
    # every packet the service sent in the air was taken; none refused (the service's bytes are the bridge's)
    assert bridge["accepted"] > 6.0 / STEP and bridge["handbacks"] == 0
    refused = {k: bridge[k] for k in REFUSALS if k != "landed"}
    assert not any(refused.values()), refused
    assert not final.autopilot["script_errors"]
    # the handshake as the profile saw it: GUIDED, armed, ArduPilot's take-off (its own
    # controller: the bridge refuses while ArduPilot believes it is landed), then the bridge
    modes = [(m, s.mode, s.armed, s.autopilot.get("bridge", {}).get("state")) for m, s in seen]
    takeoff = [s for m, s in seen if m == Mode.TAKEOFF]
    assert takeoff and all(s.mode == "GUIDED" and s.armed and s.autopilot.get("bridge", {}).get("state") != "ACTIVE" for s in takeoff)
    assert min(s.position[2] for s in takeoff) < -0.9  # NAV_TAKEOFF climbed to the mission's 1.0 m
    flying = [s for m, s in seen if m == Mode.ACTIVE]
    assert flying and all(s.mode == "GUIDED" and s.autopilot.get("bridge", {}).get("state") == "ACTIVE" for s in flying), modes[-5:]
    m = flight_metrics(flight_log_of(service))
    assert m["tracked_ticks"] > 5.0 / STEP and m["saturated_fraction"] == 0.0
    # per-motor: the paper's attitude, not PX4's lag (6 deg RMS on px4-1.14); the ~2 deg left is the
    # rotors' aerodynamic damping the controller does not model, on the tumbling reference
    # (docs/simulator.md "Physics"; the px4-1.13 per-motor mission is judged the same way)
    assert m["position_rms_m"] < 0.05 and m["attitude_rms_deg"] < 3.0


def test_killed_service_hands_back_to_land_and_ardupilot_lands_it_softly(tmp_path):
    """`hexa-offboard run` SIGKILLed hovering at 1.5 m: the bridge keeps the last command for
    loss_ms, switches to LAND while it still holds, ends its overrides, and ArduPilot's own
    6-DoF controller (AC_PosControl -> AC_AttitudeControl_Multi_6DoF -> the frame script's mixer)
    lands the vehicle where it was, level, and LAND disarms it."""
    path, params_file, scripts = _sd_card(tmp_path, _data("udpout:127.0.0.1:9", HOVER))
    with _sim(params_file, scripts) as sim:
        port = sim.addresses["companion"][1]
        env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""), PYTHONUNBUFFERED="1")
        cmd = [sys.executable, "-m", "hexa_offboard", "run", "--config", path, "--connection", f"udpout:127.0.0.1:{port}",
               "--lockstep", "--log-dir", str(tmp_path / "logs")]
        run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        for line in run.stdout:
            if "-> ACTIVE" in line:
                break
        t_active = sim.snapshot().time
        while sim.snapshot().time < t_active + 2.0:  # simulated time: hovering on the bridge
            assert run.poll() is None, run.stdout.read()
            time.sleep(0.005)
        run.kill()
        run.communicate(timeout=30)
        killed = sim.snapshot()
        assert killed.armed and killed.mode == "GUIDED" and killed.position[2] < -1.2
        assert killed.autopilot["bridge"]["state"] == "ACTIVE"
        # nobody streams any more: move lockstep time on with TIMESYNC-only datagrams
        client = MavClient()
        client.connect(sim.addresses["companion"])
        tilt, vz_max, modes, t_land = 0.0, 0.0, [], None
        for _ in range(int(30.0 / STEP)):
            assert client.step()  # the simulator answers only its first sender (the service): the step marker comes to any
            s = sim.snapshot()
            if s.mode == "LAND" and t_land is None:
                t_land = s.time
            modes.append(s.mode)
            if not s.landed:
                tilt = max(tilt, *map(abs, roll_pitch_deg(s.R)))
                vz_max = max(vz_max, float(s.velocity[2]))
            if not s.armed:
                break
        client.close()
        final = sim.snapshot()
    assert run.returncode == -signal.SIGKILL
    assert t_land is not None and t_land - killed.time < 0.2  # loss_ms 100 after the last packet
    assert set(modes) <= {"GUIDED", "LAND"} and final.landed and not final.armed
    assert final.autopilot["bridge"]["handbacks"] == 1 and final.autopilot["bridge"]["state"] != "ACTIVE"
    assert final.max_touchdown_speed < 1.0 and vz_max < 1.0 and tilt < 5.0
    np.testing.assert_allclose(final.position[:2], killed.position[:2], atol=0.3)  # landed where it was


def test_bridge_stopped_by_ardupilot_lapses_into_guided_hold_and_the_gcs_failsafe_lands(tmp_path):
    """The unsafe hand-back docs/ardupilot.md warns of: the bridge dies (here: its instruction
    budget, SCR_VM_I_COUNT, cut to below one run while flying), so nobody changes the mode: the
    overrides lapse after timeout_ms into GUIDED's controller, which holds its own take-off
    target, and nothing lands the vehicle until ArduPilot's GCS failsafe does: FS_GCS_ENABLE 5
    (Land) once SYSID_MYGCS's heartbeats have stopped for FS_GCS_TIMEOUT (events.cpp
    failsafe_gcs_check; the companion, 1/191, is not the GCS and never counts)."""
    data = _data("udpout:127.0.0.1:9", HOVER)
    _, params_file, scripts = _sd_card(tmp_path, data)
    gcs = MavClient()  # the ground station: 255/190, a heartbeat a second
    marks = {}

    with _sim(params_file, scripts) as sim:
        ap = sim.simulator.core.autopilot
        assert ap.params["FS_GCS_ENABLE"] == 5 and ap.params["SYSID_MYGCS"] == 255

        async def scenario(service):
            await service.clock.when(active(service))
            await service.clock.until(service.clock.now() + 1.0)
            assert _bridge(sim)["state"] == "ACTIVE"
            # the GCS is seen, then the bridge dies mid-flight: ArduPilot stops the script
            gcs.connect(sim.addresses["gcs"])
            gcs.send(gcs.mav.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(gcs.mav))
            await service.clock.until(service.clock.now() + 0.1)
            ap.scripting.vm_i_count = 1000  # below the ~1,600 instructions of a run with a packet
            marks["cut"] = sim.snapshot()
            await service.clock.when(lambda: sim.snapshot().autopilot["script_errors"])
            marks["stopped"] = sim.snapshot()
            await service.clock.until(service.clock.now() + 1.0)
            marks["held"] = sim.snapshot()
            await service.clock.when(lambda: sim.snapshot().mode == "LAND")
            marks["land"] = sim.snapshot()

        port = sim.addresses["companion"][1]
        data["handshake"] = {"auto_offboard": True, "auto_arm": True}
        data["link"]["connection"] = f"udpout:127.0.0.1:{port}"
        data["mission"]["trajectory"]["duration_s"] = 15.0
        service, code, _ = fly(tmp_path, data, scenario)
        # the service saw ArduPilot's failsafe take the vehicle (LAND is not its mode) and ended;
        # move lockstep time on with TIMESYNC-only datagrams while ArduPilot lands
        vz_max = _tick_until_disarmed(sim)
        final = sim.snapshot()
    gcs.close()
    stopped, held, land = marks["stopped"], marks["held"], marks["land"]
    assert stopped.autopilot["script_errors"] and stopped.mode == "GUIDED"
    assert held.mode == "GUIDED" and held.armed and not held.landed and held.position[2] < -0.8  # GUIDED holds
    assert not ap.scripting.active_overrides(held.time * 1000.0)
    # the GCS failsafe: FS_GCS_TIMEOUT after the one heartbeat, not before
    timeout = float(ap.params["FS_GCS_TIMEOUT"])
    assert timeout - 0.2 <= land.time - marks["cut"].time <= timeout + 0.3  # checked at 10 Hz
    assert service.machine.mode != Mode.DONE  # the companion did not land it
    assert final.landed and not final.armed and final.max_touchdown_speed < 1.0 and vz_max < 1.0


def test_pilot_mode_change_releases_the_bridge_and_the_service_stops_commanding(tmp_path):
    """A ground station (255/190) switches to LOITER while the service flies: the bridge ends its
    overrides at its next run without a mode change of its own, the service sees the heartbeat out
    of GUIDED (PILOT_TAKEOVER) and stops, and ArduPilot's LOITER (mode_loiter.cpp: its init takes
    the present position) holds the vehicle until the GCS lands it (NAV_LAND)."""
    data = _data("udpout:127.0.0.1:9", HOVER)
    _, params_file, scripts = _sd_card(tmp_path, data)
    gcs = MavClient()
    marks = {}
    with _sim(params_file, scripts) as sim:
        ap = sim.simulator.core.autopilot
        gcs.connect(sim.addresses["gcs"])

        async def scenario(service):
            await service.clock.when(active(service))
            await service.clock.until(service.clock.now() + 1.0)
            marks["before"] = sim.snapshot()
            gcs.command_long(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5)
            await service.clock.when(lambda: sim.snapshot().mode == "LOITER")
            marks["loiter"] = sim.snapshot()
            await service.clock.until(service.clock.now() + 0.02)
            marks["released"] = (sim.snapshot(), dict(ap.scripting.active_overrides(sim.snapshot().time * 1000.0)))

        port = sim.addresses["companion"][1]
        data["link"]["connection"] = f"udpout:127.0.0.1:{port}"
        service, code, _ = fly(tmp_path, data, scenario)
        assert service.machine.mode == Mode.PILOT_TAKEOVER, service.machine.reason
        # the service has stopped; time moves on with TIMESYNC-only datagrams: LOITER holds
        client = MavClient()
        client.connect(sim.addresses["companion"])
        for _ in range(int(2.0 / STEP)):
            assert client.step()  # the simulator answers only its first sender (the service): the step marker comes to any
        held = sim.snapshot()
        gcs.command_long(mav.MAV_CMD_NAV_LAND)
        client.close()
        vz_max = _tick_until_disarmed(sim)
        final = sim.snapshot()
    gcs.close()
    before, loiter = marks["before"], marks["loiter"]
    released, overrides = marks["released"]
    assert before.autopilot["bridge"]["state"] == "ACTIVE" and before.mode == "GUIDED"
    assert released.autopilot["bridge"]["state"] != "ACTIVE" and not overrides
    assert released.autopilot["bridge"]["handbacks"] == 0 and released.autopilot["mode_changes"] == 0  # it did not fight the pilot
    assert held.mode == "LOITER" and held.armed and not held.landed
    np.testing.assert_allclose(held.position, loiter.position, atol=0.1)  # LOITER held where it began
    assert final.landed and not final.armed and final.max_touchdown_speed < 1.0 and vz_max < 1.0
