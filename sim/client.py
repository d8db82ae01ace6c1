"""A small synchronous MAVLink/UDP client, as a script or a test would talk to the simulator.

    c = MavClient()                      # binds 127.0.0.1:<free port>, sysid 255 / compid 190
    c.connect(("127.0.0.1", 14580))      # the simulator's link address
    c.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    ack = c.wait_for("COMMAND_ACK")

Under lockstep pacing, `tick()` sends one datagram holding the given messages plus a TIMESYNC
request and waits for the TIMESYNC answer, so each call advances simulated time by exactly one
step and returns the simulated time (s) at which the datagram was handled.

`MavClient(signing=SigningConfig(...))` signs what it sends and checks what it receives
(`c.signing.counters` counts what it refused).
"""

from __future__ import annotations

import math
import select
import socket
import time

from pymavlink.dialects.v20 import common as mav

from hexa_offboard.signing import SigningConfig, apply_signing


class MavClient:
    def __init__(self, sysid: int = 255, compid: int = 190, host: str = "127.0.0.1",
                 signing: SigningConfig | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.signing = apply_signing(self.mav, signing or SigningConfig(), time.time())
        self.peer: tuple | None = None
        self.received: list = []  # every message parsed so far, in arrival order
        self.step_markers = 0  # lockstep step markers seen (sim/server.py), kept out of `received`
        self._ts = 0

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def connect(self, addr) -> None:
        self.peer = tuple(addr)

    def close(self) -> None:
        self.sock.close()

    # -- sending --------------------------------------------------------------------------
    def send(self, *msgs) -> None:
        """All messages in one datagram (bytes: a frame packed already, sent as it is)."""
        parts = []
        for m in msgs:
            if isinstance(m, (bytes, bytearray)):
                parts.append(bytes(m))
                continue
            parts.append(m.pack(self.mav))
            self.mav.seq = (self.mav.seq + 1) % 256  # pack() does not advance the sequence
        self.send_raw(b"".join(parts))

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.peer)

    def command_long(self, command: int, *params: float, target=(1, 1)) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target[0], target[1], command, 0, *p))

    def actuator_target(self, controls, target_system: int = 1):
        c = list(controls) + [0.0] * (8 - len(controls))
        return self.mav.set_actuator_control_target_encode(0, 0, target_system, 1, c)

    def timesync_request(self):
        self._ts += 1
        return self.mav.timesync_encode(0, self._ts)

    # -- receiving ------------------------------------------------------------------------
    def poll(self, timeout: float = 0.0) -> list:
        """What has arrived: waits up to `timeout` s for the first datagram (a step marker
        counts, though it is not returned), then takes only what is already waiting."""
        out = []
        deadline = time.monotonic() + timeout
        read = False  # once a datagram has come (a step marker too), take only what is waiting
        while True:
            remaining = max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select([self.sock], [], [], 0.0 if read else remaining)
            if not ready:
                break
            data, _ = self.sock.recvfrom(65536)
            read = True
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "SYSTEM_TIME" and m.time_unix_usec == 0:
                    self.step_markers += 1  # the lockstep simulator's step marker: not traffic
                elif m.get_type() != "BAD_DATA":
                    out.append(m)
        self.received.extend(out)
        return out

    def wait_for(self, kind: str, predicate=None, timeout: float = 10.0, tick=None, since: int | None = None):
        """The first `kind` message (matching predicate) received after index `since` of
        `received` (default: from now on); `tick()` is called between polls (lockstep needs the
        client to move time). Raises TimeoutError."""
        deadline = time.monotonic() + timeout
        seen = len(self.received) if since is None else since
        while time.monotonic() < deadline:
            self.poll(0.0 if tick else 0.05)
            for m in self.received[seen:]:  # including what tick() read
                if m.get_type() == kind and (predicate is None or predicate(m)):
                    return m
            seen = len(self.received)
            if tick is not None:
                tick()
        raise TimeoutError(f"no {kind} within {timeout} s")

    def tick(self, *msgs, timeout: float = 2.0) -> float:
        """Lockstep: one datagram (msgs + TIMESYNC), wait for its answer; simulated time or NaN
        if the answer was lost (fault injection)."""
        req = self.timesync_request()
        ts = req.ts1
        self.send(*msgs, req)
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            for m in self.poll(min(0.05, remaining)):
                if m.get_type() == "TIMESYNC" and m.ts1 == ts and m.tc1 != 0:
                    return m.tc1 * 1e-9
        return math.nan

    def step(self, *msgs, timeout: float = 2.0) -> bool:
        """Lockstep: one datagram (msgs + TIMESYNC), then wait for the simulator's step marker,
        which goes to whoever sent the datagram, partner or not (a link answers only its first
        sender: sim/config.py PARTNER_RULES). False if no marker came within `timeout`."""
        markers = self.step_markers
        self.send(*msgs, self.timesync_request())
        deadline = time.monotonic() + timeout
        while self.step_markers == markers and (remaining := deadline - time.monotonic()) > 0:
            self.poll(min(0.05, remaining))
        return self.step_markers > markers

    def of(self, kind: str) -> list:
        return [m for m in self.received if m.get_type() == kind]

    def clear(self) -> None:
        self.received.clear()


def loopback_config(companion_port: int | None, airframe: str | None = None, lockstep_step: float | None = 0.01, **simulator):
    """A SimConfig for tests and demos: every socket on 127.0.0.1, the simulator on free ports,
    its companion link sending to `companion_port` (None: to whoever talks to it first, for a
    client that sends before it listens), no GCS destination. lockstep_step=None gives
    real-time pacing (pass pacing={'mode': 'realtime', 'speed': k} for faster than real time).
    Extra keyword arguments are `simulator:` keys, checked like the YAML."""
    import os

    from sim.config import config_from_data

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    airframe = airframe or os.path.join(root, "config", "airframes", "tilted_hex_1p5kg.yaml")
    section = {
        "links": {
            "companion": {"bind": "127.0.0.1:0"} if companion_port is None else {"bind": "127.0.0.1:0", "send_to": f"127.0.0.1:{companion_port}"},
            "gcs": {"bind": "127.0.0.1:0"},
        },
    }
    if lockstep_step is not None:
        section["pacing"] = {"mode": "lockstep", "lockstep_step": lockstep_step}
    section.update(simulator)
    return config_from_data({"airframe": airframe, "simulator": section}, source="<loopback_config>")
