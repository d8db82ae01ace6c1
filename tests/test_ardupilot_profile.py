"""The simulator's `ardupilot` profile driven like an outside MAVLink client would (SimCore, no
sockets): identity, streams, modes, arming, GUIDED take-off, LAND, DISARM_DELAY, the GCS
failsafe, and the generated bridge's overrides on the motors with their hand-back, including the
hazards ardupilot-facts.md names (landed means zero outputs; ArduPilot's controller state at
hand-back is its own stale one). Every time is simulated."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from hexa_offboard.autopilots import decode_version
from hexa_offboard.config import load_deployment
from hexa_offboard.fc_setup import ardupilot as fc
from hexa_offboard.mavlink.codec import Encoder
from px4_helpers import CoreClient, truth
from sim.params import read_params_file

GUIDED, LOITER, LAND = 4, 5, 9
NO_RC = {"FS_THR_ENABLE": 0}  # the simulated vehicle has no RC receiver


class ApClient(CoreClient):
    """A GCS (255/190) and the companion (1/191, the service's own encoder) on one SimCore."""

    def __init__(self, **simulator):
        simulator.setdefault("autopilot", "ardupilot")
        params = dict(NO_RC)
        params.update(simulator.pop("params", {}))
        super().__init__(params=params, **simulator)
        self.companion = Encoder(mav.MAVLink(None, srcSystem=1, srcComponent=191), 1, 1)
        self.run(0.1)  # the scripts' first run: the frame script builds the mixer

    def heartbeats(self):
        return [m for m in self.received_all if m.get_type() == "HEARTBEAT"]

    def _collect(self):
        out = super()._collect()
        self.received_all = getattr(self, "received_all", []) + out
        return out

    def motors(self, cmds):
        return self.companion.actuators(int(self.t * 1e6) + 1, cmds)

    def takeoff(self, height=1.5, seconds=6.0):
        assert self.command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED) == mav.MAV_RESULT_ACCEPTED
        assert self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        assert self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height) == mav.MAV_RESULT_ACCEPTED
        self.run(seconds)


def hover_commands(c):
    """The per-motor commands that hold the weight (the service's allocation of m g up)."""
    from hexa_offboard.motors import MotorMap

    af = c.core.vehicle.airframe
    f = np.linalg.pinv(np.array(af.effectiveness)) @ np.array([0, 0, 0, 0, 0, -af.mass * 9.81])
    return MotorMap.from_airframe(af).thrust_to_command(f).tolist()


def test_heartbeat_version_and_frame_type_as_arducopter_sends_them():
    """ArduCopter/GCS_Mavlink.cpp (base_mode, vehicle_system_status), ArduCopter/mode.h (GUIDED 4),
    AP_MotorsMatrix_6DoF_Scripting.cpp init (the frame type), AP_Arming_Copter.cpp motor_checks."""
    c = ApClient()
    hb = c.heartbeats()[-1]
    assert (hb.autopilot, hb.type, hb.custom_mode) == (mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_HEXAROTOR, 0)
    assert hb.base_mode == 81 and hb.system_status == mav.MAV_STATE_STANDBY  # STABILIZE, disarmed, landed
    assert c.command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED) == mav.MAV_RESULT_ACCEPTED
    c.run(1.0)
    assert c.heartbeats()[-1].base_mode == 89  # + GUIDED_ENABLED: the NE position controller runs
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    c.run(1.0)
    assert c.heartbeats()[-1].base_mode == 217 and c.heartbeats()[-1].custom_mode == GUIDED
    c.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    v = [m for m in c.received_all if m.get_type() == "AUTOPILOT_VERSION"][-1].flight_sw_version
    assert decode_version(v) == (4, 5, 7) and v & 0xFF == mav.FIRMWARE_VERSION_TYPE_OFFICIAL
    # without scripting there is no frame: GENERIC (sent as QUADROTOR) and no arming
    bare = ApClient(params={"SCR_ENABLE": 0})
    assert bare.heartbeats()[-1].type == mav.MAV_TYPE_QUADROTOR
    bare.command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    assert bare.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_FAILED
    assert "PreArm: check firmware or FRAME_CLASS" in bare.statustexts()


def test_only_the_heartbeat_streams_until_asked():
    """GCS_MAVLink_Parameters.cpp: Copter's SRn_* defaults are 0; its STREAM_*_msgs groups;
    GCS_Common.cpp handle_command_set_message_interval."""
    c = ApClient()
    c.run(2.0)
    assert {m.get_type() for m in c.received_all} <= {"HEARTBEAT", "STATUSTEXT", "COMMAND_ACK"}  # SRn_* are 0 on Copter
    assert c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 4000) == mav.MAV_RESULT_ACCEPTED
    assert c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 4000) == mav.MAV_RESULT_ACCEPTED
    n = len(c.received_all)
    c.run(1.0)
    kinds = [m.get_type() for m in c.received_all[n:]]
    assert kinds.count("ATTITUDE_QUATERNION") == pytest.approx(250, abs=2) and kinds.count("LOCAL_POSITION_NED") == pytest.approx(250, abs=2)
    # REQUEST_DATA_STREAM: POSITION carries LOCAL_POSITION_NED; no group carries ATTITUDE_QUATERNION
    d = ApClient()
    d.send(d.pack(d.mav.request_data_stream_encode(1, 1, mav.MAV_DATA_STREAM_POSITION, 10, 1)))
    d.send(d.pack(d.mav.request_data_stream_encode(1, 1, mav.MAV_DATA_STREAM_EXTRA1, 10, 1)))
    n = len(d.received_all)
    d.run(1.0)
    kinds = [m.get_type() for m in d.received_all[n:]]
    assert kinds.count("LOCAL_POSITION_NED") == pytest.approx(10, abs=1) and "ATTITUDE_QUATERNION" not in kinds


def test_a_message_interval_is_whole_milliseconds_and_at_most_0_8_of_the_loop_rate():
    """GCS_Common.cpp: set_message_interval keeps whole milliseconds and answers ACCEPTED;
    set_ap_message_interval applies cap_message_interval (loop period / 800, truncated: 3 ms at
    SCHED_LOOP_RATE 400). Asked for 1 kHz or 500 Hz, ATTITUDE_QUATERNION comes at 333 Hz; 4.5 ms
    becomes 4 ms (250 Hz)."""
    for interval_us, expected_hz in ((1000, 333), (2000, 333), (500, 333), (3000, 333), (4500, 250), (20000, 50)):
        c = ApClient()
        assert c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, interval_us) == mav.MAV_RESULT_ACCEPTED
        n = len(c.received_all)
        c.run(1.2)
        count = [m.get_type() for m in c.received_all[n:]].count("ATTITUDE_QUATERNION")
        assert count / 1.2 == pytest.approx(expected_hz, abs=2), interval_us


def test_modes_and_arming_rules():
    """GCS_Common.cpp _set_mode_common (custom-mode flag), ArduCopter/mode.cpp set_mode,
    AP_Arming_Copter.cpp (mode not armable, the RC failsafe's throttle check, the forcing magic
    21196, disarm while landed), mode.cpp do_user_takeoff (armed only)."""
    c = ApClient(params={"FS_THR_ENABLE": 1})
    assert c.command(mav.MAV_CMD_DO_SET_MODE, 0, GUIDED) == mav.MAV_RESULT_DENIED  # no custom-mode flag
    assert c.command(mav.MAV_CMD_DO_SET_MODE, 1, 13) == mav.MAV_RESULT_FAILED  # SPORT: not flown here
    assert c.command(mav.MAV_CMD_DO_SET_MODE, 1, LAND) == mav.MAV_RESULT_ACCEPTED
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_FAILED
    assert "Arm: Mode not armable" in c.statustexts()
    c.send(c.pack(c.mav.set_mode_encode(1, 1, GUIDED)))  # the SET_MODE message
    c.run(0.01)
    assert c.ap.mode == GUIDED
    assert c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5) == mav.MAV_RESULT_FAILED  # disarmed
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_FAILED  # no RC: the RC failsafe's check
    assert "PreArm: Throttle below Failsafe" in c.statustexts()
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == mav.MAV_RESULT_ACCEPTED  # forced
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED  # landed: allowed


def test_guided_takeoff_hover_then_land_lands_and_disarms_itself():
    """mode_guided.cpp / takeoff.cpp (NAV_TAKEOFF), AP_Arming_Copter.cpp disarm ("we think we are
    flying"), mode_land.cpp (LAND_SPEED, the disarm), land_detector.cpp."""
    c = ApClient()
    c.takeoff(1.5, seconds=6.0)
    p, v, _ = truth(c.core)
    assert -p[2] == pytest.approx(1.5, abs=0.05) and np.linalg.norm(p[:2]) < 0.02 and np.linalg.norm(v) < 0.05
    assert c.heartbeats()[-1].system_status == mav.MAV_STATE_ACTIVE and not c.ap.land_complete
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_FAILED  # "we think we are flying"
    assert c.command(mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED and c.ap.mode == LAND
    c.run(8.0)
    assert not c.ap.armed and c.core.vehicle.landed and c.ap.land_complete
    assert 0.3 < c.core.max_touchdown_speed < 0.6  # LAND_SPEED 50 cm/s below LAND_ALT_LOW


def test_disarm_delay_disarms_a_vehicle_that_never_took_off():
    """ArduCopter/motors.cpp auto_disarm_check (DISARM_DELAY)."""
    c = ApClient(params={"DISARM_DELAY": 3})
    c.command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    c.run(2.5)
    assert c.ap.armed
    c.run(1.0)
    assert not c.ap.armed


def test_gcs_failsafe_lands_once_the_gcs_heartbeat_stops():
    """ArduCopter/events.cpp failsafe_gcs_check / failsafe_gcs_on_event, GCS_Common.cpp
    handle_heartbeat (SYSID_MYGCS only), AP_Arming_Copter.cpp gcs_failsafe_check."""
    c = ApClient(params={"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 2})
    hb = lambda: c.pack(c.mav.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))  # noqa: E731
    c.send(hb())
    c.takeoff(1.5, seconds=1.0)
    c.run(1.0, hb)
    assert c.ap.mode == GUIDED and not c.ap.failsafe
    c.run(2.5)
    assert c.ap.mode == LAND and c.ap.failsafe and "GCS Failsafe" in c.statustexts()
    c.run(1.0)
    assert c.heartbeats()[-1].system_status == mav.MAV_STATE_CRITICAL
    # disarmed, the failsafe does nothing, but it blocks arming (AP_Arming_Copter.cpp gcs_failsafe_check)
    d = ApClient(params={"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 2})
    d.send(hb())
    d.run(3.0)
    assert d.ap.failsafe and not d.ap.armed and d.ap.mode == 0  # STABILIZE: no mode change while disarmed
    d.command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    assert d.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_FAILED and "PreArm: GCS failsafe on" in d.statustexts()
    d.run(0.2, hb)
    assert not d.ap.failsafe and d.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED


def test_the_bridges_overrides_are_what_the_motors_get_and_lapse_into_land():
    """SRV_Channels.cpp set_output_pwm_chan_timeout (the override replaces the mixer's PWM until it
    times out); the bridge's LAND hand-back (docs/ardupilot.md)."""
    c = ApClient()
    c.takeoff(1.5, seconds=5.0)
    hover = hover_commands(c)
    cmds = [u * 1.01 for u in hover]
    c.run(1.0, lambda: c.motors(cmds))
    bridge = c.ap.snapshot_extra()["bridge"]
    assert bridge["state"] == "ACTIVE" and bridge["accepted"] > 150
    # the ESC's command is the bridge's PWM: (pwm - 1500) / 500, the service's command to 1 us
    np.testing.assert_allclose(c.core.vehicle.commands, cmds, atol=0.0015)
    t_last = c.t
    c.run(0.3)  # the companion stops
    assert c.ap.mode == LAND and c.ap.scripting.mode_changes[-1][1:3] == (LAND, True)
    t_land = c.ap.scripting.mode_changes[-1][0] / 1000.0
    assert 0.1 <= t_land - t_last <= 0.12  # loss_ms 100, at the bridge's next run (5 ms)
    assert not c.ap.scripting.active_overrides(c.t * 1000)
    c.run(8.0)
    assert not c.ap.armed and c.core.max_touchdown_speed < 1.0


def test_hand_back_starts_from_ardupilots_own_stale_state():
    """Under the override ArduPilot's GUIDED controller still holds its take-off target: while
    the companion holds the vehicle 1 m higher, its altitude controller winds its throttle down,
    and LAND (which keeps a running vertical controller) starts from that throttle, not from the
    hover the vehicle was in: the vehicle first sinks fast. Not kinder than ArduPilot."""
    # ideal physics: the open-loop commands below are the allocation of m g; drag, inflow and a
    # sagging pack would make them a slow descent, and the test is about ArduPilot's state
    c = ApClient(physics={k: False for k in ("rotor_drag", "body_drag", "inflow", "rotor_inertia", "battery", "ground_effect")})
    c.takeoff(1.5, seconds=5.0)
    hover = hover_commands(c)
    c.run(1.0, lambda: c.motors([u * 1.03 for u in hover]))  # climbing away from GUIDED's target
    c.run(2.0, lambda: c.motors(hover))
    stale = c.ap.att.throttle_in
    assert -truth(c.core)[0][2] > 2.0 and stale < 0.5 * c.ap.hover  # ArduPilot's own wish: far below hover
    c.run(0.3)
    assert c.ap.mode == LAND
    vz = []
    for _ in range(50):
        c.run(0.02)
        vz.append(truth(c.core)[1][2])
    assert max(vz) > 0.8  # sinking faster than LAND_SPEED (0.5) before its controller recovers
    c.run(10.0)
    assert not c.ap.armed and c.core.max_touchdown_speed < 1.0


def test_landed_means_zero_outputs_a_bridge_engaged_on_the_ground_hands_back_into_a_fall(tmp_path):
    """require_flying off (the bench step of docs/ardupilot.md only): the bridge drives the motors
    while ArduPilot still believes it is landed, the vehicle climbs on the bridge alone, and
    when the companion stops, LAND on a "landed" vehicle gives every motor 0: it falls."""
    dep = load_deployment(fc_deployment(tmp_path))
    fc.write_files(dep, tmp_path / "sd", fc.bridge_options(dep, require_flying=False))
    c = ApClient(ardupilot_scripts=str(tmp_path / "sd" / "scripts"))
    assert c.command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED) == mav.MAV_RESULT_ACCEPTED
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    hover = hover_commands(c)
    c.run(1.5, lambda: c.motors([u * 1.1 for u in hover]))
    assert -truth(c.core)[0][2] > 0.3 and c.ap.land_complete  # airborne on the bridge; ArduPilot: landed
    c.run(0.15)
    assert c.ap.mode == LAND and np.all(c.core.vehicle.commands == 0.0)
    c.run(2.0)
    assert c.core.vehicle.landed and c.core.max_touchdown_speed > 1.5


def fc_deployment(tmp_path):
    from sitl_helpers import deployment_dict, write_deployment

    return write_deployment(tmp_path, deployment_dict("udpout:127.0.0.1:9"))


def test_the_parameter_file_fc_setup_writes_configures_a_vehicle_from_ardupilots_defaults(tmp_path):
    dep = load_deployment(fc_deployment(tmp_path))
    fc.write_files(dep, tmp_path / "sd")
    path = str(tmp_path / "sd" / "hexa_offboard.param")
    bare = ApClient(airframe_params=False)
    assert bare.core.params["FRAME_CLASS"] == 0 and bare.ap.scripts == []  # SCR_ENABLE 0: nothing runs
    c = ApClient(airframe_params=False, params_file=path, ardupilot_scripts=str(tmp_path / "sd" / "scripts"))
    file = read_params_file(path)
    for name in ("FRAME_CLASS", "SCR_ENABLE", "SERVO6_FUNCTION", "MOT_THST_EXPO", "DISARM_DELAY", "FS_GCS_ENABLE"):
        assert c.core.params[name] == pytest.approx(file[name])
    assert sorted(c.ap.scripts) == ["hexa_6dof_frame.lua", "hexa_offboard_bridge.lua"] and not c.ap.scripting.errors
    c.takeoff(1.0, seconds=5.0)
    assert -truth(c.core)[0][2] == pytest.approx(1.0, abs=0.1) and math.isfinite(c.ap.hover)
