"""The one place that chooses the asyncio event loop for the service and the simulator.

uvloop (the optional extra `fast`) is used when it is installed ("auto"); "asyncio" forces the
standard loop, "uvloop" insists on uvloop. The choice comes from the caller (`--loop`) or else
from the environment variable HEXA_OFFBOARD_LOOP, so child processes started by `demo` or the
benchmarks inherit it.
"""

from __future__ import annotations

import asyncio
import os

from hexa_offboard.errors import ConfigError, MissingExtraError

ENV = "HEXA_OFFBOARD_LOOP"
CHOICES = ("auto", "asyncio", "uvloop")


def resolve(choice: str | None = None) -> str:
    """'asyncio' or 'uvloop' for a choice of CHOICES (None: $HEXA_OFFBOARD_LOOP, else 'auto')."""
    source, key = "command line", "--loop"
    if choice is None:
        choice, source, key = os.environ.get(ENV, "auto") or "auto", "environment", ENV
    if choice not in CHOICES:
        raise ConfigError(f"expected one of {', '.join(CHOICES)}, got {choice!r}", source=source, key=key)
    if choice == "asyncio":
        return "asyncio"
    try:
        import uvloop  # noqa: F401
    except ImportError:
        if choice == "uvloop":
            raise MissingExtraError("uvloop", "fast") from None
        return "asyncio"
    return "uvloop"


def run(coro, loop: str | None = None):
    """asyncio.run(coro) on the loop `resolve(loop)` names; returns the coroutine's result."""
    try:
        kind = resolve(loop)
    except BaseException:
        coro.close()  # never started: no "was never awaited" warning on top of the error
        raise
    if kind == "uvloop":
        import uvloop

        with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
            return runner.run(coro)
    return asyncio.run(coro)
