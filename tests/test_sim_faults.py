"""Link faults and sensor noise act measurably; real-time pacing with a speed factor works.

Loss is measured from MAVLink sequence numbers (every gap is a lost packet) and from the
simulator's counters; latency as a lower bound in simulated time, never as a wall-clock time.
"""

import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from sim import SimulatorThread
from sim.client import MavClient, loopback_config

pytestmark = pytest.mark.slow

STEP = 0.01


def start(client, **simulator):
    handle = SimulatorThread(loopback_config(client.port, lockstep_step=STEP, **simulator)).start()
    client.connect(handle.addresses["companion"])
    return handle


def test_transmit_loss_shows_as_sequence_gaps():
    client = MavClient()
    handle = start(client, faults={"seed": 3, "tx": {"loss": 0.3}})
    try:
        for _ in range(300):
            client.tick(timeout=0.02)  # a lost answer costs only this wait
        seqs = [m.get_seq() for m in client.received]
        span = sum((b - a) % 256 for a, b in zip(seqs, seqs[1:]))
        lost = 1 - (len(seqs) - 1) / span
        assert 0.22 < lost < 0.38
        handle.stop()
        c = handle.simulator.core.counters
        assert c.tx_lost / (c.tx_lost + c.tx_datagrams) == pytest.approx(0.3, abs=0.05)
    finally:
        handle.stop()
        client.close()


def test_receive_loss_drops_requests_and_counts_them():
    client = MavClient()
    handle = start(client, faults={"seed": 4, "rx": {"loss": 0.5}})
    try:
        for _ in range(120):
            client.tick(timeout=0.02)  # a lost request is not answered; give up on it soon
        sent = client._ts
        # an answer later than the short timeout (a loaded machine) still counts: collect them all
        while client.poll(0.2):
            pass
        answered = {m.ts1 for m in client.of("TIMESYNC") if m.tc1 != 0 and 0 < m.ts1 <= sent}
        handle.stop()  # then the counters are final
        c = handle.simulator.core.counters
        assert c.rx_datagrams == 120
        assert len(answered) == 120 - c.rx_lost
        assert 0.35 < c.rx_lost / 120 < 0.65
    finally:
        handle.stop()
        client.close()


def test_latency_delays_both_directions_in_simulated_time():
    client = MavClient()
    handle = start(client, faults={"rx": {"latency": 0.1}, "tx": {"latency": 0.05, "jitter": 0.02}})
    try:
        client.tick(timeout=0.2)
        t_sent = handle.snapshot().time
        req = client.timesync_request()
        client.send(req)
        reply = client.wait_for("TIMESYNC", lambda m: m.ts1 == req.ts1, tick=lambda: client.tick(timeout=0.05))
        t_arrived = handle.snapshot().time
        handled = reply.tc1 * 1e-9
        assert handled - t_sent >= 0.1 - 1e-9  # receive latency
        assert t_arrived - handled >= 0.05 - 1e-9  # transmit latency
        # Telemetry is stamped when made and arrives at least 50 ms of simulated time later.
        att = client.of("ATTITUDE_QUATERNION")[-1]
        assert handle.snapshot().time - att.time_boot_ms * 1e-3 >= 0.05 - 1e-3
    finally:
        handle.stop()
        client.close()


def test_sensor_noise_has_the_configured_spread_and_is_seeded():
    def gyro_samples(seed, sigma):
        client = MavClient()
        handle = start(client, faults={"seed": seed, "noise": {"gyro": sigma}})
        try:
            for _ in range(200):
                client.tick()
            return np.array([m.xgyro for m in client.of("HIGHRES_IMU")])
        finally:
            handle.stop()
            client.close()

    clean = gyro_samples(1, 0.0)
    assert np.all(clean == 0.0)
    noisy = gyro_samples(1, 0.02)
    assert noisy.std() == pytest.approx(0.02, rel=0.2)
    assert np.array_equal(gyro_samples(1, 0.02), noisy)


def test_param_set_changes_a_fault_at_run_time():
    client = MavClient()
    handle = start(client)
    try:
        assert not math.isnan(client.tick())  # in sync: everything sent so far has arrived
        client.poll(0.05)
        client.clear()
        client.send(client.mav.param_set_encode(1, 1, b"SIM_LOSS_TX", 1.0, mav.MAV_PARAM_TYPE_REAL32))
        for _ in range(30):
            client.tick(timeout=0.02)
        # From the PARAM_SET on (t > 0) every outgoing datagram is lost: what still arrives is
        # the tail of the t = 0 burst, and no answer to any tick.
        # (a TIMESYNC with tc1 0 is the simulator's own stream: from that t = 0 burst too, ts1 1 ns)
        assert [m for m in client.of("TIMESYNC") if m.tc1 != 0 or m.ts1 > 1] == []
        assert all(getattr(m, "time_boot_ms", 0) == 0 and getattr(m, "time_usec", 0) == 0 for m in client.received)
        handle.stop()
        assert handle.simulator.core.counters.tx_lost >= 31  # at least the answers to 30 ticks + the PARAM_VALUE
    finally:
        handle.stop()
        client.close()


def test_faster_than_real_time_keeps_rates_in_simulated_time():
    client = MavClient()
    handle = SimulatorThread(
        loopback_config(client.port, lockstep_step=None, pacing={"mode": "realtime", "speed": 4.0})
    ).start()
    try:
        client.connect(handle.addresses["companion"])
        deadline = time.monotonic() + 20.0
        while handle.snapshot().time < 4.0 and time.monotonic() < deadline:
            client.poll(0.05)
        client.poll(0.1)
        att = client.of("ATTITUDE_QUATERNION")
        window = (att[-1].time_boot_ms - att[0].time_boot_ms) * 1e-3
        assert window > 3.0
        assert len(att) - 1 == pytest.approx(50 * window, rel=0.1)
        # Heartbeats between the first and last attitude sample, at 1 Hz of simulated time.
        kinds = [m.get_type() for m in client.received]
        first, last = kinds.index("ATTITUDE_QUATERNION"), len(kinds) - 1 - kinds[::-1].index("ATTITUDE_QUATERNION")
        beats = kinds[first:last].count("HEARTBEAT")
        assert abs(beats - window) <= 1.0
    finally:
        handle.stop()
        client.close()


@pytest.mark.parametrize("partner", ["first", "last"])
def test_a_process_sending_heartbeats_takes_no_telemetry_from_the_partner(partner):
    """Over UDP: the companion talks first; a second process then sends a heartbeat for each of
    the companion's datagrams. Before, the link answered whoever sent last and the intruder got
    half the telemetry; now (PX4's rule, mavlink_receiver.cpp) it gets only the step markers its
    own datagrams earn, unless the link opts in to following the latest sender."""
    client, intruder = MavClient(), MavClient(sysid=42, compid=1)
    links = {"companion": {"bind": "127.0.0.1:0", "partner": partner}, "gcs": {"bind": "127.0.0.1:0"}}
    handle = SimulatorThread(loopback_config(None, lockstep_step=STEP, links=links)).start()
    try:
        client.connect(handle.addresses["companion"])
        intruder.connect(handle.addresses["companion"])
        for _ in range(20):
            client.tick()
        before = len(client.received)
        for _ in range(50):
            intruder.send(intruder.mav.heartbeat_encode(6, 8, 0, 0, 0))
            markers = intruder.step_markers
            while intruder.step_markers == markers:  # paced by the simulator's step, not a timer
                intruder.poll(0.05)
            client.tick()
        intruder.poll(0.05)
        client.poll(0.05)
        got = [m for m in intruder.received if m.get_srcSystem() == 1]
        if partner == "first":
            assert got == [] and intruder.step_markers == 50
            assert handle.snapshot().counters["rx_not_partner"] == 50
            hz = next(l for l in handle.simulator.config.links if l.name == "companion").streams_hz["ATTITUDE_QUATERNION"]
            assert len(client.of("ATTITUDE_QUATERNION")) >= hz * 120 * STEP - 1  # every step's, the intruder's too
        else:
            assert len(got) > 20 and len(client.received) - before < len(got) * 4
    finally:
        handle.stop()
        client.close()
        intruder.close()
