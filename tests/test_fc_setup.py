"""`hexa-offboard fc-setup --fc px4`: the values, the formats, the warnings, the command line; and
the simulator reading the file it writes (`simulator.params_file`, `sim --params`, `--fc`)."""

import dataclasses
import math
import os

import numpy as np
import pytest

from hexa_offboard import cli
from hexa_offboard.airframe import Airframe, load_airframe
from hexa_offboard.config import load_deployment
from hexa_offboard.errors import ConfigError
from hexa_offboard.fc_setup import px4 as fc_px4
from sim.cli import add_arguments, build_config
from sim.config import config_from_data
from sim.core import SimCore
from sim.params import read_params_file
from sitl_helpers import AIRFRAME, deployment_dict, write_deployment

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def dep(tmp_path):
    return load_deployment(write_deployment(tmp_path, deployment_dict("udpout:127.0.0.1:14580", control={"output": "attitude_thrust"})))


def _values(text):
    """QGC lines: tab-separated vehicle-id, component-id, name, value, type."""
    out = {}
    for line in text.splitlines():
        if line.startswith("#"):
            continue
        fields = line.split("\t")
        assert len(fields) == 5, line
        out[fields[2]] = (float(fields[3]), int(fields[4]))
    return out


def test_values_follow_the_airframe_and_the_conventions(dep):
    files = fc_px4.generate(dep)
    v = _values(files["px4.params"])
    af = dep.airframe
    assert v["CA_ROTOR_COUNT"] == (6, 6) and v["CA_AIRFRAME"] == (0, 6) and v["CA_METHOD"] == (0, 6)
    for i, rot in enumerate(af.rotors):
        assert v[f"CA_ROTOR{i}_KM"][0] == pytest.approx(-rot.km)  # positive for CCW: ours negated
        assert v[f"CA_ROTOR{i}_CT"][0] == rot.thrust_max
        np.testing.assert_allclose([v[f"CA_ROTOR{i}_{k}"][0] for k in ("AX", "AY", "AZ")], rot.axis, atol=1e-8)
        np.testing.assert_allclose([v[f"CA_ROTOR{i}_{k}"][0] for k in ("PX", "PY", "PZ")], rot.position, atol=1e-8)
    assert v["CA_R_REV"] == (63, 6)  # six reversible motors
    assert v["COM_OF_LOSS_T"] == (0.5, 9) and v["COM_OBL_RC_ACT"] == (4, 6)
    # the A2807 table is nearly linear in the command: PX4's curve fitted close to its linear end
    assert v["THR_MDL_FAC"][1] == 9 and 0.0 <= v["THR_MDL_FAC"][0] < 0.15
    assert v["MAV_TYPE"] == (13, 6) and v["MAV_1_MODE"] == (2, 6)
    # PX4's z scale is 0.0196418 per newton of CA_ROTORn_CT = 12 N for this geometry, so it goes as 1 / CT
    ct = af.rotors[0].thrust_max
    assert v["MPC_THR_HOVER"][0] == pytest.approx(af.mass * 9.81 * 0.0196418 * 12.0 / ct, rel=1e-3)
    # one comment line above every value, in both formats
    lines = files["px4.params"].splitlines()
    for k, line in enumerate(lines):
        if not line.startswith("#"):
            assert lines[k - 1].startswith(f"# {line.split(chr(9))[2]}: ")
    proxy = [l for l in files["px4-mavproxy.parm"].splitlines()]
    assert all(proxy[k - 1].startswith("# ") for k, l in enumerate(proxy) if not l.startswith("#"))
    assert "| CA_METHOD | 0 |" in files["README.md"]


def test_both_formats_read_back_to_the_same_values(dep, tmp_path):
    fc_px4.write_files(dep, tmp_path)
    qgc = read_params_file(str(tmp_path / "px4.params"))
    proxy = read_params_file(str(tmp_path / "px4-mavproxy.parm"))
    assert qgc == proxy and qgc["CA_ROTOR3_AY"] == pytest.approx(math.sqrt(0.5))


def test_warnings_where_the_airframe_cannot_be_expressed(dep):
    af = dep.airframe
    rotors = tuple(dataclasses.replace(r, thrust_min=-6.0, thrust_max=12.0) for r in af.rotors) * 3  # 18 rotors, half reverse thrust
    big = Airframe("big", af.mass, af.inertia, rotors, motor_config={"model": "signed_square"})
    warnings = []
    params = fc_px4.airframe_parameters(big, warnings)
    assert params["CA_ROTOR_COUNT"] == 12 and "CA_ROTOR12_PX" not in params
    assert any("at most 12" in w for w in warnings)
    assert any("reverse thrust 6 N differs from forward 12 N" in w for w in warnings)
    assert any("no MAV_TYPE of its own" in w for w in warnings)
    assert any("dead band" in w for w in fc_px4.warnings(dep))


def test_the_command_writes_the_files_and_refuses_an_unknown_flight_controller(tmp_path, capsys):
    cfg = write_deployment(tmp_path, deployment_dict("/dev/ttyUSB0,921600", control={"output": "attitude_thrust"}))
    assert cli.main(["fc-setup", "--fc", "px4", "--config", cfg, "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "warning:" in out and "wrote" in out
    assert sorted(os.listdir(tmp_path / "out")) == ["README.md", "px4-mavproxy.parm", "px4.params"]
    assert "wired to the companion's /dev/ttyUSB0" in (tmp_path / "out" / "px4.params").read_text()
    assert cli.main(["fc-setup", "--fc", "betaflight", "--config", cfg]) == 2
    assert "unknown flight controller 'betaflight' (known: px4" in capsys.readouterr().err


def test_the_command_writes_the_ardupilot_files(tmp_path, capsys):
    """`fc-setup --fc ardupilot` from the command line: the SD card's scripts and the parameter
    file (their content: tests/test_ardupilot_frame.py, test_ardupilot_bridge.py)."""
    cfg = write_deployment(tmp_path, deployment_dict("/dev/ttyUSB0,921600"))
    out = tmp_path / "sd"
    assert cli.main(["fc-setup", "--fc", "ardupilot", "--config", cfg, "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    assert sorted(os.listdir(out)) == ["hexa_offboard.param", "scripts"]
    assert sorted(os.listdir(out / "scripts")) == ["hexa_6dof_frame.lua", "hexa_offboard_bridge.lua"]
    assert "FRAME_CLASS,16" in (out / "hexa_offboard.param").read_text()
    assert cli.main(["fc-setup", "--fc", "betaflight", "--config", cfg]) == 2
    assert "(known: px4, ardupilot)" in capsys.readouterr().err


def test_the_simulator_reads_the_file_and_refuses_a_typo(dep, tmp_path):
    fc_px4.write_files(dep, tmp_path)
    path = str(tmp_path / "px4.params")
    cfg = config_from_data({"airframe": AIRFRAME, "simulator": {"airframe_params": False, "params_file": path}}, "t", ROOT)
    p = SimCore(cfg).params
    file = read_params_file(path)
    for name in ("CA_ROTOR_COUNT", "CA_ROTOR2_KM", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "THR_MDL_FAC", "MPC_THR_HOVER"):
        assert p[name] == pytest.approx(file[name], rel=1e-6)
    bad = tmp_path / "bad.params"
    bad.write_text("1\t1\tCA_ROTOR0_KX\t0.1\t9\n")
    with pytest.raises(ConfigError, match="'CA_ROTOR0_KX': not a parameter of the simulated px4-1.14"):
        config_from_data({"airframe": AIRFRAME, "simulator": {"params_file": str(bad)}}, "t", ROOT)
    (tmp_path / "hw.params").write_text("# hardware the simulator does not have\n1\t1\tSER_TEL2_BAUD\t921600\t6\n")
    config_from_data({"airframe": AIRFRAME, "simulator": {"params_file": str(tmp_path / "hw.params")}}, "t", ROOT)


def test_sim_command_line_picks_the_profile_and_the_file(dep, tmp_path):
    import argparse

    fc_px4.write_files(dep, tmp_path)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    sim_yaml = tmp_path / "sim.yaml"
    sim_yaml.write_text(f"airframe: {AIRFRAME}\nsimulator: {{autopilot: px4-1.13}}\n")
    cfg = build_config(parser.parse_args(["--config", str(sim_yaml)]))
    assert cfg.autopilot == "px4-1.13"
    cfg = build_config(parser.parse_args(["--config", str(sim_yaml), "--fc", "px4-1.14", "--params", str(tmp_path / "px4.params")]))
    assert cfg.autopilot == "px4-1.14" and cfg.params_file == str(tmp_path / "px4.params")
    with pytest.raises(SystemExit):
        parser.parse_args(["--fc", "px4-1.12"])
    with pytest.raises(ConfigError, match="COM_OBL_ACT"):  # a 1.13 parameter in a file run as 1.14
        sim_yaml.write_text(f"airframe: {AIRFRAME}\nsimulator: {{autopilot: px4-1.13, params: {{COM_OBL_ACT: 1}}}}\n")
        build_config(parser.parse_args(["--config", str(sim_yaml), "--fc", "px4-1.14"]))
    # --fc ardupilot without --config: config/sitl.yaml's PX4 parameters would be refused, so the
    # bundled config/ardupilot_sitl.yaml is flown; a --config given is kept
    cfg = build_config(parser.parse_args(["--fc", "ardupilot"]))
    assert cfg.autopilot == "ardupilot" and cfg.params["FS_THR_ENABLE"] == 0
    mine = tmp_path / "mine.yaml"  # a PX4 deployment of the user's own, run as ardupilot: refused
    mine.write_text(f"airframe: {AIRFRAME}\nsimulator: {{params: {{COM_OBL_RC_ACT: 4}}}}\n")
    with pytest.raises(ConfigError, match="COM_OBL_RC_ACT"):
        build_config(parser.parse_args(["--config", str(mine), "--fc", "ardupilot"]))


def test_a_measured_thrust_table_gets_a_fitted_thr_mdl_fac():
    af = load_airframe(AIRFRAME)
    table = [[-1.0, -12.0], [0.0, 0.0], [0.5, 4.5], [1.0, 12.0]]  # between linear and square
    rotors = tuple(dataclasses.replace(r, thrust_min=-12.0, thrust_max=12.0) for r in af.rotors)
    af = dataclasses.replace(af, rotors=rotors, motor_config={"model": "table", "table": table})
    warnings = []
    f = fc_px4.airframe_parameters(af, warnings)["THR_MDL_FAC"]
    assert 0.0 < f < 1.0 and any("least-squares fit" in w for w in warnings)
    assert f * 0.25 + (1 - f) * 0.5 == pytest.approx(4.5 / 12.0, abs=0.02)


def test_a_parameter_file_is_read_as_safely_as_a_yaml(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match="not a regular file"):
        read_params_file(str(fifo))
    (tmp_path / "bad.params").write_text("1\t1\tCA_METHOD\tzero\t6\n")
    with pytest.raises(ConfigError, match="line 1: 'CA_METHOD': 'zero' is not a number"):
        read_params_file(str(tmp_path / "bad.params"))


def test_yaw_rate_gain_caps_a_tilted_airframes_yaw_loop_at_its_roll_loop():
    """PX4's MC_ROLLRATE_P 0.15 / MC_YAWRATE_P 0.2 (mc_rate_control_params.c) act on normalised
    torques (ControlAllocationPseudoInverse.cpp: roll by the pinv column's norm over half its
    non-zero entries, yaw by its largest entry). The tilted hexarotor's r x u makes a unit of yaw
    ~10 x a flat rotor set's, and unscaled the yaw-rate loop (K P tau / I, 1/s) outran the roll
    loop and oscillated (docs/safety.md "Stop paths"); MC_YAWRATE_K brings it to the roll loop's,
    and a planar frame, whose yaw loop is the slower, keeps PX4's 1."""
    tilted = load_airframe(os.path.join(ROOT, "config", "airframes", "tilted_hex_1p5kg.yaml"))
    planar = load_airframe(os.path.join(ROOT, "config", "airframes", "conventional_hex.yaml"))

    def loops(af):  # (roll, yaw) loop gains, 1/s, B built here from first principles
        rot = fc_px4.rotor_parameters(af)
        B = np.zeros((6, len(rot)))
        for i, r in enumerate(rot):
            u = np.array([r["AX"], r["AY"], r["AZ"]]) / math.hypot(r["AX"], r["AY"], r["AZ"])
            B[:3, i] = r["CT"] * (np.cross([r["PX"], r["PY"], r["PZ"]], u) - r["KM"] * u)
            B[3:, i] = r["CT"] * u
        mix = np.linalg.pinv(B)
        roll = max(np.linalg.norm(mix[:, a]) / math.sqrt(np.count_nonzero(np.abs(mix[:, a]) > 1e-3) / 2.0) for a in (0, 1))
        yaw = np.max(mix[:, 2])
        return 0.15 / roll / af.inertia[0][0], 0.2 / yaw / af.inertia[2][2]

    roll, yaw = loops(tilted)
    assert yaw > 1.3 * roll  # PX4's defaults make this frame's yaw loop the faster
    k = fc_px4.airframe_parameters(tilted)["MC_YAWRATE_K"]
    assert k * yaw == pytest.approx(roll, rel=1e-3)
    roll, yaw = loops(planar)
    assert yaw < roll and fc_px4.airframe_parameters(planar)["MC_YAWRATE_K"] == 1.0
