"""The receive fast path (hexa_offboard.mavlink.fastpath) against pymavlink + TelemetryDecoder as
the oracle: for random datagram mixes (valid hot and other frames, foreign ids, corrupted bytes,
cut-off frames, junk, MAVLink 1, payloads MAVLink 2 trimmed, replays, forged and unsigned frames
with signing on and off), both give the same decoder events and states, the same RxCounters,
the same decoder.rejected and the same signing counters. With the pre-filter on, the flight
controller's frames come out the same and every other system's whole frame is counted in
RxCounters.foreign instead."""

import math
import time

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mav
from pymavlink.generator.mavcrc import x25crc_slow

from hexa_offboard.mavlink.codec import HANDLED_MESSAGES, TelemetryDecoder, _rotation, message_ids
from hexa_offboard.mavlink.fastpath import FastReceiver, crc16_mcrf4xx, crc16_mcrf4xx_table, make_receiver
from hexa_offboard.mavlink.receiver import Receiver, new_mavlink
from hexa_offboard.se3 import quat_to_rot
from hexa_offboard.signing import SecretKey, SigningConfig, apply_signing

PROPERTY = settings(max_examples=150, deadline=None, derandomize=True, database=None)
KEY, WRONG_KEY = SecretKey(bytes(range(1, 33))), SecretKey(bytes(range(2, 34)))
NOW = 1.8e9  # unix seconds, the same for both pipelines


def _pack(msg, m) -> bytes:
    data = bytes(msg.pack(m))
    m.seq = (m.seq + 1) % 256
    return data


def _sender(sysid, compid, key=None, link_id=0):
    m = new_mavlink(sysid, compid)
    if key is not None:
        apply_signing(m, SigningConfig(True, key, "test", False, link_id), NOW)
    return m


def _messages(kind, t):
    if kind == "attitude":
        return mav.MAVLink_attitude_quaternion_message(t, 1.0, 0.0, 0.0, 0.0, 0.01 * (t % 7), 0.0, 0.0, [0.0] * 4)
    if kind == "attitude_tilted":  # non-zero everywhere, also the repr_offset_q extension
        return mav.MAVLink_attitude_quaternion_message(t, 0.9238795, 0.0, 0.3826834, 0.0, 0.1, -0.2, 0.3, [1.0, 0.0, 0.0, 0.0])
    if kind == "position":
        return mav.MAVLink_local_position_ned_message(t, 0.5, -0.25, -1.0 - 1e-3 * (t % 5), 0.1, 0.0, 0.0)
    if kind == "position_zero":  # all-zero trailing fields: the payload is trimmed to the time
        return mav.MAVLink_local_position_ned_message(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if kind == "odometry":
        cov = [math.nan] + [0.0] * 20
        return mav.MAVLink_odometry_message(t * 1000, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD, 1.0, 2.0, -3.0, [1.0, 0.0, 0.0, 0.0],
                                            0.1, 0.2, 0.3, 0.0, 0.0, 0.1, cov, cov, t % 3 // 2, mav.MAV_ESTIMATOR_TYPE_NAIVE, 100)  # fmt: skip
    if kind == "heartbeat":
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_HEXAROTOR, mav.MAV_AUTOPILOT_PX4, 157, 6 << 16, mav.MAV_STATE_ACTIVE, 3)
    if kind == "gcs_heartbeat":
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3)
    if kind == "ack":
        return mav.MAVLink_command_ack_message(511, 0)
    if kind == "marker":  # the lockstep simulator's step marker (sim/server.py): not telemetry
        return mav.MAVLink_system_time_message(0, t)
    if kind == "statustext":
        return mav.MAVLink_statustext_message(6, b"hello")
    return mav.MAVLink_sys_status_message(1, 1, 1, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0)


KINDS = ["attitude", "attitude_tilted", "position", "position_zero", "odometry", "heartbeat", "gcs_heartbeat", "ack", "statustext", "sys_status", "marker"]
SOURCES = ["fc", "fc", "fc", "fc_wrong_key", "fc_unsigned", "fc_other_link", "foreign", "foreign_signed"]
DAMAGE = ["none", "none", "none", "flip", "cut", "junk_before", "junk_after", "mavlink1", "replay", "two", "bad_flags"]


class _Tlog:  # what TlogWriter.write is given, in order
    def __init__(self):
        self.frames = []

    def write(self, wall_us, buf):
        self.frames.append(bytes(buf))


class Pipeline:
    def __init__(self, fast: bool, signing: str, source: str, prefilter: bool = False, reads=None):
        self.mav = new_mavlink(1, 191)
        self.session = None
        if signing != "off":
            self.session = apply_signing(self.mav, SigningConfig(True, KEY, "test", signing == "allow_unsigned", 0), NOW)
        self.decoder = TelemetryDecoder(source, None)
        self.events = []
        self.tlog = _Tlog()
        on_message = lambda msg, addr, t: self.events.append(self.decoder.handle(msg, t))  # noqa: E731
        if fast:
            self.rx = FastReceiver(self.mav, on_message, self.tlog, decoder=self.decoder, signing=self.session, prefilter=prefilter, reads=reads)
        else:
            self.rx = Receiver(self.mav, on_message, self.tlog)

    def snapshot(self):
        d = self.decoder
        latest = None if d.latest is None else (d.latest.flat, d.latest.fc_time, d.latest.rx_time, d.latest.q, d.latest.reset_counter)
        return {
            "events": [_event(e) for e in self.events],
            "rx": self.rx.counters.as_dict(),
            "rejected": dict(d.rejected),
            "accepted": d.accepted,
            "latest": latest,
            "fc": (d.fc_known, d.fc_system_id, d.fc_component_id, d.fc_link_id),
            "signing": None if self.session is None else self.session.counters.as_dict(),
            "seen_heartbeat": d.heartbeat,
        }


def _event(e):
    if e is None:
        return None
    data = e.data
    if hasattr(data, "flat"):
        data = (data.flat, data.fc_time, data.rx_time, data.q, data.reset_counter)
    return (e.kind, data)


@st.composite
def datagram_plan(draw):
    return [(draw(st.sampled_from(KINDS)), draw(st.sampled_from(SOURCES)), draw(st.sampled_from(DAMAGE)), draw(st.integers(0, 10_000)))
            for _ in range(draw(st.integers(1, 30)))]  # fmt: skip


def _datagrams(plan, signed_fc: bool):
    senders = {
        "fc": _sender(1, 1, KEY if signed_fc else None),
        "fc_wrong_key": _sender(1, 1, WRONG_KEY),
        "fc_unsigned": _sender(1, 1),
        "fc_other_link": _sender(1, 1, KEY, link_id=7),
        "foreign": _sender(2, 1),
        "foreign_signed": _sender(1, 190, KEY),
    }
    v1 = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    out, last, t = [], b"", 1000
    for kind, source, damage, r in plan:
        t += 4
        frame = _pack(_messages(kind, t), senders[source])
        if damage == "flip":
            b = bytearray(frame)
            b[r % len(b)] ^= 1 + r % 255
            frame = bytes(b)
        elif damage == "cut":
            frame = frame[: r % len(frame)]
        elif damage == "junk_before":
            frame = bytes([r % 253]) * (1 + r % 5) + frame
        elif damage == "junk_after":
            frame = frame + bytes([0xFD, r % 256, 0])
        elif damage == "mavlink1" and kind != "odometry":  # #331 does not fit MAVLink 1
            frame = bytes(_messages(kind, t).pack(v1, force_mavlink1=True))
        elif damage == "replay" and last:
            frame = last
        elif damage == "two":
            frame = frame + _pack(_messages("position", t + 1), senders[source])
        elif damage == "bad_flags":
            b = bytearray(frame)
            b[2] |= 0x02
            frame = bytes(b)
        last = frame
        out.append(frame)
    return out


@PROPERTY
@given(datagram_plan(), st.sampled_from(["off", "on", "allow_unsigned"]), st.sampled_from(["attitude_position", "odometry"]))
def test_fast_path_and_pymavlink_give_identical_verdicts_counters_and_states(plan, signing, source):
    oracle, fast = Pipeline(False, signing, source), Pipeline(True, signing, source)
    for k, datagram in enumerate(_datagrams(plan, signed_fc=signing != "off")):
        oracle.rx.feed(datagram, ("127.0.0.1", 14580), rx_time=k * 0.004)
        fast.rx.feed(datagram, ("127.0.0.1", 14580), rx_time=k * 0.004)
        assert fast.snapshot() == oracle.snapshot(), f"datagram {k}: {datagram.hex()}"


@PROPERTY
@given(datagram_plan(), st.sampled_from(["off", "on"]))
def test_the_prefilter_drops_only_other_systems_frames_and_counts_each(plan, signing):
    plain, filtered = Pipeline(True, signing, "attitude_position"), Pipeline(True, signing, "attitude_position", prefilter=True)
    for k, datagram in enumerate(_datagrams([("heartbeat", "fc", "none", 0)] + plan, signed_fc=signing != "off")):
        plain.rx.feed(datagram, None, rx_time=k * 0.004)
        filtered.rx.feed(datagram, None, rx_time=k * 0.004)
    a, b = plain.snapshot(), filtered.snapshot()
    assert [e for e in b["events"] if e is not None] == [e for e in a["events"] if e is not None]
    assert b["latest"] == a["latest"] and b["accepted"] == a["accepted"] and b["fc"] == a["fc"]
    # every frame is accounted for once: handed on, rejected by the parser, or pre-filtered
    whole = ("frames", "bad_crc", "bad_signature", "malformed", "unknown_id", "foreign")
    assert sum(b["rx"][k] for k in whole) == sum(a["rx"][k] for k in whole)
    assert b["rx"]["garbage"] == a["rx"]["garbage"] and b["rx"]["truncated"] == a["rx"]["truncated"]
    assert a["rx"]["foreign"] == 0 and b["rejected"]["foreign"] == 0  # foreign ones never reach the decoder
    assert b["rx"]["frames"] + b["rx"]["foreign"] >= a["rx"]["frames"]


@PROPERTY
@given(datagram_plan(), st.sampled_from(["off", "on", "allow_unsigned"]))
def test_messages_nobody_reads_are_checked_and_tlogged_but_not_parsed(plan, signing):
    """The service's receiver skips the FC's frames of messages it does not read (SYS_STATUS
    here): the same decoder outcome and tlog as parsing them, each frame counted once."""
    reads = message_ids(HANDLED_MESSAGES | {"SYSTEM_TIME"})
    parsed, skipping = (Pipeline(True, signing, "attitude_position", prefilter=True, reads=r) for r in (None, reads))
    for k, datagram in enumerate(_datagrams([("heartbeat", "fc", "none", 0)] + plan, signed_fc=signing != "off")):
        parsed.rx.feed(datagram, None, rx_time=k * 0.004)
        skipping.rx.feed(datagram, None, rx_time=k * 0.004)
    a, b = parsed.snapshot(), skipping.snapshot()
    assert [e for e in b["events"] if e is not None] == [e for e in a["events"] if e is not None]
    assert b["latest"] == a["latest"] and b["accepted"] == a["accepted"] and b["fc"] == a["fc"] and b["signing"] == a["signing"]
    assert skipping.tlog.frames == parsed.tlog.frames  # every valid frame is in the tlog, in order
    assert b["rx"]["frames"] + b["rx"]["unread"] == a["rx"]["frames"] and a["rx"]["unread"] == 0
    for key in ("bad_crc", "bad_signature", "malformed", "unknown_id", "foreign", "garbage", "truncated"):
        assert b["rx"][key] == a["rx"][key], key
    sys_status = sum(1 for kind, source, damage, _ in plan if kind == "sys_status" and source == "fc" and damage == "none")
    assert b["rx"]["unread"] >= (sys_status if signing == "off" else 0)  # undamaged SYS_STATUS of the FC: skipped


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
def test_crc_formulations_agree_with_pymavlinks_reference(data, init):
    ref = x25crc_slow()
    ref.crc = init
    ref.accumulate(data)
    assert crc16_mcrf4xx(data, init) == crc16_mcrf4xx_table(data, init) == ref.crc


def test_crc_of_a_real_frame_with_its_crc_extra():
    frame = _pack(_messages("attitude", 1234), _sender(1, 1))
    body = frame[1:-2] + bytes([mav.MAVLink_attitude_quaternion_message.crc_extra])
    assert crc16_mcrf4xx(body) == int.from_bytes(frame[-2:], "little")


def test_float_rotation_matches_se3_quat_to_rot_exactly():
    for q in [(1.0, 0.0, 0.0, 0.0), (0.9238795, 0.0, 0.3826834, 0.0), (0.5, -0.5, 0.5, 0.5001), (0.0, 0.0, 0.0, 1.0)]:
        R, qu = _rotation(q)
        assert list(R) == quat_to_rot(q).ravel().tolist()
        assert math.isclose(math.sqrt(sum(c * c for c in qu)), 1.0, rel_tol=1e-15)


def test_hot_message_objects_carry_pymavlinks_fields():
    m = new_mavlink(1, 191)
    got = []
    rx = FastReceiver(m, lambda msg, addr, t: got.append(msg.to_dict()))
    for kind in ("attitude_tilted", "position", "odometry", "heartbeat"):
        frame = _pack(_messages(kind, 2000), _sender(1, 1))
        want = mav.MAVLink(None).parse_buffer(frame)[0].to_dict()
        rx.feed(frame)
        have = got[-1]
        assert have.keys() == want.keys()
        for key, value in want.items():
            v = have[key]
            if isinstance(value, list):
                v = list(v)
            assert v == value or (value != value and v != v) or (isinstance(value, list) and [str(a) for a in v] == [str(a) for a in value]), key


def test_signing_needs_the_session_and_the_switch_selects_pymavlink():
    m = new_mavlink(1, 191)
    session = apply_signing(m, SigningConfig(True, KEY, "test", False, 0), time.time())
    try:
        FastReceiver(m, lambda *a: None)
    except ValueError as exc:
        assert "SigningSession" in str(exc)
    else:
        raise AssertionError("a FastReceiver on a signing mav without its session must refuse")
    assert isinstance(make_receiver(m, None, signing=session, environ={}), FastReceiver)
    assert type(make_receiver(m, None, signing=session, environ={"HEXA_OFFBOARD_RX": "pymavlink"})) is Receiver


# ------------------------------------------------------------------- the send side

finite = st.floats(-1.0, 1.0, width=32)


def _twin_mavs(signed: bool, link_id: int, timestamp: int, seq: int):
    out = []
    for _ in range(2):
        m = new_mavlink(7, 191)
        m.seq = seq
        if signed:
            apply_signing(m, SigningConfig(True, KEY, "test", False, link_id), NOW)
            m.signing.timestamp = timestamp
        out.append(m)
    return out


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.lists(finite, min_size=0, max_size=8), st.integers(0, 2**64 - 1), st.integers(0, 255), st.integers(0, 255), st.integers(0, 255),
       st.booleans(), st.integers(0, 255), st.integers(0, 2**48 + 5), st.integers(0, 255))  # fmt: skip
def test_actuator_frames_are_byte_identical_to_pymavlinks(controls, t_us, group, ts, tc, signed, link_id, timestamp, seq):
    from hexa_offboard.mavlink.codec import Encoder

    ours, theirs = _twin_mavs(signed, link_id, timestamp, seq)
    enc = Encoder(ours, ts, tc, group)
    got = [enc.actuators(t_us, controls), enc.actuators(t_us, controls)]  # twice: seq and timestamp advance
    want = []
    for _ in range(2):
        msg = mav.MAVLink_set_actuator_control_target_message(t_us, group, ts, tc, [float(c) for c in controls] + [0.0] * (8 - len(controls)))
        want.append(bytes(msg.pack(theirs)))
        theirs.seq = (theirs.seq + 1) % 256
    assert got == want
    assert (ours.seq, ours.signing.timestamp) == (theirs.seq, theirs.signing.timestamp)
    parsed = mav.MAVLink(None).parse_buffer(got[0])  # and pymavlink's parser reads it back
    assert parsed[0].get_type() == "SET_ACTUATOR_CONTROL_TARGET" and parsed[0].controls[: len(controls)] == [float(c) for c in controls]


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.lists(finite, min_size=7, max_size=7), st.integers(0, 2**40), st.booleans(), st.integers(0, 255), st.integers(0, 2**48 - 3))
def test_attitude_target_frames_with_thrust_body_are_byte_identical_to_pymavlinks_packer(values, t_ms, signed, seq, timestamp):
    from hexa_offboard.mavlink.codec import _ATTITUDE_TARGET, ATTITUDE_TARGET_TYPE_MASK, Encoder, decode_attitude_target

    ours, theirs = _twin_mavs(signed, 3, timestamp, seq)
    q, tb = values[:4], values[4:]
    got = Encoder(ours, 1, 1).attitude_target(t_ms, q, tb)
    payload = _ATTITUDE_TARGET.pack(t_ms & 0xFFFFFFFF, *q, 0.0, 0.0, 0.0, min(1.0, abs(tb[2])), 1, 1, ATTITUDE_TARGET_TYPE_MASK, *tb)
    cls = mav.MAVLink_set_attitude_target_message
    want = bytes(cls(0, 1, 1, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0)._pack(theirs, cls.crc_extra, payload))
    assert got == want
    rx = mav.MAVLink(None)
    if signed:
        rx.signing.secret_key = KEY.reveal()
    fields = decode_attitude_target(rx.parse_buffer(got)[0])
    assert list(fields["thrust_body"]) == list(tb) and list(fields["q"]) == list(q)


def test_the_kernel_filter_drops_other_systems_datagrams_only():
    """UdpLink.filter_ids' BPF program on a real socket: other systems' MAVLink 2 datagrams are
    dropped by the kernel; the flight controller's, a datagram with more than one frame, MAVLink
    1 and anything else go through."""
    import socket

    from hexa_offboard.mavlink.connection import attach_id_filter

    def frame(sysid, compid, key=None):
        return _pack(_messages("heartbeat", 0), _sender(sysid, compid, key))

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        attach_id_filter(rx, 1, 1)
        cases = {
            "fc": (frame(1, 1), True), "fc signed": (frame(1, 1, KEY), True), "other system": (frame(2, 1), False),
            "other component": (frame(1, 190), False), "other, signed": (frame(3, 1, KEY), False),
            "other then fc": (frame(2, 1) + frame(1, 1), True), "junk": (b"hello", True), "mavlink 1": (b"\xfe\x05" + bytes(11), True),
            "too short for ids": (frame(2, 1)[:6], True), "other, cut off": (frame(2, 1)[:15], False),
        }  # fmt: skip
        for name, (data, passes) in cases.items():
            tx.sendto(data, rx.getsockname())
            tx.sendto(b"marker", rx.getsockname())  # always passes: tells "dropped" from "late"
            first = rx.recv(512)
            assert (first == data) == passes, name
            if passes:
                assert rx.recv(512) == b"marker", name
    finally:
        rx.close()
        tx.close()


def test_the_kernel_filter_passes_every_frame_of_the_flight_controller():
    """Whatever the flight controller sends (each message kind, trimmed or not, signed on any
    link, alone or with more frames behind it, the lockstep step marker too) reaches the socket."""
    import socket

    from hexa_offboard.mavlink.connection import attach_id_filter

    fc = [_sender(1, 1), _sender(1, 1, KEY), _sender(1, 1, KEY, link_id=200)]
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        attach_id_filter(rx, 1, 1)
        sent = []
        for kind in KINDS:
            for m in fc:
                frame = _pack(_messages(kind, 1000), m)
                for data in (frame, frame + _pack(_messages("position", 1004), m)):
                    tx.sendto(data, rx.getsockname())
                    sent.append(data)
                    assert rx.recv(512) == data, (kind, len(data))  # in order, none dropped
        assert len(sent) == 2 * len(KINDS) * len(fc)
    finally:
        rx.close()
        tx.close()


def test_a_step_marker_is_handed_on_as_pymavlinks_system_time_and_never_becomes_telemetry():
    """The fast path leaves SYSTEM_TIME to pymavlink: the service's _on_message sees the same
    message (time_unix_usec 0, time_boot_ms, the FC's ids) and diverts it to the lockstep clock;
    the decoder, fed it directly, takes no state from it."""
    for signing in ("off", "on"):
        oracle, fast = Pipeline(False, signing, "attitude_position"), Pipeline(True, signing, "attitude_position")
        got = {"oracle": [], "fast": []}
        for name, p in (("oracle", oracle), ("fast", fast)):
            inner = p.rx.slow.on_message if name == "fast" else p.rx.on_message
            def tap(msg, addr, t, inner=inner, name=name):
                got[name].append((msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), msg.to_dict()))
                inner(msg, addr, t)
            if name == "fast":
                p.rx.slow.on_message = tap
            else:
                p.rx.on_message = tap
        fc = _sender(1, 1, KEY if signing == "on" else None)
        datagrams = [_pack(_messages("heartbeat", 0), fc), _pack(_messages("marker", 4), fc),
                     _pack(_messages("attitude", 4), fc) + _pack(_messages("marker", 8), fc)]  # fmt: skip
        for k, d in enumerate(datagrams):
            oracle.rx.feed(d, None, rx_time=k * 0.004)
            fast.rx.feed(d, None, rx_time=k * 0.004)
        markers = [g for g in got["fast"] if g[0] == "SYSTEM_TIME"]
        assert markers == [g for g in got["oracle"] if g[0] == "SYSTEM_TIME"]
        assert [(m[3]["time_unix_usec"], m[3]["time_boot_ms"], m[1], m[2]) for m in markers] == [(0, 4, 1, 1), (0, 8, 1, 1)], signing
        assert oracle.snapshot() == fast.snapshot()
        assert fast.decoder.accepted == oracle.decoder.accepted and fast.snapshot()["latest"] is None  # an attitude alone makes no state


def test_the_id_filter_program_jumps_land_inside_it():
    from hexa_offboard.mavlink.connection import id_filter_program

    prog = id_filter_program(1, 1)
    for pc, (code, jt, jf, k) in enumerate(prog):
        if code & 0x07 == 0x05:  # BPF_JMP
            targets = [pc + 1 + k] if code == 0x05 else [pc + 1 + jt, pc + 1 + jf]
            assert all(pc < t < len(prog) for t in targets), pc
    assert prog[-2] == (0x06, 0, 0, 0xFFFFFFFF) and prog[-1] == (0x06, 0, 0, 0)
