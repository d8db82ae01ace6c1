"""Ways to run the simulator beside other code: a background thread, or a child process.

    with SimulatorThread(config) as handle:        # in-process; truth via handle.snapshot()
        port = handle.addresses["companion"][1]

    proc = SimProcess.start("config/sitl.yaml")    # `python -m sim`; proc.addresses from its ready banner
    ...
    proc.stop()                                     # SIGINT, then wait; returns the exit code
"""

from __future__ import annotations

import asyncio
import os
import signal
import sys
import threading

from hexa_offboard.childproc import Child
from hexa_offboard.errors import HexaError
from sim.config import SimConfig
from sim.server import Simulator, Snapshot



class SimulatorThread:
    """A Simulator running its own event loop in a daemon thread."""

    def __init__(self, config: SimConfig, start_timeout: float = 30.0):
        self.simulator = Simulator(config, publish=True)  # snapshot() is read from other threads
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

    def __init__(self, child: Child, addresses: dict):
        self.child = child
        self.popen = child.popen
        self.addresses = addresses
        self.output = child.lines  # every stdout line, kept by the reader thread
        self.errors = child.errors

    @classmethod
    def start(cls, config_path: str, *args: str, timeout: float = 30.0, env=None, fc: str | None = None) -> "SimProcess":
        """`fc`: the autopilot profile (`--fc`), else the configuration's."""
        cmd = [sys.executable, "-m", "sim", "--config", os.fspath(config_path), *(["--fc", fc] if fc else []), *args]
        child = Child(cmd, env=env, separate_stderr=True)
        addresses = child.wait_ready(timeout)
        if addresses is None:
            child.stop(signal.SIGKILL, 10)
            raise HexaError(f"the simulator did not start: {' / '.join(child.tail(3)).strip()}")
        return cls(child, addresses)

    def stop(self, timeout: float = 15.0) -> int:
        return self.child.stop(signal.SIGINT, timeout)
