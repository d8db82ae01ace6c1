"""The simulator over real UDP on 127.0.0.1, talked to with pymavlink as a client would.

Lockstep pacing (each client datagram = one 10 ms step) makes the message counts exact functions
of simulated time, so rates are checked by counting over a simulated window, never by timing.
"""

import math

import pytest
from pymavlink.dialects.v20 import common as mav

from sim import SimulatorThread
from sim.autopilots.px4_common import decode_custom_mode
from sim.client import MavClient, loopback_config
from conftest import LOCKSTEP_STEP

STEP = LOCKSTEP_STEP


def run_for(client, seconds, *msgs):
    t = math.nan
    for _ in range(int(round(seconds / STEP))):
        t = client.tick(*msgs)
    return t


def command(client, cmd, *params, tick_msgs=()):
    """Send a COMMAND_LONG and return its ACK; what came with the ACK stays in client.received."""
    client.mark = len(client.received)
    client.command_long(cmd, *params)
    return client.wait_for("COMMAND_ACK", lambda m: m.command == cmd, tick=lambda: client.tick(*tick_msgs))


def test_heartbeat_identity_like_px4_sitl(link):
    client, _ = link
    hb = client.wait_for("HEARTBEAT", tick=client.tick)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == mav.MAV_TYPE_HEXAROTOR and hb.autopilot == mav.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert decode_custom_mode(hb.custom_mode) == (4, 3)  # AUTO.LOITER (HOLD) at boot
    assert hb.system_status == mav.MAV_STATE_STANDBY
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing


def test_streams_arrive_at_their_configured_rates(link):
    client, handle = link
    run_for(client, 4.0)
    rates = handle.simulator.config.link("companion").streams_hz
    counts = {k: len(client.of(k)) for k in rates}
    # TIMESYNC: the stream is our requests (tc1 0); the answers to the client's requests are not
    counts["TIMESYNC"] = sum(1 for m in client.of("TIMESYNC") if m.tc1 == 0)
    for name, hz in rates.items():
        assert counts[name] == pytest.approx(hz * 4.0, rel=0.1, abs=1.5), name
    # Stamps advance with simulated time: 50 Hz attitude is 20 ms apart.
    stamps = [m.time_boot_ms for m in client.of("ATTITUDE_QUATERNION")]
    gaps = {b - a for a, b in zip(stamps, stamps[1:])}
    assert gaps == {20}


@pytest.mark.parametrize("global_position", [True, False])
def test_the_global_messages_need_a_global_position(global_position):
    """PX4 sends GLOBAL_POSITION_INT on an estimator global position, GPS_RAW_INT from a GPS and
    HOME_POSITION once home is set (GLOBAL_POSITION_INT.hpp, HOME_POSITION.hpp): an indoor
    vehicle (global_position false) sends none of them, no GPS sensor in SYS_STATUS, and cannot
    arm in Hold, its boot mode (PREARM_CHECK unhealthy)."""
    client = MavClient()
    handle = SimulatorThread(loopback_config(client.port, lockstep_step=LOCKSTEP_STEP, autopilot="px4-1.14",
                                             global_position=global_position)).start()
    try:
        client.connect(handle.addresses["companion"])
        run_for(client, 2.5)  # HOME_POSITION is the slowest: 0.5 Hz
        kinds = ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "HOME_POSITION")
        counts = {k: len(client.of(k)) for k in kinds}
        st = client.of("SYS_STATUS")[-1]
        assert (bool(st.onboard_control_sensors_present & mav.MAV_SYS_STATUS_SENSOR_GPS)) == global_position
        assert (bool(st.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK)) == global_position
        assert len(client.of("ATTITUDE")) >= 200 and len(client.of("ALTITUDE")) >= 20  # the others are sent either way
        if global_position:
            assert counts["GLOBAL_POSITION_INT"] >= 100 and counts["GPS_RAW_INT"] >= 10 and counts["HOME_POSITION"] >= 1, counts
        else:
            assert counts == dict.fromkeys(kinds, 0)
    finally:
        handle.stop()
        client.close()


def test_set_message_interval_changes_a_rate_at_run_time(link):
    client, _ = link
    ack = command(client, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 100000)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    client.clear()
    run_for(client, 2.0)
    assert len(client.of("ATTITUDE_QUATERNION")) == pytest.approx(20, abs=1.5)
    command(client, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1)
    client.clear()
    run_for(client, 1.0)
    assert client.of("ATTITUDE_QUATERNION") == []
    command(client, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 0)
    client.clear()
    run_for(client, 1.0)
    assert len(client.of("ATTITUDE_QUATERNION")) == pytest.approx(50, abs=1.5)
    ack = command(client, mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
    iv = client.wait_for("MESSAGE_INTERVAL", tick=client.tick, since=client.mark)
    assert ack.result == mav.MAV_RESULT_ACCEPTED and iv.interval_us == 20000
    # A message the simulator does not produce cannot be streamed.
    ack = command(client, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_WIND_COV, 100000)
    assert ack.result == mav.MAV_RESULT_DENIED


def test_autopilot_version_on_request_message_and_legacy_request(link):
    client, _ = link
    ack = command(client, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    v = client.wait_for("AUTOPILOT_VERSION", tick=client.tick, since=client.mark)
    assert v.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert v.flight_sw_version >> 24 == 1
    ack = command(client, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    assert client.wait_for("AUTOPILOT_VERSION", tick=client.tick, since=client.mark).uid == v.uid
    ack = command(client, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_WIND_COV)
    assert ack.result == mav.MAV_RESULT_DENIED


def test_timesync_is_answered_with_simulated_time(link):
    client, _ = link
    t1 = client.tick()
    t2 = run_for(client, 0.5)
    assert t2 - t1 == pytest.approx(0.5, abs=1e-6)  # 50 more steps of 10 ms


def test_parameter_protocol_list_read_set(link):
    client, _ = link
    client.send(client.mav.param_request_list_encode(1, 1))
    run_for(client, 0.05)
    values = client.of("PARAM_VALUE")
    count = values[0].param_count
    assert len(values) == count and sorted(v.param_index for v in values) == list(range(count))
    names = {v.param_id: v for v in values}
    assert names["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)

    client.clear()
    client.send(client.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
    by_name = client.wait_for("PARAM_VALUE", tick=client.tick)
    client.send(client.mav.param_request_read_encode(1, 1, b"", by_name.param_index))
    by_index = client.wait_for("PARAM_VALUE", tick=client.tick)
    assert by_name.param_id == by_index.param_id == "COM_OF_LOSS_T"

    client.send(client.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 2.5, mav.MAV_PARAM_TYPE_REAL32))
    assert client.wait_for("PARAM_VALUE", tick=client.tick).param_value == pytest.approx(2.5)
    client.send(client.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 1e6, mav.MAV_PARAM_TYPE_REAL32))
    assert client.wait_for("PARAM_VALUE", tick=client.tick).param_value == pytest.approx(2.5)  # refused


def test_unknown_command_is_unsupported(link):
    client, _ = link
    assert command(client, 31999).result == mav.MAV_RESULT_UNSUPPORTED
    assert command(client, mav.MAV_CMD_NAV_TAKEOFF).result == mav.MAV_RESULT_UNSUPPORTED


def test_garbage_foreign_and_absurd_packets_are_dropped_and_counted(link):
    client, handle = link
    client.tick()
    before = handle.snapshot().counters
    client.send_raw(b"\xfd\x09garbage-that-is-not-mavlink" * 3)
    client.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(7, 1))  # another system
    client.send(client.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 1e9, mav.MAV_PARAM_TYPE_REAL32))  # absurd
    client.send(client.mav.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32))
    run_for(client, 0.1)
    after = handle.snapshot().counters
    assert after["rx_malformed"] > before["rx_malformed"]
    assert after["rx_foreign"] == before["rx_foreign"] + 1
    assert after["rx_rejected"] == before["rx_rejected"] + 2
    assert client.of("COMMAND_ACK") == []  # nothing answered the foreign command
    assert command(client, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == mav.MAV_RESULT_ACCEPTED  # still alive
