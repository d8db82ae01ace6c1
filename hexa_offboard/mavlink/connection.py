"""The links that carry MAVLink bytes under asyncio, one per kind of `Endpoint`
(connection strings are parsed by the pure `hexa_offboard.mavlink.endpoint`).

Transports never block the event loop and never queue stale packets without bound: a packet
that cannot be sent now is dropped and counted, because a late actuator command is worse than
none. Every received chunk goes to `on_data(data, addr, rx_time)` with `rx_time` in
time.monotonic()'s seconds: when it arrived (UDP read by `drain`: the kernel's SO_TIMESTAMPNS
stamp, so a datagram read a tick after it came is not made younger) or else when it was read;
`datagram=True` tells the receiver that a chunk holds whole frames.
"""

from __future__ import annotations

import asyncio
import errno
import os
import socket
import struct
import time
from dataclasses import dataclass, field

from hexa_offboard.errors import HexaError
from hexa_offboard.mavlink.endpoint import Endpoint, baud_constant

MAX_PENDING_BYTES = 4096  # stream transports: drop rather than queue more than this
# UDP receive when the event loop reads the socket: datagrams read per loop turn (one loop
# iteration costs several times a datagram's parse); bounded so that a flood cannot hold the
# loop, and its timers (the control tick), for more than about a millisecond.
DRAIN_PER_CALLBACK = 16
MAX_DATAGRAM = 65535
TCP_RECONNECT_S = 1.0


@dataclass
class LinkCounters:
    rx_chunks: int = 0
    rx_bytes: int = 0
    tx_packets: int = 0
    tx_bytes: int = 0
    tx_dropped: int = 0  # could not be sent now (no peer yet, not connected, buffer full)
    tx_errors: int = 0  # the OS refused (e.g. ICMP port unreachable)
    reconnects: int = 0
    kernel_drops: int = 0  # UDP: datagrams the kernel dropped (socket filter, full buffer); read at close
    last_error: str = field(default="")


class Link:
    """Base class: an open transport. Subclasses fill in open/send/close."""

    def __init__(self, endpoint: Endpoint, on_data):
        self.endpoint = endpoint
        self.on_data = on_data
        self.counters = LinkCounters()
        self.closed = False

    async def open(self) -> "Link":
        raise NotImplementedError

    def send(self, data: bytes) -> bool:
        raise NotImplementedError

    def set_peer(self, addr) -> None:
        """Where replies go (only meaningful for udpin)."""

    def pin(self, addr) -> str:
        """Talk to `addr` only from now on (the flight controller, once heard); returns what was done."""
        return "stream link: one peer by construction"

    def close(self) -> None:
        self.closed = True

    def _deliver(self, data: bytes, addr, rx_time: float | None = None) -> None:
        c = self.counters
        c.rx_chunks += 1
        c.rx_bytes += len(data)
        self.on_data(data, addr, time.monotonic() if rx_time is None else rx_time)


async def open_link(endpoint: Endpoint, on_data) -> Link:
    """Open the transport for `endpoint`; HexaError (exit 1) with the OS's reason if it fails."""
    cls = {"udpin": UdpLink, "udpout": UdpLink, "tcp": TcpLink, "serial": SerialLink}[endpoint.kind]
    link = cls(endpoint, on_data)
    try:
        return await link.open()
    except OSError as exc:
        raise HexaError(f"cannot open link {endpoint.text!r} ({endpoint.describe()}): {exc.strerror or exc}") from None


# ----------------------------------------------------------------------------------- UDP


class UdpLink(Link):
    """A non-blocking UDP socket of our own (not an asyncio transport): the event loop reads it
    (`listen`) until a clock that reads it itself takes it over (`unlisten`: offboard.RealClock
    drains it once a tick after sleeping). Either way every datagram goes through `drain`,
    which delivers the kernel's arrival stamp (SO_TIMESTAMPNS) as rx_time."""

    def __init__(self, endpoint, on_data):
        super().__init__(endpoint, on_data)
        self.sock = None
        self._stamped = False  # SO_TIMESTAMPNS on: drain() delivers the kernel's arrival times
        self._listening = False
        self.peer = None if endpoint.kind == "udpin" else (endpoint.host, endpoint.port)
        self.pinned = endpoint.kind != "udpin"

    async def open(self):
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        infos = await loop.getaddrinfo(ep.host, ep.port, type=socket.SOCK_DGRAM)
        family, _, proto, _, addr = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM, proto)
        try:
            sock.setblocking(False)
            if ep.kind == "udpin":
                sock.bind(addr)
            else:
                sock.connect(addr)
        except OSError:
            sock.close()
            raise
        # the kernel stamps each datagram's arrival: drain() may read it a tick later (Linux
        # turns stamping on lazily, a work queue away: until then a datagram is stamped when
        # it is read, a tick young at most)
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self._stamped = True
        except OSError:
            pass
        self.sock = sock
        self.listen()
        return self

    def listen(self) -> None:
        """The event loop reads the socket whenever a datagram is waiting."""
        if self.sock is not None and not self._listening:
            asyncio.get_running_loop().add_reader(self.sock.fileno(), self.drain, DRAIN_PER_CALLBACK)
            self._listening = True

    def unlisten(self) -> None:
        """The event loop no longer reads (nor wakes for) the socket: the caller drains it."""
        if self._listening:
            asyncio.get_running_loop().remove_reader(self.sock.fileno())
            self._listening = False

    def drain(self, limit: int, until: float | None = None) -> int:
        """Read and deliver up to `limit` datagrams waiting in the socket (stopping early once
        time.monotonic() passes `until`); returns how many. offboard.RealClock calls it once a
        tick after sleeping through whatever arrived; the event loop's reader calls it when
        the loop reads the socket. A burst is read in one go, never a loop turn per datagram."""
        rx = self.sock
        if rx is None or self.closed:
            return 0
        n = 0
        deliver, clock, stamped = self._deliver, time.monotonic, self._stamped
        recvmsg, recvfrom = rx.recvmsg, rx.recvfrom
        realtime_to_monotonic = clock() - time.time() if stamped else 0.0
        while n < limit:
            rx_time = None
            try:
                if stamped:
                    data, anc, _, addr = recvmsg(MAX_DATAGRAM, TIMESTAMP_SPACE)
                    if anc:
                        rx_time = min(kernel_stamp(anc[0][2]) + realtime_to_monotonic, clock())
                else:
                    data, addr = recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable reported on a connected socket
                self.counters.tx_errors += 1
                self.counters.last_error = str(exc)
                break
            n += 1
            deliver(data, addr, rx_time)
            if until is not None and clock() >= until:
                break
        return n

    @property
    def local_address(self):
        return self.sock.getsockname() if self.sock is not None else None

    def set_peer(self, addr):
        if self.endpoint.kind == "udpin" and not self.pinned:
            self.peer = addr

    def pin(self, addr) -> str:
        """udpin: replies go to `addr` for good, and the socket is connect()ed to it, so the
        kernel drops datagrams from any other address before Python sees them (a flood or a
        forger elsewhere costs nothing and cannot move our destination). udpout: connected to
        the configured address from the start."""
        if self.endpoint.kind != "udpin":
            return f"connected to {self.endpoint.host}:{self.endpoint.port} from the start"
        self.peer, self.pinned = tuple(addr[:2]), True
        if self.sock is None:
            return f"replies to {self.peer[0]}:{self.peer[1]} only"
        self.sock.connect(self.peer)
        return f"socket connected to {self.peer[0]}:{self.peer[1]}: datagrams from elsewhere are dropped by the kernel"

    def filter_ids(self, system_id: int, component_id: int) -> str:
        """Have the kernel drop datagrams whose first frame is a MAVLink 2 frame of another system
        or component (a classic BPF socket filter, Linux): a flood of them from the flight
        controller's own address (a router multiplexing vehicles) then never takes receive
        buffer space from the flight controller's packets, nor wakes the service. A datagram
        holding more than one frame is let through whole (the fast path's header pre-filter
        sorts it out), and so is anything that is not MAVLink 2. Returns what was done."""
        sock = self.sock
        if sock is None:
            return "no socket filter (no socket)"
        try:
            attach_id_filter(sock, system_id, component_id)
        except (OSError, AttributeError, ValueError) as exc:
            return f"no socket filter ({exc})"
        return f"kernel filter: MAVLink 2 datagrams of other systems than {system_id}/{component_id} dropped"

    def send(self, data):
        c = self.counters
        if self.sock is None or self.closed or self.peer is None:
            c.tx_dropped += 1
            return False
        try:
            if self.pinned:
                self.sock.send(data)  # connected to the peer
            else:
                self.sock.sendto(data, self.peer)
        except (BlockingIOError, InterruptedError):  # the send buffer is full: drop, never queue
            c.tx_dropped += 1
            return False
        except OSError as exc:  # e.g. ICMP port unreachable reported on a connected socket
            c.tx_errors += 1
            c.last_error = str(exc)
            return False
        c.tx_packets += 1
        c.tx_bytes += len(data)
        return True

    def kernel_drops(self) -> int | None:
        """The socket's drop count (Linux SO_MEMINFO: the id filter's and a full buffer's)."""
        if self.sock is None:
            return None
        try:
            raw = self.sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * 16)
        except OSError:
            return None
        return int.from_bytes(raw[4 * SK_MEMINFO_DROPS : 4 * SK_MEMINFO_DROPS + 4], "little") if len(raw) >= 4 * (SK_MEMINFO_DROPS + 1) else None

    def close(self):
        drops = self.kernel_drops()
        if drops is not None:
            self.counters.kernel_drops = drops
        super().close()
        if self.sock is not None:
            try:
                self.unlisten()
            except RuntimeError:  # closed after its event loop
                pass
            self.sock.close()
            self.sock = None


SO_ATTACH_FILTER = 26  # Linux
SO_TIMESTAMPNS = 35  # Linux (SO_TIMESTAMPNS_OLD, asm-generic/socket.h): arrival as a CLOCK_REALTIME timespec
TIMESTAMP_SPACE = socket.CMSG_SPACE(16)


def kernel_stamp(payload: bytes) -> float:
    """SCM_TIMESTAMPNS' timespec in seconds: two longs, 64-bit or (32-bit ARM boards) 32-bit."""
    sec, nsec = struct.unpack_from("qq" if len(payload) >= 16 else "ii", payload)
    return sec + nsec * 1e-9


SO_MEMINFO, SK_MEMINFO_DROPS = 55, 8  # Linux: the socket's memory counters, the 9th is drops
UDP_HEADER = 8  # a UDP socket's filter sees the UDP header, then the payload


def id_filter_program(system_id: int, component_id: int) -> list[tuple[int, int, int, int]]:
    """The classic BPF program of UdpLink.filter_ids as (code, jt, jf, k): accept a datagram too
    short to hold the ids (the receive path counts it), one that does not start with 0xFD, a
    frame of `system_id`/`component_id`, or a datagram longer than its first frame; drop the rest."""
    ldb, jeq, jgt_k, jgt_x, and_k, add_k, tax, ld_len, ja, ret = 0x30, 0x15, 0x25, 0x2D, 0x54, 0x04, 0x07, 0x80, 0x05, 0x06
    u = UDP_HEADER
    return [
        (ld_len, 0, 0, 0), (jgt_k, 0, 17, u + 6),             # 0-1   no component id byte: accept
        (ldb, 0, 0, u + 0), (jeq, 0, 15, 0xFD),               # 2-3   not MAVLink 2: accept
        (ldb, 0, 0, u + 5), (jeq, 0, 2, system_id),           # 4-5   system id
        (ldb, 0, 0, u + 6), (jeq, 11, 0, component_id),       # 6-7   component id: ours, accept
        (ldb, 0, 0, u + 2), (and_k, 0, 0, 1), (jeq, 0, 3, 0),  # 8-10  signed?
        (ldb, 0, 0, u + 1), (add_k, 0, 0, u + 12), (ja, 0, 0, 2),       # 11-13 first frame's end
        (ldb, 0, 0, u + 1), (add_k, 0, 0, u + 12 + 13),                 # 14-15 (signed)
        (tax, 0, 0, 0), (ld_len, 0, 0, 0), (jgt_x, 0, 1, 0),  # 16-18 more than one frame: accept
        (ret, 0, 0, 0xFFFFFFFF), (ret, 0, 0, 0),               # 19 accept, 20 drop
    ]  # fmt: skip


def attach_id_filter(sock, system_id: int, component_id: int) -> None:
    import ctypes
    import struct as _struct

    prog = id_filter_program(system_id, component_id)
    insns = ctypes.create_string_buffer(b"".join(_struct.pack("HBBI", *i) for i in prog))
    fprog = _struct.pack("HL", len(prog), ctypes.addressof(insns))
    sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)


# ----------------------------------------------------------------------------------- TCP


class _TcpProtocol(asyncio.Protocol):
    def __init__(self, link: "TcpLink"):
        self.link = link

    def data_received(self, data):
        self.link._deliver(data, self.link.peer)

    def connection_lost(self, exc):
        self.link._lost(exc)


class TcpLink(Link):
    def __init__(self, endpoint, on_data):
        super().__init__(endpoint, on_data)
        self.transport = None
        self.peer = (endpoint.host, endpoint.port)
        self._reconnect_task = None

    async def open(self):
        await self._connect()
        return self

    async def _connect(self):
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_connection(lambda: _TcpProtocol(self), self.endpoint.host, self.endpoint.port)
        sock = self.transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # a command must not wait for Nagle

    def _lost(self, exc):
        self.transport = None
        if exc is not None:
            self.counters.last_error = str(exc)
        if not self.closed and self._reconnect_task is None:
            self._reconnect_task = asyncio.get_running_loop().create_task(self._reconnect())

    async def _reconnect(self):
        try:
            while not self.closed and self.transport is None:
                await asyncio.sleep(TCP_RECONNECT_S)
                try:
                    await self._connect()
                    self.counters.reconnects += 1
                except OSError as exc:
                    self.counters.last_error = str(exc)
        finally:
            self._reconnect_task = None

    def send(self, data):
        c = self.counters
        t = self.transport
        if t is None or self.closed or t.get_write_buffer_size() > MAX_PENDING_BYTES:
            c.tx_dropped += 1
            return False
        t.write(data)
        c.tx_packets += 1
        c.tx_bytes += len(data)
        return True

    def close(self):
        super().close()
        if self._reconnect_task is not None:
            self._reconnect_task.cancel()
        if self.transport is not None:
            self.transport.close()


# -------------------------------------------------------------------------------- serial


class SerialLink(Link):
    """A tty in raw mode, 8N1, no flow control, read and written non-blocking from the loop."""

    def __init__(self, endpoint, on_data):
        super().__init__(endpoint, on_data)
        self.fd = -1
        self.peer = endpoint.device
        self._pending = bytearray()
        self._writer_armed = False

    async def open(self):
        import termios
        import tty

        fd = os.open(self.endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = baud_constant(self.endpoint.baud)
            attrs[4] = attrs[5] = speed  # ispeed, ospeed
            attrs[2] = (attrs[2] & ~(termios.CRTSCTS | termios.CSTOPB | termios.PARENB)) | termios.CLOCAL | termios.CREAD
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(fd)
            raise HexaError(f"cannot configure serial port {self.endpoint.device}: {exc}") from None
        self.fd = fd
        asyncio.get_running_loop().add_reader(fd, self._readable)
        return self

    def _readable(self):
        try:
            data = os.read(self.fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:  # device unplugged: stop reading; the service sees silence
            self.counters.last_error = str(exc)
            self._detach()
            return
        if data:
            self._deliver(data, self.peer)

    def send(self, data):
        c = self.counters
        if self.fd < 0 or self.closed:
            c.tx_dropped += 1
            return False
        if self._pending:
            if len(self._pending) + len(data) > MAX_PENDING_BYTES:
                c.tx_dropped += 1
                return False
            self._pending += data
        else:
            try:
                n = os.write(self.fd, data)
            except BlockingIOError:
                n = 0
            except OSError as exc:
                c.tx_errors += 1
                c.last_error = str(exc)
                return False
            if n < len(data):
                self._pending += data[n:]  # finish this frame later: a torn frame is garbage
        if self._pending and not self._writer_armed:
            asyncio.get_running_loop().add_writer(self.fd, self._writable)
            self._writer_armed = True
        c.tx_packets += 1
        c.tx_bytes += len(data)
        return True

    def _writable(self):
        try:
            n = os.write(self.fd, self._pending)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno != errno.EINTR:
                self.counters.tx_errors += 1
                self.counters.last_error = str(exc)
                self._pending.clear()
            n = 0
        del self._pending[:n]
        if not self._pending:
            asyncio.get_running_loop().remove_writer(self.fd)
            self._writer_armed = False

    def _detach(self):
        if self.fd >= 0:
            loop = asyncio.get_running_loop()
            loop.remove_reader(self.fd)
            if self._writer_armed:
                loop.remove_writer(self.fd)
                self._writer_armed = False
            os.close(self.fd)
            self.fd = -1

    def close(self):
        super().close()
        self._detach()
