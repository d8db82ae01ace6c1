"""Ways to run the simulator beside other code: a background thread, or a child process.

    with SimulatorThread(config) as handle:        # in-process; truth via handle.snapshot()
        port = handle.addresses["companion"][1]

    proc = SimProcess.start("config/sitl.yaml")    # `python -m sim`; proc.addresses from its banner
    ...
    proc.stop()                                     # SIGINT, then wait; returns the exit code
"""

from __future__ import annotations

import asyncio
import os
import re
import signal
import subprocess
import sys
import threading
from collections import deque

from hexa_offboard.errors import HexaError
from sim.config import SimConfig
from sim.server import Simulator, Snapshot

READY_PREFIX = "hexa-offboard sim: ready"
_LINK_RE = re.compile(r"(\w+) (\d+\.\d+\.\d+\.\d+):(\d+) ->")


class SimulatorThread:
    """A Simulator running its own event loop in a daemon thread."""

    def __init__(self, config: SimConfig, start_timeout: float = 30.0):
        self.simulator = Simulator(config)
        self._timeout = start_timeout
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="hexa-sim", daemon=True)

    @property
    def addresses(self) -> dict:
        return self.simulator.addresses

    def snapshot(self) -> Snapshot:
        return self.simulator.snapshot()

    def start(self) -> "SimulatorThread":
        self._thread.start()
        if not self._ready.wait(self._timeout):
            raise HexaError("the simulator thread did not start in time")
        if self._error is not None:
            raise self._error
        return self

    def stop(self, timeout: float = 10.0) -> None:
        self.simulator.stop()
        self._thread.join(timeout)

    def __enter__(self) -> "SimulatorThread":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _main(self) -> None:
        async def body():
            try:
                await self.simulator.start()
            except BaseException as exc:
                self._error = exc
                self._ready.set()
                return
            self._ready.set()
            await self.simulator.run()

        asyncio.run(body())


class SimProcess:
    """`python -m sim` as a child process (the way a SITL test of the service can run it)."""

    def __init__(self, popen: subprocess.Popen, addresses: dict, banner: str):
        self.popen = popen
        self.addresses = addresses
        self.banner = banner
        # Keep reading both pipes so the child never blocks on a full one; keep the recent lines.
        self.output: deque = deque(maxlen=200)
        self.errors: deque = deque(maxlen=200)
        for pipe, sink in ((popen.stdout, self.output), (popen.stderr, self.errors)):
            threading.Thread(target=_drain, args=(pipe, sink), daemon=True).start()

    @classmethod
    def start(cls, config_path: str, *args: str, timeout: float = 30.0, env=None) -> "SimProcess":
        cmd = [sys.executable, "-m", "sim", "--config", os.fspath(config_path), *args]
        child_env = dict(os.environ if env is None else env)
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        child_env["PYTHONPATH"] = root + os.pathsep + child_env.get("PYTHONPATH", "")
        child_env["PYTHONUNBUFFERED"] = "1"
        popen = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env)
        line = _readline_with_timeout(popen, timeout)
        if line is None or not line.startswith(READY_PREFIX):
            if popen.poll() is None:
                popen.kill()
            _, err = popen.communicate(timeout=10)
            raise HexaError(f"the simulator did not start: {(err or line or '').strip()}")
        addresses = {m.group(1): (m.group(2), int(m.group(3))) for m in _LINK_RE.finditer(line)}
        return cls(popen, addresses, line.strip())

    def stop(self, timeout: float = 15.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout)
        return self.popen.returncode


def _drain(pipe, sink) -> None:
    for line in pipe:
        sink.append(line.rstrip("\n"))


def _readline_with_timeout(popen: subprocess.Popen, timeout: float):
    result: list = []
    reader = threading.Thread(target=lambda: result.append(popen.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    return result[0] if result else None
