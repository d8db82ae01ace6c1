"""`hexa-offboard demo` as a user runs it: Ctrl-C lands through the service and the summary is
always printed. The demo runs as a child process; signals are sent when its output says the
flight reached a state, never after a wall-clock delay."""

import os
import signal
import sys

import pytest
import yaml

from hexa_offboard.childproc import Child

pytestmark = pytest.mark.slow

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def deployment(tmp_path, land):
    data = yaml.safe_load(open(os.path.join(ROOT, "config", "sitl.yaml")))
    data["airframe"] = os.path.join(ROOT, "config", data["airframe"])
    data["mission"] = {"takeoff": {"height_m": 0.6, "duration_s": 1.0}, "trajectory": {"type": "hover", "duration_s": 60.0}, "land": land}
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def demo(tmp_path, land):
    return Child([sys.executable, "-m", "hexa_offboard", "demo", "--config", deployment(tmp_path, land), "--no-plots", "--log-dir", str(tmp_path / "logs")], cwd=str(tmp_path))


def interrupt(tmp_path, land, at):
    """Run the demo and send it SIGINT each time its output shows the next of `at`; (exit code, output)."""
    child = demo(tmp_path, land)
    try:
        for marker in at:
            assert child.wait_line(lambda line: marker in line, 120), child.tail(10)
            child.signal(signal.SIGINT)
        code = child.popen.wait(120)
        child.next_line(5.0)  # let the reader take the last lines
    finally:
        child.stop()
    return code, "\n".join(child.lines)


def test_first_ctrl_c_lands_through_the_service_and_the_summary_names_the_log(tmp_path):
    code, out = interrupt(tmp_path, {}, ["-> ACTIVE"])
    assert code == 130, out
    assert "Ctrl-C: the service is landing the vehicle" in out
    assert "ACTIVE -> LANDING: SIGINT: landing before shutting down" in out and "LANDING -> DONE: landed" in out
    assert "interrupted by Ctrl-C; the service ended in DONE" in out
    (log,) = [line.split("log: ", 1)[1] for line in out.splitlines() if line.strip().startswith("log: ")]
    assert os.path.exists(log) and log.startswith(str(tmp_path / "logs"))
    assert "Traceback" not in out


def test_second_ctrl_c_stops_streaming_at_once_and_still_reports(tmp_path):
    code, out = interrupt(tmp_path, {"stop_s": 30.0, "level_s": 30.0}, ["-> ACTIVE", "-> LANDING"])  # a long landing
    assert code == 130, out
    assert "Ctrl-C again: the service stops streaming now" in out
    assert "LANDING -> INTERRUPTED: SIGINT: stopped streaming" in out and "-> DONE" not in out
    assert "interrupted by Ctrl-C; the service ended in INTERRUPTED" in out and "  log: " in out


def test_demo_fc_ardupilot_flies_the_bundled_deployment_through_the_bridge(tmp_path):
    """`demo --fc ardupilot` without --config: config/ardupilot_sitl.yaml, fc-setup's parameter
    file and scripts written into the demo folder and loaded by the simulated ArduPilot (from its
    defaults), the paper mission flown per-motor through the Lua bridge, landed and disarmed."""
    import json
    import subprocess

    cmd = [sys.executable, "-m", "hexa_offboard", "demo", "--fc", "ardupilot", "--lockstep", "--json", "--duration", "4",
           "--no-plots", "--log-dir", str(tmp_path / "logs")]
    run = subprocess.run(cmd, cwd=str(tmp_path), capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout)
    assert result["ok"] and result["final_mode"] == "DONE" and result["verdict"] == []
    assert result["position_rms_m"] < 0.05 and result["attitude_rms_deg"] < 1.0 and result["touchdown_speed_m_s"] < 1.0
    (folder,) = (tmp_path / "logs").glob("demo-*")
    deployment = (folder / "deployment.yaml").read_text()
    assert "ardupilot_sitl.yaml" in deployment.splitlines()[0]
    assert sorted(p.name for p in (folder / "fc" / "scripts").iterdir()) == ["hexa_6dof_frame.lua", "hexa_offboard_bridge.lua"]
    assert (folder / "fc" / "hexa_offboard.param").exists()
