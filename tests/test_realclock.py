"""RealClock (the service's real-time wait) receives at any control rate, and the UDP link it
reads after sleeping keeps each datagram's arrival time."""

import asyncio
import socket
import time

import pytest

from hexa_offboard import eventloop
from hexa_offboard.mavlink.connection import open_link
from hexa_offboard.mavlink.endpoint import parse_connection
from hexa_offboard.offboard import RealClock

LOOPS = ["asyncio"] + (["uvloop"] if eventloop.resolve("auto") == "uvloop" else [])


class _Collect(asyncio.DatagramProtocol):
    def __init__(self):
        self.got = []

    def datagram_received(self, data, addr):
        self.got.append(data)


class _Link:  # a link the clock cannot read itself (no drain): the event loop's turns must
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
    # the wait sleeps the thread, not the loop: only its turns after the sleep read this link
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


@pytest.mark.parametrize("loop", LOOPS)
def test_datagrams_read_after_the_sleep_keep_their_arrival_time_and_the_burst_is_read_in_one_wait(loop):
    """The wait reads the UDP link once, after sleeping: a datagram that came early in the
    period is delivered with the kernel's arrival stamp, not the (later) time it was read."""

    async def main():
        got = []
        link = await open_link(parse_connection("udpin:127.0.0.1:0"), lambda d, a, t: got.append((d, t, time.monotonic())))
        clock = RealClock()
        clock.attach(link)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            # Linux turns arrival stamping on lazily (net_enable_timestamp() defers it to a work
            # queue when no socket had it): until then a datagram is stamped when it is read.
            # Probe until a datagram that waited comes out stamped before it was read.
            for _ in range(1000):
                tx.sendto(b"probe", link.local_address)
                time.sleep(0.002)
                link.drain(1)
                if got and got[-1][1] < got[-1][2] - 0.001:
                    break
            got.clear()
            before = time.monotonic()
            for k in range(5):
                tx.sendto(b"telemetry %d" % k, link.local_address)
            sent = time.monotonic()
            deadline = sent + 0.05  # the datagrams wait in the socket while the thread sleeps
            await clock.wait_until(deadline)
            return got, before, sent, deadline
        finally:
            tx.close()
            link.close()

    got, before, sent, deadline = eventloop.run(main(), loop)
    assert [d for d, _, _ in got] == [b"telemetry %d" % k for k in range(5)]
    for _, rx_time, read_at in got:
        assert before - 1e-3 <= rx_time <= sent + 1e-3, (got, before, sent)  # when it came (kernel clock vs ours: within a ms)
        assert read_at >= deadline - 0.01 > rx_time  # read at the end of the wait, well after it came
