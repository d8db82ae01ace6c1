"""Property tests (hypothesis) on the simulator's receive path, on the pure core (no sockets).

Whatever arrives — random bytes, truncated or corrupted frames, unknown message ids, well-formed
messages with NaN/Inf/huge values or for another system — nothing raises, each kind lands in
its own counter, and the vehicle state stays finite. A flying vehicle in OFFBOARD keeps its
motor commands (the last valid setpoint) through a hostile mix of such datagrams.
"""

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mav

from hexa_offboard.motors import MotorMap
from hexa_offboard.signing import SecretKey, SigningConfig, apply_signing
from sim.autopilots.px4_common import decode_custom_mode
from sim.client import loopback_config
from sim.core import SimCore
from sim.autopilots import profile_class
from sim.params import SIM_DEFS

PEER = ("127.0.0.1", 14540)
OTHER = ("127.0.0.1", 14999)
STEP = 0.01
PROPERTY = settings(max_examples=150, deadline=None, derandomize=True, database=None)
# Where a datagram holding one packet ends up: exactly one of these (rx_rejected is a subset of
# rx_messages: handled, then found absurd).
KINDS = ("rx_messages", "rx_malformed", "rx_unknown", "rx_foreign")

f32 = st.floats(width=32)  # every float32 bit pattern class: NaN, +-Inf, subnormal, huge
# Values no command or setpoint means: non-finite or far beyond any range (|x| >= 1e6).
absurd_f32 = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, -3.4e38]),
    st.floats(width=32, allow_nan=False).filter(lambda x: abs(x) >= 1e6),
)


PROFILE = "px4-1.13"  # the flying vehicle below is driven by #139
PARAM_DEFS = {d.name: d for d in SIM_DEFS + profile_class(PROFILE).PARAM_DEFS}


@functools.lru_cache(maxsize=None)
def _config():
    return loopback_config(PEER[1], autopilot=PROFILE)


def new_core() -> SimCore:
    core = SimCore(_config())
    core.advance(STEP)
    core.take_outgoing()
    return core


@functools.lru_cache(maxsize=None)
def shared_core(name: str) -> SimCore:
    """One core per test, kept across hypothesis examples (its history only adds coverage)."""
    return new_core()


def sender(sysid=255):
    return mav.MAVLink(None, srcSystem=sysid, srcComponent=190)


def pack(msg, m=None) -> bytes:
    m = m or sender()
    data = msg.pack(m)
    m.seq = (m.seq + 1) % 256
    return data


def feed(core, data, addr=PEER, link="companion"):
    """Hand one datagram to the core, step once; return the counter deltas and what it sent."""
    before = core.counters.as_dict()
    core.receive(link, data, addr)
    core.advance(core.time + STEP)
    after = core.counters.as_dict()
    replies = []
    parser = mav.MAVLink(None)
    for _, _, out in core.take_outgoing():
        replies.extend(m for m in parser.parse_buffer(out) or [] if m.get_type() != "BAD_DATA")
    return {k: after[k] - before[k] for k in after if k != "per_link"}, replies


def assert_sane(core):
    v = core.vehicle
    st_ = v.state
    for x in (st_.p, st_.R, st_.v, st_.omega, v.thrusts):
        assert np.all(np.isfinite(x))
    assert np.allclose(st_.R.T @ st_.R, np.eye(3), atol=1e-9)
    cmd = v.commands[~np.isnan(v.commands)]
    assert np.all((cmd >= -1.0) & (cmd <= 1.0))
    af = core.cfg.airframe
    assert np.all(v.thrusts >= np.minimum(af.thrust_min, 0.0) - 1e-9)
    assert np.all(v.thrusts <= af.thrust_max + 1e-9)
    for name in core.params.names():
        d = PARAM_DEFS[name]
        assert d.minimum <= core.params[name] <= d.maximum
    for lk in core.links.values():
        assert all(iv >= core.dt or math.isinf(iv) for iv in lk.interval.values())
    assert not math.isnan(core.next_wakeup())


# -- strategies for valid frames ------------------------------------------------------------

m0 = sender()
SUPPORTED_COMMANDS = [
    mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_NAV_LAND,
    mav.MAV_CMD_DO_SET_ACTUATOR, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_CMD_GET_MESSAGE_INTERVAL,
    mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
]
commands = st.one_of(st.sampled_from(SUPPORTED_COMMANDS), st.integers(0, 65535))
param_names = st.one_of(st.sampled_from([n.encode() for n in sorted(PARAM_DEFS)]), st.binary(max_size=16))


@st.composite
def valid_messages(draw, target=st.just(1)):
    """A well-formed message for system `target` with arbitrary (often absurd) field values."""
    t = draw(target)
    kind = draw(st.sampled_from(["actuator", "command_long", "command_int", "param_set", "param_read", "set_mode", "timesync"]))
    if kind == "actuator":
        return m0.set_actuator_control_target_encode(draw(st.integers(0, 2**63)), draw(st.integers(0, 255)), t, 1,
                                                     draw(st.lists(f32, min_size=8, max_size=8)))
    if kind == "command_long":
        return m0.command_long_encode(t, 1, draw(commands), draw(st.integers(0, 255)), *draw(st.lists(f32, min_size=7, max_size=7)))
    if kind == "command_int":
        p = draw(st.lists(f32, min_size=5, max_size=5))
        xy = draw(st.lists(st.integers(-(2**31), 2**31 - 1), min_size=2, max_size=2))
        return m0.command_int_encode(t, 1, draw(st.integers(0, 255)), draw(commands), 0, 0, *p[:4], *xy, p[4])
    if kind == "param_set":
        return m0.param_set_encode(t, 1, draw(param_names), draw(f32), draw(st.integers(0, 255)))
    if kind == "param_read":
        return m0.param_request_read_encode(t, 1, draw(param_names), draw(st.integers(-(2**15), 2**15 - 1)))
    if kind == "set_mode":
        return m0.set_mode_encode(t, draw(st.integers(0, 255)), draw(st.integers(0, 2**32 - 1)))
    return m0.timesync_encode(draw(st.integers(-(2**63), 2**63 - 1)), draw(st.integers(-(2**63), 2**63 - 1)))


valid_frames = valid_messages().map(pack)


@st.composite
def unknown_frames(draw):
    msgid = draw(st.integers(0, 2**24 - 1).filter(lambda i: i not in mav.mavlink_map))
    payload = draw(st.binary(max_size=255))
    header = bytes([0xFD, len(payload), 0, 0, draw(st.integers(0, 255)), 255, 190]) + msgid.to_bytes(3, "little")
    return header + payload + draw(st.binary(min_size=2, max_size=2))


# -- properties -----------------------------------------------------------------------------


@PROPERTY
@given(st.binary(max_size=700))
def test_random_datagrams_never_escape_and_garbage_is_counted(data):
    core = shared_core("random")
    delta, _ = feed(core, data)
    assert delta["rx_datagrams"] == 1
    if data and data[0] not in (0xFD, 0xFE):
        assert delta["rx_malformed"] >= 1  # at least its bad prefix
    assert_sane(core)


@PROPERTY
@given(valid_frames, st.data())
def test_truncated_frames_are_malformed_and_never_join_the_next_datagram(frame, data):
    core = shared_core("truncated")
    cut = data.draw(st.integers(1, len(frame) - 1))
    delta, _ = feed(core, frame[:cut])
    assert delta["rx_malformed"] == 1 and sum(delta[k] for k in KINDS) == 1
    heartbeat = pack(m0.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    delta, _ = feed(core, heartbeat)  # the leftover bytes were discarded: this parses alone
    assert delta["rx_messages"] == 1 and delta["rx_malformed"] == 0
    assert_sane(core)


@PROPERTY
@given(valid_frames, st.data())
def test_a_flipped_bit_in_payload_or_crc_is_a_crc_failure(frame, data):
    core = shared_core("crc")
    i = data.draw(st.integers(10, len(frame) - 1))  # after the 10-byte MAVLink 2 header
    bad = bytearray(frame)
    bad[i] ^= 1 << data.draw(st.integers(0, 7))
    delta, replies = feed(core, bytes(bad))
    assert delta["rx_malformed"] == 1 and sum(delta[k] for k in KINDS) == 1
    assert not [m for m in replies if m.get_type() == "COMMAND_ACK"]
    assert_sane(core)


@pytest.mark.parametrize("partner", ["first", "last"])
def test_a_link_answers_its_first_sender_for_good_unless_told_to_follow(partner):
    """Before: a link answered whoever sent last, so any process sending heartbeats at 100 Hz
    took half the companion's telemetry. PX4 keeps its first sender (mavlink_receiver.cpp);
    following the latest sender is an opt-in (links.NAME.partner: last)."""
    cfg = loopback_config(None, links={"companion": {"bind": "127.0.0.1:0", "partner": partner}, "gcs": {"bind": "127.0.0.1:0"}})
    core = SimCore(cfg)
    hb = pack(m0.heartbeat_encode(6, 8, 0, 0, 0))
    feed(core, hb, addr=PEER)
    for _ in range(5):
        delta, _ = feed(core, hb, addr=OTHER)
        assert delta["rx_messages"] == 1  # handled either way, as PX4 handles it
    core.advance(core.time + 1.0)
    sent_to = {addr for link, addr, _ in core.take_outgoing() if link == "companion"}
    if partner == "first":
        assert sent_to == {PEER} and core.counters.rx_not_partner == 5
    else:
        assert sent_to == {OTHER} and core.counters.rx_not_partner == 0


@PROPERTY
@given(unknown_frames())
def test_unknown_message_ids_are_counted_and_do_not_steal_the_peer(frame):
    core = shared_core("unknown")
    feed(core, pack(m0.heartbeat_encode(6, 8, 0, 0, 0)), addr=PEER)
    delta, _ = feed(core, frame, addr=OTHER)
    assert delta["rx_unknown"] == 1 and sum(delta[k] for k in KINDS) == 1
    assert core.links["companion"].peer == PEER  # telemetry still goes to the real peer
    assert_sane(core)


@PROPERTY
@given(valid_messages())
def test_well_formed_messages_with_any_values_are_handled_or_counted(msg):
    core = shared_core("values")
    delta, replies = feed(core, pack(msg))
    assert delta["rx_messages"] == 1 and sum(delta[k] for k in KINDS) == 1
    kind = msg.get_type()
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        # exactly one answer, whatever the values (none to DO_SET_ACTUATOR: v1.13 sends none)
        assert [a.command for a in acks] == ([] if msg.command == mav.MAV_CMD_DO_SET_ACTUATOR else [msg.command])
    if kind == "SET_ACTUATOR_CONTROL_TARGET":
        assert delta["rx_rejected"] == 0  # PX4 v1.13 copies the controls unvalidated (the mixer clamps)
    if kind == "PARAM_SET":
        name = msg.param_id
        d = PARAM_DEFS.get(name)
        refused = d is None or not (math.isfinite(msg.param_value) and d.minimum <= msg.param_value <= d.maximum)
        if refused:
            assert delta["rx_rejected"] == 1
    assert_sane(core)


@PROPERTY
@given(valid_messages(target=st.integers(2, 255)))
def test_messages_for_another_system_are_foreign_and_unanswered(msg):
    core = shared_core("foreign")
    delta, replies = feed(core, pack(msg))
    if msg.get_type() == "TIMESYNC":  # broadcast by definition: no target
        assert delta["rx_messages"] == 1
        return
    assert delta["rx_foreign"] == 1 and sum(delta[k] for k in KINDS) == 1
    assert not [m for m in replies if m.get_type() in ("COMMAND_ACK", "PARAM_VALUE")]
    assert_sane(core)


@functools.lru_cache(maxsize=None)
def signed_core():
    key = SigningConfig(True, SecretKey(bytes(range(32))), "test")
    core = SimCore(_config().with_changes(signing=key), unix_time=1_700_000_000.0)
    wrong = sender()
    apply_signing(wrong, SigningConfig(True, SecretKey(bytes(range(1, 33))), "test"), 1_700_000_000.0)
    return core, wrong


@PROPERTY
@given(valid_messages(), st.booleans())
def test_signed_simulator_handles_no_unsigned_or_wrongly_signed_message(msg, wrong_key):
    core, wrong = signed_core()
    delta, replies = feed(core, pack(msg, wrong if wrong_key else None))
    assert sum(delta[k] for k in KINDS) == 0  # never reached the handlers
    assert delta["rx_bad_signature" if wrong_key else "rx_unsigned_rejected"] == 1
    # an answer to a TIMESYNC has tc1 set; tc1 0 is the simulator's own TIMESYNC stream (PX4's onboard link)
    answers = [m for m in replies if m.get_type() in ("COMMAND_ACK", "PARAM_VALUE") or (m.get_type() == "TIMESYNC" and m.tc1 != 0)]
    assert not answers
    assert not core.autopilot.armed
    assert_sane(core)


# -- a flying vehicle under a hostile mix ---------------------------------------------------


def hover_commands(core, factor=1.05):
    """Equal thrusts for `factor` x weight (the tilted hexagon's equal commands lift straight up)."""
    af = core.cfg.airframe
    up = -float(np.sum(af.effectiveness[5]))  # body -z force per newton of each rotor
    thrust = factor * af.mass * 9.81 / up
    commands = MotorMap.from_airframe(af).thrust_to_command(np.full(af.n_rotors, thrust))
    return [float(np.float32(c)) for c in commands]  # what survives the float32 wire format


@functools.lru_cache(maxsize=None)
def flying_core():
    core = new_core()
    m = sender()
    setpoint = hover_commands(core)
    stream = pack(m0.set_actuator_control_target_encode(0, 0, 1, 1, setpoint + [0.0] * (8 - len(setpoint))), m)
    for _ in range(int(1.2 / STEP)):  # PX4: a setpoint stream for 1 s before OFFBOARD
        feed(core, stream)
    feed(core, pack(m0.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0), m))
    feed(core, pack(m0.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), m))
    for _ in range(int(1.0 / STEP)):
        feed(core, pack(m0.set_actuator_control_target_encode(0, 0, 1, 1, setpoint + [0.0] * (8 - len(setpoint))), m))
    core._hover = np.array(setpoint)
    core._sender = m
    return core


@st.composite
def hostile_commands(draw):
    """Commands that must change nothing: absurd values for our system, or for another one."""
    cmd = draw(st.sampled_from([c for c in SUPPORTED_COMMANDS if c != mav.MAV_CMD_NAV_LAND]))  # LAND ignores params
    params = draw(st.lists(absurd_f32, min_size=7, max_size=7))
    if cmd == mav.MAV_CMD_DO_SET_ACTUATOR:
        params[6] = 0.0  # a real actuator set, so only the absurd values decide
    target = draw(st.sampled_from([1, 1, 1, 7]))
    return m0.command_long_encode(target, 1, cmd, 0, *params)


hostile = st.one_of(
    st.binary(max_size=300),
    unknown_frames(),
    valid_frames.flatmap(lambda f: st.integers(1, len(f) - 1).map(lambda c: f[:c])),
    hostile_commands().map(pack),
    valid_messages(target=st.integers(2, 255)).map(pack),
)


@st.composite
def hostile_setpoints(draw):
    controls = draw(st.lists(st.one_of(f32, absurd_f32), min_size=8, max_size=8))
    i = draw(st.integers(0, 5))
    controls[i] = draw(absurd_f32.filter(lambda x: not math.isnan(x)))  # at least one motor absurd
    return m0.set_actuator_control_target_encode(0, 0, 1, 1, controls)


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(st.lists(hostile, min_size=1, max_size=10))
def test_a_flying_vehicle_keeps_its_setpoint_through_hostile_datagrams(datagrams):
    core = flying_core()
    setpoint = core._hover.tolist() + [0.0] * (8 - core.vehicle.n)
    stream = m0.set_actuator_control_target_encode(0, 0, 1, 1, setpoint)
    for data in datagrams:
        feed(core, data, addr=OTHER)
        feed(core, pack(stream, core._sender))  # the real companion keeps streaming
        ap = core.autopilot
        assert ap.armed and decode_custom_mode(ap.custom_mode)[0] == 6  # still armed in OFFBOARD
        assert np.array_equal(core.vehicle.commands, core._hover)  # the absurd never reached the motors
        assert_sane(core)
    assert not core.vehicle.landed


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(hostile_setpoints())
def test_absurd_139_controls_reach_the_motors_clamped_as_px4_1_13_takes_them(msg):
    """PX4 v1.13 copies #139 controls unvalidated and from anyone; the pass-through mixer clamps
    them to -1..1 (NaN: output off). The simulator is no kinder: the absurd setpoint drives the
    motors until the companion's next one replaces it."""
    core = flying_core()
    feed(core, pack(msg), addr=OTHER)
    sent = np.array(msg.controls[: core.vehicle.n], dtype=float)
    np.testing.assert_array_equal(core.vehicle.commands, np.clip(sent, -1.0, 1.0))
    setpoint = core._hover.tolist() + [0.0] * (8 - core.vehicle.n)
    feed(core, pack(m0.set_actuator_control_target_encode(0, 0, 1, 1, setpoint), core._sender))
    assert np.array_equal(core.vehicle.commands, core._hover)
    assert_sane(core)
