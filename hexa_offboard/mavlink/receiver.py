"""The receive path: bytes -> pymavlink messages, with every kind of bad input counted.

Nothing raised while parsing or handling escapes: garbage, truncated frames, bad CRCs, unknown
message ids, bad signatures and even a bug in a handler become counters (see `RxCounters`),
which the status line and the flight log show. Datagram transports reset the parser at every
datagram (MAVLink over UDP never splits a frame across datagrams), so a torn frame cannot
swallow the valid frames that follow it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields

from pymavlink.dialects.v20 import common as mavlink2

BAD_DATA_ID = mavlink2.MAVLINK_MSG_ID_BAD_DATA
UNKNOWN_ID = mavlink2.MAVLINK_MSG_ID_UNKNOWN


@dataclass
class RxCounters:
    frames: int = 0  # valid frames handed on
    garbage: int = 0  # bytes that are not MAVLink ("bad prefix" runs)
    bad_crc: int = 0
    bad_signature: int = 0  # signing on: unsigned, wrongly signed or replayed
    malformed: int = 0  # wrong length, bad flags, undecodable payload
    truncated: int = 0  # a datagram ending inside a frame
    unknown_id: int = 0  # well-formed frame of a message this dialect does not know
    parser_errors: int = 0  # pymavlink raised (should not happen with robust parsing)
    handler_errors: int = 0  # our handler raised: a bug, counted and reported, never fatal
    foreign: int = 0  # whole frames of another system/component, dropped by their header (fast path)
    unread: int = 0  # valid frames from the FC of messages the service does not read: checked, tlogged, not parsed (fast path)

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def rejected(self) -> int:
        """Bad input: everything but the frames handed on and other systems' frames (ignored, not bad)."""
        return sum(v for k, v in self.as_dict().items() if k not in ("frames", "foreign", "unread"))


# pymavlink has no public way to drop a partial frame, and a new MAVLink object per datagram would
# lose the link's signing state and sequence numbers (and cost more: bench_mavlink's
# mavlink_receive_datagram row). These are the fields MAVLink.__init__ gives the parser's state
# (pymavlink 2.4): discard_partial_frame is the one place that writes them, and
# tests/test_codec.py fails if pymavlink keeps parser state elsewhere or starts from other values.
PARSER_STATE = ("buf", "buf_index", "expected_length", "have_prefix_error")
_EMPTY_EXPECTED = mavlink2.HEADER_LEN_V1 + 2


def discard_partial_frame(mav: mavlink2.MAVLink) -> None:
    """Put `mav`'s parser back in the state of a new one: buffered bytes of a torn frame go."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = _EMPTY_EXPECTED
    mav.have_prefix_error = False  # only used without robust_parsing


def new_mavlink(system_id: int, component_id: int) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


class Receiver:
    """Feeds chunks to a pymavlink parser; valid messages go to on_message(msg, addr, rx_time).

    `tlog` (optional) gets every valid frame with its wall-clock receive time.
    """

    def __init__(self, mav: mavlink2.MAVLink, on_message, tlog=None, on_handler_error=None):
        self.mav = mav
        self.on_message = on_message
        self.tlog = tlog
        self.on_handler_error = on_handler_error
        self.counters = RxCounters()

    def feed(self, data: bytes, addr=None, rx_time: float | None = None, datagram: bool = True) -> None:
        if rx_time is None:
            rx_time = time.monotonic()
        c = self.counters
        if datagram:
            discard_partial_frame(self.mav)
        try:
            msgs = self.mav.parse_buffer(data) or ()
        except Exception:  # robust parsing should prevent this; never let it reach the loop
            c.parser_errors += 1
            discard_partial_frame(self.mav)
            return
        wall_us = None
        for msg in msgs:
            mid = msg.get_msgId()
            if mid == BAD_DATA_ID:
                self._count_bad(msg.reason)
                continue
            if mid == UNKNOWN_ID:
                c.unknown_id += 1
                continue
            wall_us = self.hand_on(msg, addr, rx_time, wall_us)
        if datagram and self.mav.buf_len() > 0:
            c.truncated += 1

    def hand_on(self, msg, addr, rx_time: float, wall_us: int | None = None) -> int | None:
        """A valid frame: counted, written to the tlog (at `wall_us`, taken now if None), given to
        on_message (an exception there is counted and reported, never raised). Returns the tlog
        time, so that a datagram's frames share one."""
        c = self.counters
        c.frames += 1
        if self.tlog is not None:
            if wall_us is None:
                wall_us = time.time_ns() // 1000
            self.tlog.write(wall_us, msg.get_msgbuf())
        try:
            self.on_message(msg, addr, rx_time)
        except Exception as exc:
            c.handler_errors += 1
            if self.on_handler_error is not None:
                self.on_handler_error(msg, exc)
        return wall_us

    def _count_bad(self, reason: str) -> None:
        c = self.counters
        r = str(reason).lower()
        if "prefix" in r:
            c.garbage += 1
        elif "crc" in r:
            c.bad_crc += 1
        elif "signature" in r:
            c.bad_signature += 1
        else:
            c.malformed += 1
