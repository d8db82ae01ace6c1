"""The command line's contract: help, exit codes, and errors as one line instead of tracebacks."""

import os
import subprocess
import sys

import pytest

from hexa_offboard import cli
from hexa_offboard.errors import ConfigError, HexaError


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "bench" in out and "Exit codes" in out


def test_no_command_is_bad_usage(capsys):
    assert cli.main([]) == 2


def test_unknown_command_is_bad_usage(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["no-such-command"])
    assert exc.value.code == 2


@pytest.mark.parametrize("error, code", [(ConfigError("bad", source="f.yaml", key="a.b"), 2), (HexaError("boom"), 1)])
def test_errors_become_exit_codes_and_one_line(monkeypatch, capsys, error, code):
    def failing(args):
        raise error

    parser = cli.build_parser()
    args = parser.parse_args(["bench"])
    monkeypatch.setattr(cli, "build_parser", lambda: _FixedParser(args, failing))
    assert cli.main(["bench"]) == code
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err
    assert str(error) in err


class _FixedParser:
    def __init__(self, args, run):
        args._run = run
        self.args = args

    def parse_args(self, argv):
        return self.args


def test_python_dash_m_entry_point():
    proc = subprocess.run([sys.executable, "-m", "hexa_offboard", "--version"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "hexa-offboard" in proc.stdout


def test_default_configs_resolve_from_any_directory(tmp_path, monkeypatch):
    """Defaults point at the bundled config/ when the working directory has none."""
    import os

    from hexa_offboard.paths import default_config

    monkeypatch.chdir(tmp_path)
    for rel in ("sitl.yaml", os.path.join("simulate", "paper.yaml")):
        path = default_config(rel)
        assert os.path.isabs(path) and os.path.isfile(path)
    proc = subprocess.run([sys.executable, "-m", "hexa_offboard", "check"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_run_folders_are_new_each_time_and_a_bad_base_is_a_clear_error(tmp_path):
    """demo, demo --mission contact and the service's flight folders: one helper, never reused."""
    from hexa_offboard.paths import new_run_folder

    first, second = new_run_folder(str(tmp_path), "demo"), new_run_folder(str(tmp_path), "demo")
    assert os.path.isdir(first) and os.path.isdir(second) and first != second
    assert os.path.basename(first).startswith("demo-")
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(HexaError, match="cannot create the log directory"):
        new_run_folder(str(tmp_path / "file"), "flight")
