"""Realtime pacing reads the links at the simulator's wake-ups (sim/server.py, _PolledLink).

It must give the core each datagram as if the simulator had woken for it: at the simulated time
it arrived, oldest first across links. These tests check that on a recording core with arrival
times we choose, and the socket's reading on real loopback datagrams. Nothing here depends on
how fast the machine is.
"""

from __future__ import annotations

import asyncio
import socket
import time

import pytest

from sim import server
from sim.client import loopback_config


class _RecordingCore:
    """Stands in for SimCore: advance() moves time in 1 ms steps as the real one does."""

    dt = 0.001

    def __init__(self):
        self.time = 0.0
        self.events = []

    def advance(self, until):
        while self.time + 0.5 * self.dt <= until:
            self.time = round(self.time + self.dt, 9)
        self.events.append(("advance", until))

    def receive(self, link, data, addr):
        self.events.append(("receive", link, data, self.time))


class _ScriptedLink:
    def __init__(self, items):
        self.items = items

    def read(self, name, limit, now, realtime_to_now, out):
        out.extend((t, name, data, ("127.0.0.1", 1)) for t, data in self.items[:limit])
        return 0


def _simulator(links: dict, wall_anchor=100.0, sim_anchor=0.0, speed=1.0):
    sim = server.Simulator(loopback_config(None, lockstep_step=None))
    sim.core = _RecordingCore()
    sim._loop = type("Loop", (), {"time": staticmethod(lambda: wall_anchor + 1.0)})()
    sim._anchor_wall, sim._anchor_sim, sim._speed = wall_anchor, sim_anchor, speed
    sim._transports = links
    return sim


def test_each_datagram_reaches_the_core_at_its_arrival_oldest_first_across_links():
    sim = _simulator({
        "companion": _ScriptedLink([(100.0031, b"c1"), (100.0052, b"c2")]),
        "gcs": _ScriptedLink([(100.0008, b"g1"), (100.0040, b"g2")]),
    })  # fmt: skip
    sim._receive_arrived()
    got = [(e[1], e[2], e[3]) for e in sim.core.events if e[0] == "receive"]
    # the core's clock at each receive: the last 1 ms step at or before the arrival (what waking
    # for the datagram would have given); the order is by arrival, not by link
    assert got == [("gcs", b"g1", 0.001), ("companion", b"c1", 0.003), ("gcs", b"g2", 0.004), ("companion", b"c2", 0.005)]
    advances = [e[1] for e in sim.core.events if e[0] == "advance"]
    assert advances == pytest.approx([0.0008, 0.0031, 0.0040, 0.0052])


def test_speed_maps_the_wall_time_of_arrival_to_simulated_time():
    sim = _simulator({"companion": _ScriptedLink([(100.002, b"a")])}, speed=4.0, sim_anchor=10.0)
    sim.core.time = 10.0
    sim._receive_arrived()
    assert sim.core.events[-1] == ("receive", "companion", b"a", pytest.approx(10.008))


def test_a_simulator_far_behind_does_not_step_a_whole_backlog_before_receiving():
    """More than MAX_LAG behind: the datagram is taken at most MAX_LAG ahead of the core, and
    _catch_up's overrun handling decides the rest (as it did when the loop read on arrival)."""
    sim = _simulator({"companion": _ScriptedLink([(100.9, b"late")])})
    sim._receive_arrived()
    assert sim.core.events[0] == ("advance", pytest.approx(server.MAX_LAG))


def test_nothing_waiting_moves_nothing():
    sim = _simulator({"companion": _ScriptedLink([])})
    sim._receive_arrived()
    assert sim.core.events == []


def test_the_socket_gives_datagrams_in_order_with_kernel_arrival_times_up_to_its_limit():
    async def read(link, limit):
        loop = asyncio.get_running_loop()
        now, out = loop.time(), []
        assert link.read("companion", limit, now, now - time.time(), out) == 0
        return now, out

    async def scenario():
        loop = asyncio.get_running_loop()
        link = await server._PolledLink.bind(loop, ("127.0.0.1", 0))
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        dest = link.get_extra_info("sockname")
        try:
            # Linux turns receive stamping on lazily (a work queue away); until then a datagram
            # is taken as arriving when it is read. Wait until a stamp shows, then measure.
            for _ in range(100):
                tx.sendto(b"prime", dest)
                await asyncio.sleep(0.01)
                now, got = await read(link, 10)
                if got and got[-1][0] < now - 0.005:
                    break
            else:
                pytest.fail("no kernel receive stamps after 100 tries")
            before = loop.time()
            for k in range(3):
                tx.sendto(bytes([k]) * 10, dest)
            await asyncio.sleep(0.01)  # the stamps stay those of the arrivals
            now, first = await read(link, 2)
            _, rest = await read(link, 10)
            _, again = await read(link, 10)
            return before, now, first, rest, again, tx.getsockname()
        finally:
            tx.close()
            link.close()

    before, now, first, rest, again, tx_addr = asyncio.run(scenario())
    assert [d for _, _, d, _ in first] == [b"\x00" * 10, b"\x01" * 10] and [d for _, _, d, _ in rest] == [b"\x02" * 10]
    assert again == []
    assert all(addr[1] == tx_addr[1] and name == "companion" for _, name, _, addr in first + rest)
    arrivals = [t for t, *_ in first + rest]
    # the kernel's stamps (CLOCK_REALTIME, shifted to the loop's clock), not the read's
    assert arrivals == sorted(arrivals) and all(before - 0.002 <= t < now - 0.005 for t in arrivals)
