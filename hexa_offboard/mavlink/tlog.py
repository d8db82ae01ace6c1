"""The .tlog format pymavlink's mavlogdump.py and QGroundControl read: for every packet, an
8-byte big-endian timestamp (microseconds since the Unix epoch) followed by the raw frame."""

from __future__ import annotations

import struct
import time

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Buffered so a write costs a memcpy in the control loop; flush() now and then."""

    def __init__(self, path: str, buffer_bytes: int = 1 << 16):
        self.path = path
        self._fh = open(path, "wb", buffering=buffer_bytes)
        self.packets = 0

    def write(self, wall_us: int | None, frame: bytes) -> None:
        if self._fh is None:
            return
        if wall_us is None:
            wall_us = time.time_ns() // 1000
        self._fh.write(_STAMP.pack(wall_us) + bytes(frame))
        self.packets += 1

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
