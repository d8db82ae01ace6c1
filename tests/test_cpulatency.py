"""control.cpu_wake_latency_us: the PM QoS request the service holds while it runs.

The request's format is checked against a regular file standing in for the device, and, where
this process may write it, against the kernel's own /dev/cpu_dma_latency (the limit in force
while it is held). The service holds it from before the first tick to
after the last, says so, and flies without it when the node cannot be opened.
"""

import asyncio
import json
import os
import socket
import struct

import pytest

from hexa_offboard import cli, cpulatency
from hexa_offboard.config import ConfigError, load_deployment
from hexa_offboard.cpulatency import CpuLatencyRequest
from hexa_offboard.offboard import RealClock
from hexa_offboard.service import Mode
from sitl_helpers import deployment_dict, fly, write_deployment


def _open_fds_on(path: str) -> int:
    n = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            n += os.readlink(f"/proc/self/fd/{fd}") == path
        except OSError:
            pass
    return n


def test_the_request_writes_an_s32_in_microseconds_and_holds_the_node_until_closed(tmp_path):
    node = str(tmp_path / "cpu_dma_latency")
    open(node, "wb").close()
    req = CpuLatencyRequest(25, device=node)
    said = req.open()
    assert req.held and req.limit_us == 25 and "held: 25 us" in said
    assert open(node, "rb").read() == struct.pack("=i", 25)  # the binary form the kernel reads
    assert _open_fds_on(node) == 1
    req.close()
    assert not req.held and _open_fds_on(node) == 0
    assert req.summary() == {"asked_us": 25, "held": True, "limit_us": 25, "why_not": None}
    req.close()  # twice is harmless


def test_a_node_that_cannot_be_opened_is_said_once_and_not_held(tmp_path):
    req = CpuLatencyRequest(0, device=str(tmp_path / "absent"))
    said = req.open()
    assert not req.held and "No such file" in req.why_not and "flying without it" in said
    assert req.summary()["held"] is False


def test_write_access_alone_is_enough_to_hold_the_request(tmp_path, monkeypatch):
    """A udev rule may grant write only: the request is held, the limit just cannot be read."""
    node = str(tmp_path / "cpu_dma_latency")
    open(node, "wb").close()
    real_open = os.open

    def write_only(path, flags, *args):
        if path == node and flags & os.O_RDWR:
            raise PermissionError(13, "Permission denied", path)
        return real_open(path, flags, *args)

    monkeypatch.setattr(os, "open", write_only)
    req = CpuLatencyRequest(3, device=node)
    req.open()
    assert req.held and req.limit_us is None and req.why_not is None
    req.close()
    assert open(node, "rb").read() == struct.pack("=i", 3)


@pytest.mark.parametrize("bad", [-1, 2**31])
def test_a_request_outside_what_the_kernel_takes_is_refused(bad):
    with pytest.raises(ValueError, match="0 .. 2"):
        CpuLatencyRequest(bad)


def test_the_deployment_key_is_off_by_default_and_bounded(tmp_path):
    base = deployment_dict("udpout:127.0.0.1:9")
    assert load_deployment(write_deployment(tmp_path, base)).control.cpu_wake_latency_us is None
    base["control"]["cpu_wake_latency_us"] = 0
    assert load_deployment(write_deployment(tmp_path, base)).control.cpu_wake_latency_us == 0
    base["control"]["cpu_wake_latency_us"] = -5
    with pytest.raises(ConfigError, match="cpu_wake_latency_us"):
        load_deployment(write_deployment(tmp_path, base))


def test_the_kernels_own_node_takes_the_request():
    """0 is the least a request can be, so the limit in force is 0 while ours is held, whatever
    else on the machine holds one (what it is after we drop ours depends on them: not checked)."""
    node = cpulatency.DEVICE
    if not os.access(node, os.R_OK | os.W_OK):
        pytest.skip(f"{node} is not readable and writable here")

    def limit():
        fd = os.open(node, os.O_RDONLY)  # a reader registers the default, which constrains nothing
        try:
            return struct.unpack("=i", os.read(fd, 4))[0]
        finally:
            os.close(fd)

    req = CpuLatencyRequest(0)
    req.open()
    try:
        assert req.held and req.limit_us == 0 and limit() == 0
    finally:
        req.close()
    assert _open_fds_on(node) == 0


def _silent_fc():
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    return silent


@pytest.mark.parametrize("present", [True, False])
def test_the_service_holds_the_request_for_its_whole_run_or_flies_without_it(tmp_path, monkeypatch, present):
    node = str(tmp_path / "cpu_dma_latency")
    if present:
        open(node, "wb").close()
    monkeypatch.setattr(cpulatency, "DEVICE", node)
    silent = _silent_fc()
    data = deployment_dict(f"udpout:127.0.0.1:{silent.getsockname()[1]}", link={"fc_timeout_s": 0.3})
    data["control"]["cpu_wake_latency_us"] = 7
    seen = {}

    async def scenario(service):
        while service.cpu_latency is None:
            await asyncio.sleep(0.005)
        seen["held_while_running"] = service.cpu_latency.held
        seen["fds"] = _open_fds_on(node)

    try:
        service, code, lines = fly(tmp_path, data, scenario, clock=RealClock())
    finally:
        silent.close()
    assert service.machine.mode == Mode.FC_LOST and code == 1  # the flight went on as without it
    summary = json.load(open(os.path.join(service.run_dir, "summary.json")))
    events = open(os.path.join(service.run_dir, "events.log")).read()
    if present:
        assert seen == {"held_while_running": True, "fds": 1}
        assert summary["cpu_wake_latency"] == {"asked_us": 7, "held": True, "limit_us": 7, "why_not": None}
        assert "CPU wake-up latency request held: 7 us" in events and open(node, "rb").read() == struct.pack("=i", 7)
    else:
        assert seen == {"held_while_running": False, "fds": 0}
        assert summary["cpu_wake_latency"]["held"] is False and "No such file" in summary["cpu_wake_latency"]["why_not"]
        assert any("warning" in line for line in events.splitlines() if "not held" in line)
    assert _open_fds_on(node) == 0  # dropped when the service stopped
    assert any("CPU wake-up latency request" in line for line in lines)


@pytest.mark.parametrize("writable", [True, False])
def test_check_says_before_a_flight_whether_the_request_could_be_held_here(tmp_path, monkeypatch, capsys, writable):
    node = tmp_path / "cpu_dma_latency"
    if writable:
        node.write_bytes(b"")
    monkeypatch.setattr(cpulatency, "DEVICE", str(node))
    data = deployment_dict("udpout:127.0.0.1:9")
    data["control"]["cpu_wake_latency_us"] = 0
    assert cli.main(["check", "--config", write_deployment(tmp_path, data)]) == 0
    out = capsys.readouterr().out
    assert "CPU wake-up latency request 0 us while running" in out
    assert ("cannot be written by this user" in out) is not writable
