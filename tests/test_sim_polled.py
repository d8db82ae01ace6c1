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
    """Stands in for SimCore: advance() moves time in 1 ms steps as the real one does; a
    datagram b"speed=K" sets SIM_SPEED to K, as a PARAM_SET would."""

    dt = 0.001

    def __init__(self, speed=1.0):
        self.time = 0.0
        self.events = []
        self.params = {"SIM_SPEED": speed}

    def advance(self, until):
        while self.time + 0.5 * self.dt <= until:
            self.time = round(self.time + self.dt, 9)
        self.events.append(("advance", until))

    def receive(self, link, data, addr):
        self.events.append(("receive", link, data, self.time))
        if data.startswith(b"speed="):
            self.params["SIM_SPEED"] = float(data[6:])

    def take_outgoing(self):
        return []


class _ScriptedLink:
    def __init__(self, items):
        self.items = items

    def read(self, name, limit, now, realtime_to_now, out):
        out.extend((t, name, data, ("127.0.0.1", 1)) for t, data in self.items[:limit])
        self.items = self.items[limit:]
        return 0


def _simulator(links: dict, now: float, wall_anchor=100.0, sim_anchor=0.0, speed=1.0):
    sim = server.Simulator(loopback_config(None, lockstep_step=None))
    sim.core = _RecordingCore(speed)
    sim.core.time = sim_anchor
    sim._loop = type("Loop", (), {"time": staticmethod(lambda: now)})()
    sim._anchor_wall, sim._anchor_sim, sim._speed = wall_anchor, sim_anchor, speed
    sim._transports = links
    return sim


def _receives(sim):
    return [(e[1], e[2], e[3]) for e in sim.core.events if e[0] == "receive"]


def test_each_datagram_reaches_the_core_at_its_arrival_oldest_first_across_links():
    sim = _simulator({
        "companion": _ScriptedLink([(100.0031, b"c1"), (100.0052, b"c2")]),
        "gcs": _ScriptedLink([(100.0008, b"g1"), (100.0040, b"g2")]),
    }, now=100.0065)  # fmt: skip
    sim._realtime_step()
    # the core's clock at each receive: the last 1 ms step at or before the arrival (what waking
    # for the datagram would have given); the order is by arrival, not by link
    assert _receives(sim) == [("gcs", b"g1", 0.001), ("companion", b"c1", 0.003), ("gcs", b"g2", 0.004), ("companion", b"c2", 0.005)]
    advances = [e[1] for e in sim.core.events if e[0] == "advance"]
    assert advances == pytest.approx([0.0008, 0.0031, 0.0040, 0.0052, 0.0065])  # then up to the present
    assert sim.core.time == pytest.approx(0.007) and sim.overruns == 0  # steps to the nearest 1 ms, as SimCore does


def test_speed_maps_the_wall_time_of_arrival_to_simulated_time():
    sim = _simulator({"companion": _ScriptedLink([(100.002, b"a")])}, now=100.003, speed=4.0, sim_anchor=10.0)
    sim._realtime_step()
    assert _receives(sim) == [("companion", b"a", pytest.approx(10.008))]
    assert sim.core.time == pytest.approx(10.012)


def test_a_speed_change_applies_from_the_datagram_that_made_it():
    sim = _simulator({"companion": _ScriptedLink([(100.002, b"speed=2"), (100.004, b"after")])}, now=100.005)
    sim._realtime_step()
    # 2 ms at speed 1, then 2 ms at speed 2 (4 ms of simulated time), then 1 ms more at speed 2
    assert _receives(sim) == [("companion", b"speed=2", 0.002), ("companion", b"after", 0.006)]
    assert sim.core.time == pytest.approx(0.008) and sim._speed == 2.0


def test_a_simulator_far_behind_slows_down_instead_of_stepping_the_backlog():
    """0.9 s behind: one overrun, the core moves MAX_LAG, and what arrived during the backlog is
    taken at the core's time (as when the loop read each datagram on arrival)."""
    sim = _simulator({"companion": _ScriptedLink([(100.5, b"late")])}, now=100.9)
    sim._realtime_step()
    assert sim.overruns == 1
    assert _receives(sim) == [("companion", b"late", 0.0)]
    assert sim.core.time == pytest.approx(server.MAX_LAG)


def test_a_realtime_simulator_answers_the_first_datagram_it_is_sent():
    """End to end: with nobody to send to, the companion link talks to whoever talks to it
    first. If the pacer never read its sockets, nothing would come back."""
    from pymavlink.dialects.v20 import common as mavlink2

    async def scenario():
        sim = server.Simulator(loopback_config(None, lockstep_step=None))
        await sim.start()
        task = asyncio.ensure_future(sim.run())
        loop = asyncio.get_running_loop()
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        client.setblocking(False)
        client.bind(("127.0.0.1", 0))
        try:
            mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
            client.sendto(mav.heartbeat_encode(18, 8, 0, 0, 0).pack(mav), sim.addresses["companion"])
            return await asyncio.wait_for(loop.sock_recv(client, 2048), 10.0)
        finally:
            sim.stop()
            await task
            client.close()

    got = asyncio.run(scenario())
    assert got[:1] == b"\xfd"  # a MAVLink 2 frame from the simulator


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
