"""The receive fast path: the flight controller's hot telemetry straight from the datagram's bytes.

    rx = FastReceiver(mav, on_message, decoder=decoder, signing=session, tlog=tlog)
    rx.feed(datagram, addr, rx_time)      # what Receiver.feed does, with the same counters

pymavlink parses about 9 us a frame here (its decode builds a bytearray per slice, a message
object, a header object, and a CRC object) and is pure Python; at 1 kHz that is two messages a
tick. This module walks the MAVLink 2 header itself, checks the CRC-16/MCRF4XX with the
message's CRC extra, checks the signature with the service's own SigningSession (the same
acceptance rules: verify first, then the stream's timestamp, the replay window), unpacks the
payload with a precompiled struct (zero-filled when MAVLink 2 trimmed its trailing zeros) into
one reused message object per type, and hands that to the same on_message callback (the
TelemetryDecoder's checks run unchanged on it). The hot messages are HEARTBEAT,
ATTITUDE_QUATERNION, LOCAL_POSITION_NED and ODOMETRY; every other frame, and everything that
is not a whole MAVLink 2 frame (MAVLink 1, garbage, a frame cut off by the datagram's end, bad
incompat flags), goes to pymavlink through the wrapped `Receiver`, at the frame boundary where it
starts (a MAVLink 1 frame or a run of garbage alone, a cut-off frame with the rest of the
datagram), so the counters (RxCounters) mean exactly what they mean on the pymavlink path:
tests/test_fastpath.py checks that against pymavlink for random, corrupted, truncated, signed and
unsigned datagrams.

The one deliberate difference is the pre-filter: once the flight controller is known (the
decoder's fc ids), a whole MAVLink 2 frame from any other system or component is counted in
`RxCounters.foreign` and skipped from its header bytes alone, before its CRC, signature or
payload are looked at (on the pymavlink path it was parsed, then counted in the decoder's
`rejected["foreign"]`, or as bad_crc/bad_signature). A router multiplexing several vehicles onto
the flight controller's address then costs about a microsecond a frame, and a flood of such
frames cannot touch the signing session's replay state.

The message objects handed on are valid during the callback only (they are refilled by the
next frame of their type): the decoder copies what it keeps.
"""

from __future__ import annotations

import binascii
import hashlib
import struct
import time

from pymavlink.dialects.v20 import common as mavlink2

from hexa_offboard.mavlink.receiver import Receiver

MAGIC_V2, MAGIC_V1 = 0xFD, 0xFE
MAGIC_V2_BYTE, MAGIC_V1_BYTE = b"\xfd", b"\xfe"
V1_OVERHEAD = 8  # MAVLink 1: 6 header bytes and the checksum around the payload
HEADER_LEN = 10
CHECKSUM_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
HOT_MESSAGES = (
    mavlink2.MAVLink_heartbeat_message,
    mavlink2.MAVLink_attitude_quaternion_message,
    mavlink2.MAVLink_local_position_ned_message,
    mavlink2.MAVLink_odometry_message,
)

# ------------------------------------------------------------------------------ CRC


def _reflect8(b: int) -> int:
    return int(f"{b:08b}"[::-1], 2)


_REFLECT = bytes(_reflect8(b) for b in range(256))


def _table() -> list[int]:
    out = []
    for b in range(256):
        crc = b
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        out.append(crc)
    return out


_CRC_TABLE = _table()


def crc16_mcrf4xx_table(data, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum), table-driven, one byte per step: the reference."""
    table = _CRC_TABLE
    for b in data:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc


def crc16_mcrf4xx(data, crc: int = 0xFFFF) -> int:
    """The same CRC in C speed with the standard library only.

    MCRF4XX is the reflected form of CRC-16 with polynomial 0x1021; binascii.crc_hqx computes the
    unreflected one. A reflected CRC equals the bit-reversed unreflected CRC of the bit-reversed
    input bytes (with the bit-reversed initial value, 0xFFFF for both here): one bytes.translate
    and one crc_hqx: 0.3-0.5 us for a telemetry frame against 2.5 us for the table-driven loop
    above and ~8.5 us for pymavlink's bitwise one (fastcrc, which pymavlink uses when installed,
    takes 0.12-0.15 us: not worth a second code path). bench/bench_rx.py measures them.
    """
    c = binascii.crc_hqx(bytes(data).translate(_REFLECT), _REFLECT[crc >> 8] | _REFLECT[crc & 0xFF] << 8)
    return _REFLECT[c >> 8] | _REFLECT[c & 0xFF] << 8


# ------------------------------------------------------------------------------ messages


class HotMessage:
    """What the decoder asks of a pymavlink message, for one reused object per message type."""

    __slots__ = ("_buf", "_src_system", "_src_component", "_seq")
    msgname = ""
    id = -1

    def get_type(self) -> str:
        return self.msgname

    def get_msgId(self) -> int:
        return self.id

    def get_srcSystem(self) -> int:
        return self._src_system

    def get_srcComponent(self) -> int:
        return self._src_component

    def get_seq(self) -> int:
        return self._seq

    def get_msgbuf(self) -> bytes:
        return self._buf

    def to_dict(self) -> dict:
        return {"mavpackettype": self.msgname, **{name: getattr(self, name) for name in self.fieldnames}}


class _Layout:
    """A hot message's wire layout: id, CRC extra, struct, and the class that carries it."""

    __slots__ = ("id", "crc_extra", "size", "unpack", "unpack_from", "cls", "view", "fill")

    def __init__(self, msgtype):
        self.id = msgtype.id
        self.crc_extra = _REFLECT[msgtype.crc_extra : msgtype.crc_extra + 1]  # reflected, for crc_hqx
        s = struct.Struct(msgtype.unpacker.format)
        self.size = s.size
        self.unpack, self.unpack_from = s.unpack, s.unpack_from
        names = list(msgtype.ordered_fieldnames)  # wire order
        self.cls = type(
            f"Hot{msgtype.msgname.title().replace('_', '')}",
            (HotMessage,),
            {"__slots__": tuple(names), "msgname": msgtype.msgname, "id": msgtype.id, "fieldnames": tuple(msgtype.fieldnames)},
        )
        self.view = self.cls()
        # v.<field> = t[k] (or a tuple slice for an array): generated once, so a frame costs one
        # call and plain attribute stores (arrays are tuples here, lists in pymavlink).
        lines, k = ["def fill(v, t):"], 0
        for name, n in zip(names, msgtype.array_lengths):
            lines.append(f"    v.{name} = t[{k}:{k + n}]" if n else f"    v.{name} = t[{k}]")
            k += n or 1
        namespace: dict = {}
        exec("\n".join(lines), namespace)  # noqa: S102 - generated from the dialect's field list
        self.fill = namespace["fill"]


LAYOUTS = {layout.id: layout for layout in map(_Layout, HOT_MESSAGES)}


# ------------------------------------------------------------------------------ receiver


class FastReceiver:
    """Receiver's interface and counters, with the hot messages decoded here (see the module doc).

    `decoder` (a TelemetryDecoder) supplies the flight controller's ids for the pre-filter;
    `signing` (a SigningSession attached to `mav`) the signature checks; without them there is no
    pre-filter, and signatures are left to pymavlink's rules for `mav` as configured. Stream
    transports (datagram=False) go to pymavlink whole: a frame may span chunks there.
    `kernel_filter`: the service also attaches UdpLink.filter_ids once the FC is pinned.
    `reads` (message ids, with the pre-filter on): a valid frame from the flight controller of
    any other message is checked (CRC, signature) and written to the tlog like any frame, but not
    parsed nor handed on, only counted (`RxCounters.unread`): PX4 streams a dozen messages the
    service never looks at, and parsing one with pymavlink costs 20-60 us in flight.
    """

    kernel_filter = True

    def __init__(self, mav, on_message, tlog=None, on_handler_error=None, decoder=None, signing=None, prefilter: bool = True, reads=None):
        self.slow = Receiver(mav, on_message, tlog, on_handler_error)
        self.mav = mav
        self.tlog = tlog
        self.counters = self.slow.counters
        self.decoder = decoder if prefilter else None
        # id -> (CRC extra as the CRC takes it, payload size) of the messages skipped unparsed (None: parse everything)
        self.unread = None if reads is None else {i: (_REFLECT[t.crc_extra : t.crc_extra + 1], t.unpacker.size) for i, t in mavlink2.mavlink_map.items() if i not in reads and i not in LAYOUTS}
        self.signing = signing if signing is not None and signing.enabled else None
        if self.signing is None and getattr(mav.signing, "secret_key", None) is not None:
            raise ValueError("FastReceiver: mav checks signatures; pass its SigningSession as `signing`")

    def feed(self, data, addr=None, rx_time: float | None = None, datagram: bool = True) -> None:
        if rx_time is None:
            rx_time = time.monotonic()
        if not datagram:
            self.slow.feed(data, addr, rx_time, False)
            return
        c = self.counters
        n = len(data)
        i = 0
        dec = self.decoder
        fc_sys = fc_comp = -1
        if dec is not None and dec.fc_known:
            fc_sys, fc_comp = dec.fc_system_id, dec.fc_component_id
        layouts, reflect, crc_hqx, hand_on, unread = LAYOUTS, _REFLECT, binascii.crc_hqx, self.slow.hand_on, self.unread
        while i < n:
            magic = data[i]
            if magic != MAGIC_V2:  # pymavlink's, up to where it would resynchronise
                if magic == MAGIC_V1:
                    end = i + data[i + 1] + V1_OVERHEAD if i + 1 < n else n + 1
                else:  # garbage: pymavlink skips to the next start byte, one count
                    a, b = data.find(MAGIC_V2_BYTE, i), data.find(MAGIC_V1_BYTE, i)
                    end = min(a if a >= 0 else n, b if b >= 0 else n)
                if end > n:
                    end = n  # a cut-off frame: the rest, counted truncated
                self.slow.feed(data[i:end], addr, rx_time)
                i = end
                continue
            if n - i < HEADER_LEN + CHECKSUM_LEN:
                self.slow.feed(data[i:], addr, rx_time)  # a torn header
                return
            length, flags = data[i + 1], data[i + 2]
            body_end = i + HEADER_LEN + length
            end = body_end + CHECKSUM_LEN + (SIGNATURE_LEN if flags & IFLAG_SIGNED else 0)
            if end > n:
                self.slow.feed(data[i:], addr, rx_time)  # cut off: pymavlink counts it truncated
                return
            sysid, compid = data[i + 5], data[i + 6]
            if fc_sys >= 0 and (sysid != fc_sys or compid != fc_comp):
                c.foreign += 1  # the pre-filter: another system's frame, by its header alone
                i = end
                continue
            mid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            layout = layouts.get(mid)
            if layout is None or flags & ~IFLAG_SIGNED:
                skip = unread.get(mid) if unread is not None and fc_sys >= 0 and not flags & ~IFLAG_SIGNED else None
                if skip is not None and length <= skip[1]:
                    self._unread(data, i, body_end, end, skip[0], flags, sysid, compid, mid)
                else:
                    self.slow.feed(data[i:end], addr, rx_time)  # not hot, or bad flags: pymavlink
                i = end
                continue
            crc = crc_hqx(layout.crc_extra, crc_hqx(data[i + 1 : body_end].translate(reflect), 0xFFFF))
            if data[body_end] != reflect[crc >> 8] or data[body_end + 1] != reflect[crc & 0xFF]:
                c.bad_crc += 1
                i = end
                continue
            frame = data[i:end] if i or end != n else data
            session = self.signing
            if session is not None:
                if flags & IFLAG_SIGNED:
                    ok = session.check_frame(self.mav, frame, sysid, compid)
                else:
                    ok = session.accept_unsigned(self.mav, layout.id)
                if not ok:
                    c.bad_signature += 1
                    i = end
                    continue
            if length >= layout.size:
                values = layout.unpack_from(data, i + HEADER_LEN)
            else:  # MAVLink 2 trimmed trailing zero bytes: put them back
                values = layout.unpack(data[i + HEADER_LEN : body_end] + _ZEROS[layout.size - length])
            v = layout.view
            layout.fill(v, values)
            v._buf, v._src_system, v._src_component, v._seq = frame, sysid, compid, data[i + 4]
            i = end
            hand_on(v, addr, rx_time)

    def _unread(self, data, i, body_end, end, crc_extra, flags, sysid, compid, mid) -> None:
        """A frame of a message nobody reads: the checks a hot frame gets, the tlog, a count."""
        c = self.counters
        crc = binascii.crc_hqx(crc_extra, binascii.crc_hqx(data[i + 1 : body_end].translate(_REFLECT), 0xFFFF))
        if data[body_end] != _REFLECT[crc >> 8] or data[body_end + 1] != _REFLECT[crc & 0xFF]:
            c.bad_crc += 1
            return
        frame = data[i:end]
        session = self.signing
        if session is not None:
            ok = session.check_frame(self.mav, frame, sysid, compid) if flags & IFLAG_SIGNED else session.accept_unsigned(self.mav, mid)
            if not ok:
                c.bad_signature += 1
                return
        c.unread += 1
        if self.tlog is not None:
            self.tlog.write(time.time_ns() // 1000, frame)


_ZEROS = tuple(bytes(k) for k in range(256))


# ------------------------------------------------------------------------------ send side


class FramePacker:
    """MAVLink 2 frames of one message id, packed into one reused buffer exactly as pymavlink's
    msg.pack(mav) packs them: trailing zero bytes of the payload trimmed (at least one kept), the
    incompat flag and signature when `mav.signing.sign_outgoing`, the link id and 48-bit
    timestamp from `mav.signing` (which then advances by one, as pymavlink's does), the CRC with
    the CRC extra. `mav.seq` is used, not advanced: the caller advances it (codec.Encoder).
    About 2 us a frame here, 4 with a signature, against 8-10 us for pymavlink's pack.
    """

    def __init__(self, msg_id: int, crc_extra: int, fmt: str):
        self.struct = struct.Struct(fmt)
        self.size = self.struct.size
        self._extra = _REFLECT[crc_extra : crc_extra + 1]
        self._buf = bytearray(HEADER_LEN + self.size + CHECKSUM_LEN + SIGNATURE_LEN)
        self._buf[0] = MAGIC_V2
        self._buf[7:10] = msg_id.to_bytes(3, "little")
        self._view = memoryview(self._buf)

    def pack(self, mav, *values) -> bytes:
        buf = self._buf
        self.struct.pack_into(buf, HEADER_LEN, *values)
        end = HEADER_LEN + self.size
        while end > HEADER_LEN + 1 and not buf[end - 1]:
            end -= 1
        signing = mav.signing
        signed = signing.sign_outgoing
        buf[1], buf[2], buf[4], buf[5], buf[6] = end - HEADER_LEN, IFLAG_SIGNED if signed else 0, mav.seq, mav.srcSystem, mav.srcComponent
        reflect = _REFLECT
        crc = binascii.crc_hqx(self._extra, binascii.crc_hqx(buf[1:end].translate(reflect), 0xFFFF))
        buf[end], buf[end + 1] = reflect[crc >> 8], reflect[crc & 0xFF]
        end += CHECKSUM_LEN
        if signed:
            buf[end] = signing.link_id
            buf[end + 1 : end + 7] = (signing.timestamp & 0xFFFFFFFFFFFF).to_bytes(6, "little")
            end += 7
            buf[end : end + 6] = hashlib.sha256(signing.secret_key + buf[:end]).digest()[:6]
            end += 6
            signing.timestamp += 1
        return self._view[:end].tobytes()


RECEIVER_ENV = "HEXA_OFFBOARD_RX"  # "pymavlink": the service parses everything with pymavlink


def make_receiver(mav, on_message, tlog=None, on_handler_error=None, decoder=None, signing=None, environ=None, reads=None):
    """The service's receive path: FastReceiver, or pymavlink's Receiver alone when the
    environment says HEXA_OFFBOARD_RX=pymavlink (the benchmarks' baseline; a way out if a
    flight controller's frames ever trip the fast path)."""
    import os

    env = os.environ if environ is None else environ
    if env.get(RECEIVER_ENV, "").strip().lower() == "pymavlink":
        return Receiver(mav, on_message, tlog, on_handler_error)
    return FastReceiver(mav, on_message, tlog, on_handler_error, decoder=decoder, signing=signing, reads=reads)
