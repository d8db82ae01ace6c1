"""fc-setup --fc ardupilot: the frame script's factors, run in Lua and fed to a port of
ArduPilot's 6-DoF mixer, reproduce the airframe's effectiveness up to the documented per-axis
scale; the parameter file loads with pymavlink's loader; the writer writes what it says."""

import os

import numpy as np
import pytest

from ardupilot_helpers import FRAME, generated, load_params
from hexa_offboard.airframe import load_airframe
from hexa_offboard.errors import AirframeError
from hexa_offboard.fc_setup import ardupilot as ap
from sim.ardupilot.mixer import Mixer6DoF, from_euler312, pwm_from_angle, reversible_actuator
from sim.ardupilot.scripting import ArduPilotScripting

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
AIRFRAMES = ["tilted_hex_1p5kg.yaml", "paper_hexarotor.yaml"]


def lua_factor_table(airframe, tmp_path):
    files = ap.generate(airframe)
    rt = ArduPilotScripting(load_params(files[ap.PARAM_FILE], tmp_path))
    rt.load(FRAME, files[ap.FRAME_SCRIPT])
    rt.run_until(0)
    assert rt.errors == [] and rt.scripts[FRAME].state == "finished"
    assert rt.motors_initialised and rt.mav_type == 13  # MAV_TYPE_HEXAROTOR
    rows = [rt.motor_factors[i] for i in range(airframe.n_rotors)]
    F = np.array([[r[a] for a in ap.AXES] for r in rows])
    return F, [r["reversible"] for r in rows], [r["testing_order"] for r in rows]


@pytest.mark.parametrize("name", AIRFRAMES)
def test_frame_factors_reproduce_the_effectiveness_round_trip(name, tmp_path):
    airframe = load_airframe(os.path.join(ROOT, "config", "airframes", name))
    ff = ap.frame_factors(airframe)
    F, reversible, order = lua_factor_table(airframe, tmp_path)
    assert reversible == [True] * 6 and order == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose(F, ff.factors, atol=1e-8)  # the script carries them intact
    assert np.allclose(np.max(np.abs(F), axis=0), 1.0)
    mixer = Mixer6DoF(F, reversible)
    A, M, D = ap.axis_matrix(), airframe.effectiveness, np.diag(ff.motor_gain)
    rng = np.random.default_rng(5)
    for _ in range(200):
        roll, pitch, yaw = rng.uniform(-0.15, 0.15, 3)
        throttle = rng.uniform(0.05, 0.4)
        fwd, lat = rng.uniform(-0.3, 0.3, 2)
        out, lim = mixer.mix(roll, pitch, yaw, throttle, fwd, lat)
        assert not (lim.rpy or lim.throttle_upper)
        wrench = A @ M @ D @ out  # roll pitch yaw torque, up/forward/right force
        x = np.array([roll, pitch, yaw, throttle, fwd * throttle, lat * throttle])  # F, R follow T
        np.testing.assert_allclose(wrench, ff.scale * x, atol=1e-6 * ff.scale.max())


def test_mixer_keeps_throttle_first_then_rotation_then_horizontal():
    airframe = load_airframe(os.path.join(ROOT, "config", "airframes", "tilted_hex_1p5kg.yaml"))
    ff = ap.frame_factors(airframe)
    mixer = Mixer6DoF(ff.factors, ff.reversible)
    out, lim = mixer.mix(0.0, 0.0, 1.0, 0.9, forward=1.0)  # more than the motors can give
    assert lim.rpy and np.max(np.abs(out)) <= 1.0
    # the thrust part is kept whole; rotation takes what is left, horizontal force nothing
    wrench = ap.axis_matrix() @ airframe.effectiveness @ np.diag(ff.motor_gain) @ out
    assert wrench[3] == pytest.approx(0.9 * ff.scale[3], rel=1e-9)
    assert 0.0 < wrench[2] < ff.scale[2]
    out0, lim0 = Mixer6DoF(ff.factors, ff.reversible).mix(0.0, 0.0, 0.0, -0.5)
    assert lim0.throttle_lower and np.all(out0 == 0.0)  # "we cant thrust down"
    np.testing.assert_allclose(from_euler312(0.0, 0.0, 0.0), np.eye(3))
    # output stage: with MOT_THST_EXPO 1 the actuator is the signed square root of the thrust
    assert reversible_actuator(0.25, 1.0, 1.0) == pytest.approx(0.5)
    assert reversible_actuator(-0.25, 1.0, 1.0) == pytest.approx(-0.5)
    assert pwm_from_angle(0.5 * 4500, 1000, 1500, 2000) == 1750
    assert pwm_from_angle(-4500, 1000, 1500, 2000) == 1000


def test_a_frame_that_is_not_fully_actuated_is_refused():
    airframe = load_airframe(os.path.join(ROOT, "config", "airframes", "conventional_hex.yaml"))
    with pytest.raises(AirframeError):
        ap.frame_factors(airframe)


def test_parameter_file_loads_and_says_why_for_every_line(tmp_path):
    text = generated()[ap.PARAM_FILE]
    params = load_params(text, tmp_path)  # pymavlink's loader, as MAVProxy's `param load`
    lines = text.splitlines()
    for k, line in enumerate(lines):
        if line and not line.startswith("#"):
            name, value = line.split(",")  # exactly two fields: Mission Planner skips any other line
            assert lines[k - 1].startswith("# ") and len(lines[k - 1]) > 10, name
            assert params[name] == float(value)
    assert params["FRAME_CLASS"] == 16 and params["SCR_ENABLE"] == 1
    assert [params[f"SERVO{i}_FUNCTION"] for i in range(1, 7)] == [33, 34, 35, 36, 37, 38]
    assert (params["SERVO1_MIN"], params["SERVO1_TRIM"], params["SERVO1_MAX"]) == (1000, 1500, 2000)
    assert params["MOT_THST_EXPO"] == 0.65  # a measured table (the A2807's): ArduPilot's default, to be fitted
    assert params["MOT_YAW_HEADROOM"] == 3  # dead band 0.05 -> 0.0025 of thrust


def test_options_follow_the_deployment_and_are_checked():
    from ardupilot_helpers import deployment

    opts = ap.bridge_options(deployment())
    assert (opts.companion_system_id, opts.companion_component_id, opts.vehicle_system_id) == (1, 191, 1)
    assert opts.timeout_ms == 20 and opts.loss_ms == 100  # 5 control periods at 250 Hz
    for bad in ({"handback_mode": "RTL"}, {"timeout_ms": 10}, {"loss_ms": 20}, {"queue_depth": 30}, {"pwm_trim": 900}):
        with pytest.raises(ValueError):
            ap.bridge_options(deployment(), **bad)
    text = generated(handback_mode="BRAKE")[ap.BRIDGE_SCRIPT]
    assert "local HANDBACK_MODE = 17" in text and "--@CONFIG@" not in text


def test_write_files_writes_the_sd_card_layout(tmp_path):
    from ardupilot_helpers import deployment

    paths = ap.write_files(deployment(), tmp_path / "out")
    rel = sorted(os.path.relpath(p, tmp_path / "out") for p in paths)
    assert rel == ["hexa_offboard.param", os.path.join("scripts", "hexa_6dof_frame.lua"), os.path.join("scripts", "hexa_offboard_bridge.lua")]
    with open(tmp_path / "out" / "hexa_offboard.param") as f:
        rt = ArduPilotScripting(load_params(f.read(), tmp_path))
    assert rt.load_dir(tmp_path / "out" / "scripts") == ["hexa_6dof_frame.lua", "hexa_offboard_bridge.lua"]
    rt.run_until(10)
    assert rt.errors == [] and rt.motors_initialised
