"""MAVLink 2 signing (hexa_offboard.signing): bare pymavlink objects, key handling, and the
simulator over UDP with a keyed client and an unkeyed (or wrongly keyed, or replaying) sender."""

import base64
import datetime
import hashlib
import math
import os
import stat
import struct

import pytest
from pymavlink.dialects.v20 import common as mav

from hexa_offboard.errors import ConfigError
from hexa_offboard.signing import (
    SecretKey,
    SigningConfig,
    SigningSession,
    apply_signing,
    generate_key_file,
    is_signing_rejection,
    signing_from_section,
    signing_timestamp,
)
from hexa_offboard.yamlcheck import Section
from sim import SimulatorThread
from sim.client import MavClient, loopback_config

NOW = 1_700_000_000.0  # a fixed wall clock (2023-11-14) for the pure tests
KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))


def cfg(key=KEY, allow_unsigned=False, link_id=0):
    return SigningConfig(True, SecretKey(key), "test", allow_unsigned, link_id)


def endpoint(config, sysid, now=NOW):
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=190 if sysid == 255 else 1)
    m.robust_parsing = True
    return m, apply_signing(m, config, now)


def heartbeat(sender) -> bytes:
    data = sender.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(sender)
    sender.seq = (sender.seq + 1) % 256
    return data


def parse(receiver, data):
    return receiver.parse_buffer(data) or []


# -- bare MAVLink objects ------------------------------------------------------------------


def test_signed_round_trip_is_accepted_and_the_signature_is_the_specs():
    gcs, _ = endpoint(cfg(link_id=7), 255)
    fc, session = endpoint(cfg(), 1)
    data = gcs.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs)

    assert data[2] & 0x01  # incompat flag: signed
    link_id = data[-13]
    (timestamp,) = struct.unpack("<Q", data[-12:-6] + b"\0\0")
    epoch = datetime.datetime(2015, 1, 1, tzinfo=datetime.timezone.utc).timestamp()
    assert link_id == 7
    assert timestamp == int((NOW - epoch) * 1e5)  # 10 us units since 2015-01-01 UTC
    assert data[-6:] == hashlib.sha256(KEY + data[:-6]).digest()[:6]  # sha256_48(key + packet)

    (msg,) = parse(fc, data)
    assert msg.get_type() == "COMMAND_LONG" and msg.param1 == 1.0
    assert msg.get_signed() and msg.get_link_id() == 7
    assert session.counters.signed_accepted == 1 and session.counters.rejected == 0


def test_unsigned_is_rejected_unless_allowed():
    plain = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    v2, v1 = heartbeat(plain), plain.heartbeat_encode(6, 8, 0, 0, 0).pack(plain, force_mavlink1=True)

    fc, session = endpoint(cfg(), 1)
    for data in (v2, v1):
        (msg,) = parse(fc, data)
        assert is_signing_rejection(msg)
    assert session.counters.unsigned_rejected == 2 and session.counters.unsigned_accepted == 0

    fc, session = endpoint(cfg(allow_unsigned=True), 1)
    assert [m.get_type() for m in parse(fc, v2) + parse(fc, v1)] == ["HEARTBEAT", "HEARTBEAT"]
    assert session.counters.unsigned_accepted == 2 and session.counters.rejected == 0


def test_wrong_key_is_rejected_even_when_unsigned_packets_are_allowed():
    intruder, _ = endpoint(cfg(OTHER_KEY), 255)
    for allow in (False, True):
        fc, session = endpoint(cfg(allow_unsigned=allow), 1)
        (msg,) = parse(fc, heartbeat(intruder))
        assert is_signing_rejection(msg)
        assert session.counters.bad_signature == 1 and session.counters.unsigned_accepted == 0


def test_replayed_and_reordered_packets_are_rejected():
    gcs, _ = endpoint(cfg(), 255)
    fc, session = endpoint(cfg(), 1)
    first, second = heartbeat(gcs), heartbeat(gcs)
    assert parse(fc, first)[0].get_type() == "HEARTBEAT"
    assert is_signing_rejection(parse(fc, first)[0])  # the same bytes again
    assert parse(fc, second)[0].get_type() == "HEARTBEAT"
    assert is_signing_rejection(parse(fc, first)[0])  # older than the last one accepted
    assert session.counters.replayed == 2 and session.counters.signed_accepted == 2


def test_a_new_stream_may_start_at_most_a_minute_behind_our_clock():
    fc, session = endpoint(cfg(), 1, now=NOW)
    recent, _ = endpoint(cfg(), 255, now=NOW - 50)
    stale, _ = endpoint(cfg(), 254, now=NOW - 70)
    assert parse(fc, heartbeat(recent))[0].get_type() == "HEARTBEAT"
    assert is_signing_rejection(parse(fc, heartbeat(stale))[0])
    assert session.counters.replayed == 1


def test_a_forged_future_timestamp_does_not_lock_the_real_sender_out():
    # pymavlink records a stream's timestamp before checking the signature; the session does not.
    gcs, _ = endpoint(cfg(), 255)
    forger, _ = endpoint(cfg(OTHER_KEY), 255, now=NOW + 10_000)
    fc, session = endpoint(cfg(), 1)
    assert is_signing_rejection(parse(fc, heartbeat(forger))[0])
    assert parse(fc, heartbeat(gcs))[0].get_type() == "HEARTBEAT"
    assert session.counters.bad_signature == 1 and session.counters.replayed == 0


def test_unknown_message_ids_are_checked_too():
    def frame(msgid, signer=None):
        payload = b"\x01\x02\x03"
        header = bytes([0xFD, len(payload), 0x01 if signer else 0, 0, 0, 255, 190]) + msgid.to_bytes(3, "little")
        body = header + payload + b"\x00\x00"
        if signer:
            body += bytes([0]) + signing_timestamp(NOW).to_bytes(6, "little")
            body += hashlib.sha256(signer + body).digest()[:6]
        return body

    unknown = 0xABCDE
    assert unknown not in mav.mavlink_map
    fc, session = endpoint(cfg(), 1)
    assert is_signing_rejection(parse(fc, frame(unknown))[0])
    assert is_signing_rejection(parse(fc, frame(unknown, OTHER_KEY))[0])
    assert parse(fc, frame(unknown, KEY))[0].get_type() == f"UNKNOWN_{unknown}"
    c = session.counters
    assert (c.unsigned_rejected, c.bad_signature, c.signed_accepted) == (1, 1, 1)


def test_objects_attached_to_one_session_share_the_replay_state():
    gcs, _ = endpoint(cfg(), 255)
    session = SigningSession(cfg(), NOW)
    a, b = (session.attach(mav.MAVLink(None, 1, 1)) for _ in range(2))
    a.robust_parsing = b.robust_parsing = True
    data = heartbeat(gcs)
    assert parse(a, data)[0].get_type() == "HEARTBEAT"
    assert is_signing_rejection(parse(b, data)[0])  # a fresh parser does not reopen the window
    assert session.counters.replayed == 1


def test_advance_clock_raises_the_outgoing_timestamp_and_never_lowers_it():
    gcs, session = endpoint(cfg(), 255)
    start = gcs.signing.timestamp
    session.advance_clock(NOW + 2.0)
    assert gcs.signing.timestamp == signing_timestamp(NOW + 2.0) == start + 200_000
    session.advance_clock(NOW - 100.0)
    assert gcs.signing.timestamp == start + 200_000


def test_disabled_signing_leaves_pymavlink_unsigned():
    gcs, session = endpoint(SigningConfig(), 255)
    data = heartbeat(gcs)
    assert not data[2] & 0x01 and len(data) == 12 + data[1]  # header 10 + payload + crc 2, no signature
    fc = mav.MAVLink(None, 1, 1)
    assert parse(fc, data)[0].get_type() == "HEARTBEAT" and not session.enabled


# -- keys and configuration ----------------------------------------------------------------


def key_file(tmp_path, text, mode=0o600, name="mavlink.key"):
    path = tmp_path / name
    path.write_text(text)
    os.chmod(path, mode)
    return path


def section(data, prefix="simulator.signing"):
    return Section(data, "sitl.yaml", prefix)


def test_key_from_hex_or_base64_file_or_environment(tmp_path):
    hexed = key_file(tmp_path, KEY.hex().upper() + "\n", name="hex.key")
    b64 = key_file(tmp_path, "  " + base64.b64encode(KEY).decode() + "\n", name="b64.key")
    from_hex = signing_from_section(section({"enabled": True, "key_file": str(hexed)}))
    from_b64 = signing_from_section(section({"enabled": True, "key_file": "b64.key"}), base_dir=str(tmp_path))
    from_env = signing_from_section(section({"enabled": True, "key_env": "K", "link_id": 3}), environ={"K": KEY.hex()})
    assert from_hex.key.reveal() == from_b64.key.reveal() == from_env.key.reveal() == KEY
    assert from_env.link_id == 3 and not from_env.allow_unsigned
    assert not signing_from_section(section({})).enabled


def test_a_key_enables_signing_unless_switched_off_explicitly():
    env = {"K": KEY.hex()}
    assert signing_from_section(section({"key_env": "K"}), environ=env).enabled
    off = signing_from_section(section({"enabled": False, "key_env": "UNSET"}), environ={})  # not read
    assert not off.enabled and off.key is None


@pytest.mark.parametrize(
    "data, env, key, words",
    [
        ({"enabled": True, "key_file": "missing.key"}, {}, "key_file", ["missing.key", "not found"]),
        ({"enabled": True, "key_env": "HEXA_KEY"}, {}, "key_env", ["HEXA_KEY", "not set"]),
        ({"enabled": True, "key_env": "HEXA_KEY"}, {"HEXA_KEY": " "}, "key_env", ["HEXA_KEY", "empty"]),
        ({"enabled": True, "key_env": "HEXA_KEY"}, {"HEXA_KEY": KEY.hex()[:-2]}, "key_env", ["HEXA_KEY", "62 characters"]),
        ({"enabled": True, "key_env": "HEXA_KEY"}, {"HEXA_KEY": "0" * 64}, "key_env", ["all zeros"]),
        ({"enabled": True}, {}, "simulator.signing", ["key_file or key_env"]),
        ({"enabled": True, "key_env": "A", "key_file": "b"}, {"A": KEY.hex()}, "key_env", ["not both"]),
        ({"enabled": "yes"}, {}, "enabled", ["true or false"]),
        ({"enabled": True, "key_env": "A", "link_id": 256}, {"A": KEY.hex()}, "link_id", ["<= 255"]),
        ({"enabled": True, "key": KEY.hex()}, {}, "key", ["unknown key"]),
    ],
)
def test_config_errors_name_the_key_and_never_the_secret(data, env, key, words):
    with pytest.raises(ConfigError) as err:
        signing_from_section(section(data), base_dir="/nonexistent-dir", environ=env)
    full_key = key if key.startswith("simulator") else f"simulator.signing.{key}"
    assert err.value.key == full_key and full_key in str(err.value)
    for w in words:
        assert w in str(err.value)
    assert_no_secret(str(err.value), repr(err.value))


def test_key_file_errors_wrong_length_other_readers_and_not_text(tmp_path):
    short = key_file(tmp_path, KEY.hex()[:-1], name="short.key")
    readable = key_file(tmp_path, KEY.hex(), mode=0o644, name="open.key")
    binary = key_file(tmp_path, "", name="bin.key")
    binary.write_bytes(b"\xff" * 32)
    cases = [(short, "63 characters"), (readable, "chmod 600"), (binary, "not text")]
    for path, words in cases:
        with pytest.raises(ConfigError) as err:
            signing_from_section(section({"enabled": True, "key_file": str(path)}))
        assert err.value.key == "simulator.signing.key_file" and str(path) in str(err.value) and words in str(err.value)
        assert_no_secret(str(err.value))


def test_the_key_never_appears_in_str_or_repr():
    config = cfg()
    session = SigningSession(config, NOW)
    texts = [str(config), repr(config), config.describe(), str(config.key), repr(config.key), repr(session)]
    assert_no_secret(*texts)
    assert config.key.fingerprint in config.describe()
    with pytest.raises(TypeError):
        import pickle

        pickle.dumps(config.key)


def assert_no_secret(*texts):
    forms = [KEY.hex(), KEY.hex().upper(), base64.b64encode(KEY).decode(), repr(KEY), str(KEY)]
    for text in texts:
        for form in forms:
            for i in range(0, len(form) - 8):  # no 8-character piece of any spelling of the key
                assert form[i : i + 8] not in text, (text, form[i : i + 8])


def test_generate_key_file_writes_a_private_loadable_key_and_keeps_existing_ones(tmp_path):
    path = tmp_path / "new.key"
    key = generate_key_file(str(path))
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    loaded = signing_from_section(section({"enabled": True, "key_file": str(path)}))
    assert loaded.key == key
    with pytest.raises(ConfigError, match="exists"):
        generate_key_file(str(path))
    assert signing_from_section(section({"enabled": True, "key_file": str(path)})).key == key
    replaced = generate_key_file(str(path), overwrite=True)
    assert replaced != key and stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert [p.name for p in tmp_path.iterdir()] == ["new.key"]  # no temporary file left behind


# -- the simulator, signed, over UDP -------------------------------------------------------

STEP = 0.01


@pytest.fixture
def signed_sim(tmp_path):
    path = tmp_path / "sim.key"
    generate_key_file(str(path))
    signing = {"enabled": True, "key_file": str(path)}
    client_cfg = signing_from_section(Section(signing, "test"))
    client = MavClient(signing=client_cfg)
    handle = SimulatorThread(loopback_config(client.port, lockstep_step=STEP, signing=signing)).start()
    client.connect(handle.addresses["companion"])
    intruders = []

    def intruder(key=None):
        c = MavClient(sysid=254, signing=None if key is None else SigningConfig(True, SecretKey(key), "test"))
        c.connect(handle.addresses["companion"])
        intruders.append(c)
        return c

    yield client, handle, intruder
    handle.stop()
    for c in [client, *intruders]:
        c.close()


def arm_command(client, value):
    client.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, value)


def test_signed_simulator_obeys_the_keyed_client_only(signed_sim):
    client, handle, intruder = signed_sim
    hb = client.wait_for("HEARTBEAT", tick=client.tick)
    assert hb.get_signed()  # telemetry is signed, and the client's checks let it in
    assert client.signing.counters.rejected == 0 and client.signing.counters.signed_accepted > 0

    unkeyed, wrong_key = intruder(), intruder(OTHER_KEY)
    arm_command(unkeyed, 1)
    arm_command(wrong_key, 1)
    client.tick()
    client.tick()
    s = handle.snapshot()
    assert not s.armed
    assert s.counters["rx_unsigned_rejected"] == 1 and s.counters["rx_bad_signature"] == 1
    assert unkeyed.poll(0.0) == [] and wrong_key.of("COMMAND_ACK") == []  # nobody answered them

    mark = len(client.received)
    arm_command(client, 1)
    ack = client.wait_for("COMMAND_ACK", tick=client.tick, since=mark)
    assert ack.result == mav.MAV_RESULT_ACCEPTED and handle.snapshot().armed
    assert "badsig=1" in handle.simulator.status_line() and "unsigned=1" in handle.simulator.status_line()


def test_a_recorded_signed_arm_command_cannot_be_replayed(signed_sim):
    client, handle, intruder = signed_sim
    client.wait_for("HEARTBEAT", tick=client.tick)
    sent = []
    send_raw = client.send_raw
    client.send_raw = lambda data: (sent.append(data), send_raw(data))
    arm_command(client, 1)
    client.send_raw = send_raw
    assert client.wait_for("COMMAND_ACK", tick=client.tick).result == mav.MAV_RESULT_ACCEPTED
    arm_command(client, 0)
    assert client.wait_for("COMMAND_ACK", tick=client.tick).result == mav.MAV_RESULT_ACCEPTED
    assert not handle.snapshot().armed

    replayer = intruder()
    replayer.send_raw(sent[0])  # the keyed client's own ARM, byte for byte, from elsewhere
    client.tick()
    s = handle.snapshot()
    assert not s.armed and s.counters["rx_replayed"] == 1
    assert math.isfinite(s.time)


def test_simulator_signing_config_errors_name_the_key(monkeypatch):
    monkeypatch.delenv("HEXA_SIM_TEST_KEY", raising=False)
    with pytest.raises(ConfigError) as err:
        loopback_config(14540, signing={"enabled": True, "key_env": "HEXA_SIM_TEST_KEY"})
    assert err.value.key == "simulator.signing.key_env" and "HEXA_SIM_TEST_KEY" in str(err.value)
