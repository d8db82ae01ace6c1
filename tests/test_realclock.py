"""RealClock (the service's real-time wait) keeps the event loop receiving at any control rate."""

import asyncio
import socket
import time

import pytest

from hexa_offboard import eventloop
from hexa_offboard.offboard import COARSE_MARGIN_S, RealClock

LOOPS = ["asyncio"] + (["uvloop"] if eventloop.resolve("auto") == "uvloop" else [])


class _Collect(asyncio.DatagramProtocol):
    def __init__(self):
        self.got = []

    def datagram_received(self, data, addr):
        self.got.append(data)


class _Link:  # what RealClock.attach reads from a link: its asyncio transport
    transport = None


async def _ticks_until_all_received(period: float, burst: int, max_ticks: int = 500):
    """Send `burst` datagrams, then run the service's wait for up to max_ticks deadlines."""
    loop = asyncio.get_running_loop()
    proto = _Collect()
    link = _Link()
    link.transport, _ = await loop.create_datagram_endpoint(lambda: proto, local_addr=("127.0.0.1", 0))
    port = link.transport.get_extra_info("sockname")[1]
    clock = RealClock()
    clock.attach(link)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(burst):
            tx.sendto(b"telemetry %d" % k, ("127.0.0.1", port))
        deadline = time.monotonic() + period
        for tick in range(1, max_ticks + 1):
            await clock.wait_until(deadline)  # what the service does between two ticks
            if len(proto.got) == burst:
                return tick, proto.got
            deadline += period
        return None, proto.got
    finally:
        tx.close()
        link.transport.close()


@pytest.mark.parametrize("loop", LOOPS)
def test_a_1khz_loop_still_receives_a_burst(loop):
    # A 1 ms period is shorter than the coarse margin: the wait never sleeps in asyncio, and
    # before the select-based fine wait the loop never read its socket at all.
    assert 1e-3 < COARSE_MARGIN_S
    ticks, got = eventloop.run(_ticks_until_all_received(1e-3, burst=6), loop)
    assert got == [b"telemetry %d" % k for k in range(6)]
    assert ticks is not None


@pytest.mark.parametrize("loop", LOOPS)
def test_a_250hz_loop_receives_and_the_wait_ends_after_its_deadline(loop):
    async def main():
        ticks, got = await _ticks_until_all_received(4e-3, burst=3)
        clock = RealClock()  # no link: plain sleep, then the spin
        deadline = time.monotonic() + 2e-3
        await clock.wait_until(deadline)
        return ticks, got, time.monotonic() - deadline

    ticks, got, after = eventloop.run(main(), loop)
    assert len(got) == 3 and ticks is not None
    assert after >= 0.0  # never early: the spin ends on the deadline, not before
