"""hexa_offboard.eventloop: which loop runs the service and the simulator, and how to choose it."""

import asyncio
import sys

import pytest

from hexa_offboard import eventloop
from hexa_offboard.errors import ConfigError, MissingExtraError


async def _loop_module():
    return type(asyncio.get_running_loop()).__module__


def _have_uvloop():
    try:
        import uvloop  # noqa: F401
    except ImportError:
        return False
    return True


def test_asyncio_choice_runs_the_standard_loop_and_returns_the_result(monkeypatch):
    monkeypatch.setenv(eventloop.ENV, "uvloop")  # an explicit choice wins over the environment
    assert eventloop.run(_loop_module(), "asyncio").startswith("asyncio")


@pytest.mark.skipif(not _have_uvloop(), reason="uvloop (extra `fast`) not installed")
def test_auto_and_uvloop_choices_run_uvloop_when_installed(monkeypatch):
    monkeypatch.delenv(eventloop.ENV, raising=False)
    assert eventloop.resolve() == "uvloop"
    assert eventloop.run(_loop_module()).startswith("uvloop")
    assert eventloop.run(_loop_module(), "uvloop").startswith("uvloop")


def test_environment_variable_chooses_when_no_option_is_given(monkeypatch):
    monkeypatch.setenv(eventloop.ENV, "asyncio")
    assert eventloop.resolve() == "asyncio"
    assert eventloop.run(_loop_module()).startswith("asyncio")


def test_bad_environment_value_is_a_config_error_naming_the_variable(monkeypatch):
    monkeypatch.setenv(eventloop.ENV, "tokio")
    coro = _loop_module()
    with pytest.raises(ConfigError) as exc:
        eventloop.run(coro)
    assert exc.value.key == eventloop.ENV and "tokio" in str(exc.value)
    assert coro.cr_frame is None  # closed, not left un-awaited


def test_without_uvloop_auto_falls_back_and_an_explicit_uvloop_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "uvloop", None)  # import uvloop now raises ImportError
    monkeypatch.delenv(eventloop.ENV, raising=False)
    assert eventloop.resolve("auto") == "asyncio"
    assert eventloop.run(_loop_module()).startswith("asyncio")
    with pytest.raises(MissingExtraError, match=r"hexa-offboard\[fast\]"):
        eventloop.resolve("uvloop")
