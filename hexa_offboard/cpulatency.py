"""A CPU wake-up latency request (Linux PM QoS), held while the service flies.

Between ticks the control loop's core goes idle, and the idle state it picks decides what the
next tick costs. A deep state (a power-gated core on a Jetson-class board; on a virtual machine,
a halted vCPU that the host takes away) takes time to leave and loses the caches, so every tick
starts cold. Measured on this project's 2-core VM (Firecracker, cpuidle driver haltpoll): the
service at 250 Hz took 236-372 us of CPU a tick, and 188-229 us while it held 0
(docs/performance.md, "Idle states").

While /dev/cpu_dma_latency is held open with a value written to it, the kernel keeps every CPU
out of the idle states whose exit latency is longer (the kernel's
Documentation/power/pm_qos_interface.rst: "As long as the device node is held open that process
has a registered request on the parameter"; the value is an s32 in microseconds; reading the
node gives the limit in force, the smallest request of all). 0 leaves only polling, which is
what rt-tests' cyclictest holds by default. The price is power: idle cores poll or stay in
shallow states, for every process on the machine, until the request is closed.

Opening the node needs write access (root, or a udev rule); with read access too, the limit in
force is read back for the summary. When the request cannot be held the
service says why once and flies without it: it is a way to spend less CPU a tick, not a safety
function.
"""

from __future__ import annotations

import os
import struct

DEVICE = "/dev/cpu_dma_latency"


def can_request() -> bool:
    """Whether this process could hold a request (for `hexa-offboard check`, before a flight)."""
    return os.access(DEVICE, os.W_OK)


class CpuLatencyRequest:
    def __init__(self, latency_us: int, device: str | None = None):
        if not 0 <= latency_us <= 2**31 - 1:
            raise ValueError(f"a CPU latency request is 0 .. 2^31-1 us, not {latency_us}")
        self.latency_us = latency_us
        self.device = device or DEVICE
        self.why_not: str | None = None  # why the request is not held, once open() failed
        self.limit_us: int | None = None  # the limit in force once held (the smallest request)
        self.was_held = False  # for the summary, written after close()
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def open(self) -> str:
        """Register the request; returns the sentence for the event log (held, or why not)."""
        cloexec = getattr(os, "O_CLOEXEC", 0)
        try:
            try:
                fd = os.open(self.device, os.O_RDWR | cloexec)
            except PermissionError:  # write access is all a request needs; the read-back is a bonus
                fd = os.open(self.device, os.O_WRONLY | cloexec)
        except OSError as exc:
            return self._not_held(exc)
        try:
            if os.write(fd, struct.pack("=i", self.latency_us)) != 4:
                raise OSError(0, "short write")
        except OSError as exc:
            os.close(fd)
            return self._not_held(exc)
        self._fd = fd
        self.was_held = True
        self.limit_us = self._read_limit()
        limit = "" if self.limit_us is None else f"; limit in force {self.limit_us} us"
        return f"CPU wake-up latency request held: {self.latency_us} us{limit} (idle CPUs stay in shallow states: more power, until the service stops)"

    def _not_held(self, exc: OSError) -> str:
        self.why_not = f"{self.device}: {exc.strerror or exc}"
        return f"CPU wake-up latency request of {self.latency_us} us not held ({self.why_not}); flying without it"

    def _read_limit(self) -> int | None:
        try:
            os.lseek(self._fd, 0, os.SEEK_SET)  # a stand-in file; the kernel's node ignores it
            data = os.read(self._fd, 4)
        except OSError:
            return None
        return struct.unpack("=i", data)[0] if len(data) == 4 else None

    def close(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.close(fd)  # the kernel drops the request with its last open file
            except OSError:
                pass

    def summary(self) -> dict:
        return {"asked_us": self.latency_us, "held": self.was_held, "limit_us": self.limit_us, "why_not": self.why_not}
