"""Deployment YAML: every bad value ends with exit code 2 and one line naming the file and key."""

import copy
import math
import dataclasses
import os

import pytest
import yaml

from hexa_offboard import cli
from hexa_offboard import config as config_module
from hexa_offboard.config import load_deployment
from hexa_offboard.errors import ConfigError
from hexa_offboard.schema import Group, Key
from hexa_offboard.yamlcheck import Section

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
AIRFRAMES = os.path.join(ROOT, "config", "airframes")

BASE = {
    "airframe": os.path.join(AIRFRAMES, "tilted_hex_1p5kg.yaml"),
    "simulator": {"anything": "is the simulator's business"},
    "link": {"connection": "udpin:127.0.0.1:14540", "fc_system_id": 1},
    "telemetry": {"source": "attitude_position", "rate_hz": 250},
    "control": {
        "rate_hz": 250,
        "gains": {"kp1": [2.0, 2.0, 2.0], "kp2": 13.5, "kd": [0.4, 0.4, 0.55, 9.0, 9.0, 9.0]},
        "actuator": {"message": "set_actuator_control_target", "group": 0},
    },
    "handshake": {"auto_offboard": False, "auto_arm": False},
    "mission": {
        "takeoff": {"height_m": 1.5, "duration_s": 3.0},
        "trajectory": {"type": "paper", "duration_s": 16.0, "ramp_s": 2.0, "radius_m": 1.0},
        "land": {"speed_m_s": 0.5},
    },
    "failsafe": {"telemetry_timeout_s": 0.5, "on_telemetry_loss": "stop"},
    "logging": {"dir": "logs"},
}

WAYPOINTS = {"type": "waypoints", "points": [{"position_m": [1.0, 0.0, -1.5], "transit_s": 2.0}]}


def write(tmp_path, data, name="deploy.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return str(path)


def mutate(path_keys, value):
    data = copy.deepcopy(BASE)
    node = data
    *parents, last = path_keys
    for k in parents:
        node = node.setdefault(k, {})  # an optional section BASE leaves out
    if value is DELETE:
        del node[last]
    else:
        node[last] = value
    return data


DELETE = object()

# (keys to change, new value, the key the message must name)
BAD = [
    # link
    (["link", "connection"], 14540, "link.connection"),
    (["link", "connection"], "serial", "link.connection"),
    (["link", "connection"], "udpin:localhost:99999", "link.connection"),
    (["link", "connection"], DELETE, "link.connection"),
    (["link", "system_id"], "one", "link.system_id"),
    (["link", "system_id"], 0, "link.system_id"),
    (["link", "component_id"], 256, "link.component_id"),
    (["link", "fc_system_id"], "autopilot", "link.fc_system_id"),
    (["link", "fc_system_id"], 0, "link.fc_system_id"),
    (["link", "fc_component_id"], 2.5, "link.fc_component_id"),
    (["link", "fc_timeout_s"], -1, "link.fc_timeout_s"),
    (["link", "fc_timeout_s"], "10s", "link.fc_timeout_s"),
    (["link", "heartbeat_timeout_s"], 0.5, "link.heartbeat_timeout_s"),
    (["link", "baud"], 57600, "link.baud"),
    # telemetry
    (["telemetry", "source"], "gps", "telemetry.source"),
    (["telemetry", "rate_hz"], 5, "telemetry.rate_hz"),
    (["telemetry", "rate_hz"], [250], "telemetry.rate_hz"),
    (["telemetry", "request_rates"], "yes", "telemetry.request_rates"),
    (["telemetry", "max_state_age_s"], 0.001, "telemetry.max_state_age_s"),
    (["telemetry", "max_skew_s"], 0, "telemetry.max_skew_s"),
    (["telemetry", "sources"], "odometry", "telemetry.sources"),
    # control
    (["control", "rate_hz"], 5000, "control.rate_hz"),
    (["control", "rate_hz"], True, "control.rate_hz"),
    (["control", "gains"], DELETE, "control.gains"),
    (["control", "gains", "kp2"], -1.0, "control.gains.kp2"),
    (["control", "gains", "kp2"], "stiff", "control.gains.kp2"),
    (["control", "gains", "kp1"], [1.0, 2.0], "control.gains.kp1"),
    (["control", "gains", "kp1"], [-1.0, 2.0, 2.0], "control.gains.kp1"),
    (["control", "gains", "kd"], [1.0, 2.0], "control.gains.kd"),
    (["control", "gains", "ki"], 1.0, "control.gains.ki"),
    (["control", "gravity_m_s2"], 0, "control.gravity_m_s2"),
    (["control", "actuator", "message"], "hil_actuator_controls", "control.actuator.message"),
    (["control", "actuator", "group"], -1, "control.actuator.group"),
    (["control", "actuator", "message"], "do_set_actuator", "control.actuator.message"),
    (["control", "actuator", "target_system"], 999, "control.actuator.target_system"),
    # handshake
    (["handshake", "auto_arm"], "true", "handshake.auto_arm"),
    (["handshake", "auto_offboard"], 1, "handshake.auto_offboard"),
    (["handshake", "stream_before_offboard_s"], 0.1, "handshake.stream_before_offboard_s"),
    (["handshake", "timeout_s"], 0, "handshake.timeout_s"),
    (["handshake", "auto_land"], True, "handshake.auto_land"),
    # mission
    (["mission", "takeoff", "height_m"], 0.1, "mission.takeoff.height_m"),
    (["mission", "takeoff", "duration_s"], "slow", "mission.takeoff.duration_s"),
    (["mission", "trajectory", "type"], "loop", "mission.trajectory.type"),
    (["mission", "trajectory", "radius_m"], 5.0, "mission.trajectory.radius_m"),
    (["mission", "trajectory", "ramp_s"], 9.0, "mission.trajectory.ramp_s"),
    (["mission", "trajectory", "omega_rad_s"], 0, "mission.trajectory.omega_rad_s"),
    (["mission", "trajectory", "attitude_scale"], -1, "mission.trajectory.attitude_scale"),
    (["mission", "trajectory", "points"], [], "mission.trajectory.points"),
    (["mission", "land", "speed_m_s"], 0, "mission.land.speed_m_s"),
    (["mission", "land", "sink_m"], 2.0, "mission.land.sink_m"),
    (["mission", "land", "flare"], 1, "mission.land.flare"),
    # failsafe
    (["failsafe", "on_telemetry_loss"], "panic", "failsafe.on_telemetry_loss"),
    (["failsafe", "on_fc_lost"], "land", "failsafe.on_fc_lost"),
    (["failsafe", "on_signal"], "ignore", "failsafe.on_signal"),
    (["failsafe", "telemetry_timeout_s"], 0.01, "failsafe.telemetry_timeout_s"),
    (["failsafe", "telemetry_lost_s"], 0.1, "failsafe.telemetry_lost_s"),
    (["failsafe", "land_timeout_s"], -5, "failsafe.land_timeout_s"),
    # logging
    (["logging", "dir"], "", "logging.dir"),
    (["logging", "dir"], 7, "logging.dir"),
    (["logging", "tlog"], "on", "logging.tlog"),
    (["logging", "flush_interval_s"], 0, "logging.flush_interval_s"),
    # top level
    (["extras"], {"a": 1}, "extras"),
    (["link"], DELETE, "link"),
    (["airframe"], 5, "airframe"),
    (["airframe"], DELETE, "airframe"),
    (["airframe"], "no_such_airframe.yaml", "airframe"),
    (["airframe"], os.path.join(AIRFRAMES, "conventional_hex.yaml"), "airframe"),  # rank 4
]

BAD_WAYPOINTS = [
    (["points", 0, "position_m"], [1.0, 0.0, 0.0], "mission.trajectory.points[0].position_m"),  # on the ground
    (["points", 0, "position_m"], [1.0, 0.0], "mission.trajectory.points[0].position_m"),
    (["points", 0, "transit_s"], DELETE, "mission.trajectory.points[0].transit_s"),
    (["points", 0, "attitude_deg"], ["level", 0.0, 0.0], "mission.trajectory.points[0].attitude_deg[0]"),
    (["points", 0, "speed"], 1.0, "mission.trajectory.points[0].speed"),
]


def expect_exit_2(capsys, path, key):
    code = cli.main(["check", "--config", path])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.count("\n") == 0 and "Traceback" not in err
    assert key in err and os.path.basename(path) in err
    return err


@pytest.mark.parametrize("keys, value, key", BAD, ids=[f"{b[2]}={b[1]!r}"[:60] for b in BAD])
def test_bad_value_exits_2_naming_the_key(tmp_path, capsys, keys, value, key):
    expect_exit_2(capsys, write(tmp_path, mutate(keys, value)), key)


@pytest.mark.parametrize("keys, value, key", BAD_WAYPOINTS, ids=[b[2] for b in BAD_WAYPOINTS])
def test_bad_waypoint_exits_2_naming_the_key(tmp_path, capsys, keys, value, key):
    data = mutate(["mission", "trajectory"], copy.deepcopy(WAYPOINTS))
    node = data["mission"]["trajectory"]
    for k in keys[:-1]:
        node = node[k]
    if value is DELETE:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    expect_exit_2(capsys, write(tmp_path, data), key)


def test_bad_value_inside_the_airframe_file_names_that_file(tmp_path, capsys):
    af = yaml.safe_load(open(os.path.join(AIRFRAMES, "tilted_hex_1p5kg.yaml")))
    af["mass"] = -1.5
    (tmp_path / "frame.yaml").write_text(yaml.safe_dump(af))
    path = write(tmp_path, mutate(["airframe"], "frame.yaml"))  # relative to the deployment
    code = cli.main(["check", "--config", path])
    err = capsys.readouterr().err
    assert code == 2 and "frame.yaml" in err and "mass" in err


def test_missing_deployment_file(tmp_path, capsys):
    expect_missing = str(tmp_path / "nowhere.yaml")
    assert cli.main(["check", "--config", expect_missing]) == 2
    assert "nowhere.yaml" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["directory", "binary", "malformed", "permission"])
def test_unreadable_deployment_file(tmp_path, capsys, kind):
    path = tmp_path / "deploy.yaml"
    if kind == "directory":
        path.mkdir()
    elif kind == "binary":
        path.write_bytes(b"link:\n  connection: \xff\xfe\n")
    elif kind == "malformed":
        path.write_text("link: [unclosed\n")
    else:
        if os.geteuid() == 0:
            pytest.skip("root reads any file regardless of its mode")
        path.write_text(yaml.safe_dump(BASE))
        path.chmod(0)
    assert cli.main(["check", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "deploy.yaml" in err and err.count("\n") == 0


def test_valid_deployment_reads_into_typed_values(tmp_path):
    data = mutate(["link", "fc_system_id"], None)
    dep = load_deployment(write(tmp_path, data))
    assert dep.link.fc_system_id is None  # null: the first autopilot heard
    assert dep.link.endpoint.kind == "udpin" and dep.link.endpoint.port == 14540
    assert dep.link.component_id == 191  # MAV_COMP_ID_ONBOARD_COMPUTER by default
    assert dep.handshake.auto_arm is False and dep.handshake.disarm_when_done is False
    assert dep.control.gains.kp2 == 13.5 and dep.control.gains.kd.shape == (6, 6)
    assert dep.mission.trajectory.radius_m == 1.0 and dep.failsafe.on_signal == "land"
    assert dep.airframe.n_rotors == 6
    with pytest.raises(Exception):
        dep.link.system_id = 3  # frozen


@pytest.mark.parametrize("name", ["sitl.yaml", "px4_serial_example.yaml"])
def test_shipped_deployments_are_valid(capsys, name):
    path = os.path.join(ROOT, "config", name)
    assert cli.main(["check", "--config", path]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "rank 6" in out and "hover margin" in out


def test_do_set_actuator_is_refused_with_the_reason(tmp_path):
    """MAV_CMD_DO_SET_ACTUATOR cannot enter or hold OFFBOARD and latches with no timeout: the
    service no longer offers it, and says why instead of 'not one of the choices'."""
    from hexa_offboard.errors import ConfigError

    data = copy.deepcopy(BASE)
    data["control"]["actuator"] = {"message": "do_set_actuator"}
    with pytest.raises(ConfigError) as exc:
        load_deployment(write(tmp_path, data))
    assert exc.value.key == "control.actuator.message" and "cannot enter or hold OFFBOARD" in str(exc.value)


# ------------------------------------------------------------- one declaration per key


def test_docs_key_table_is_the_generated_one():
    """docs/service.md's table is made from the declaration: regenerate it with
    `python -m hexa_offboard.config --write` after changing a key."""
    assert config_module.DOC_TABLE.committed() == config_module.DOC_TABLE.generated()


def _declared(kinds):
    for path, k, attrs in config_module.DEPLOYMENT.keys():
        if isinstance(k, Key) and k.kind in kinds and attrs is not None and k.when is None:
            yield path, k


WRONG = {"number": "fast", "integer": 2.5, "boolean": "yes", "string": 7, "id": "autopilot"}


@pytest.mark.parametrize("path, key", list(_declared(WRONG)), ids=lambda v: v if isinstance(v, str) else "")
def test_every_declared_key_is_read_and_checked(tmp_path, capsys, path, key):
    """Each key of the declaration reaches the file: a value of the wrong type is exit 2 naming it."""
    expect_exit_2(capsys, write(tmp_path, mutate(path.split("."), WRONG[key.kind])), path)


@pytest.mark.parametrize("path, key", [(p, k) for p, k in _declared(("number",)) if k.le is not None])
def test_every_upper_bound_is_enforced(tmp_path, capsys, path, key):
    err = expect_exit_2(capsys, write(tmp_path, mutate(path.split("."), key.le * 10 + 1)), path)
    assert f"<= {key.le}" in err


def test_machine_config_defaults_and_values_come_from_the_declaration(tmp_path):
    from hexa_offboard.service import MachineConfig

    machine_keys = [(p, k) for p, k, _ in config_module.DEPLOYMENT.keys() if isinstance(k, Key) and k.machine]
    assert len(machine_keys) == len(dataclasses.fields(MachineConfig)) - 2  # + intervals, version_wait_s
    for path, k in machine_keys:
        assert getattr(MachineConfig(), k.machine) == config_module.DEFAULTS[path]
    # every machine key read from a file lands in the machine's config, by the declaration alone
    changed = {"link.fc_timeout_s": 20.0, "link.heartbeat_timeout_s": 4.0, "telemetry.max_state_age_s": 0.04,
               "handshake.auto_offboard": True, "handshake.auto_arm": True, "handshake.stream_before_offboard_s": 2.0,
               "handshake.retry_s": 0.7, "handshake.timeout_s": 12.0, "handshake.disarm_when_done": False,
               "failsafe.telemetry_timeout_s": 0.6, "failsafe.telemetry_lost_s": 3.0, "failsafe.on_telemetry_loss": "descend",
               "failsafe.on_fc_lost": "descend", "failsafe.on_signal": "stop", "failsafe.land_timeout_s": 40.0,
               "control.output": "attitude_thrust", "failsafe.handover": "hold", "failsafe.handover_timeout_s": 5.0,
               "failsafe.landed_disarm_wait_s": 2.0, "mission.takeoff.height_m": 2.5}
    assert set(changed) == {p for p, _ in machine_keys}
    data = copy.deepcopy(BASE)
    for path, value in changed.items():
        node = data
        *parents, last = path.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value
    m = config_module.machine_config(load_deployment(write(tmp_path, data)))
    for path, k in machine_keys:
        assert getattr(m, k.machine) == changed[path], path


def test_a_new_key_is_one_line_in_its_group(tmp_path):
    """What another developer does to add a key (say control.profile): one Key in CONTROL's entries."""
    group = config_module.CONTROL
    extended = Group(group.name, group.path, group.entries + (Key.string("profile", "px4", choices=("px4", "ardupilot"), doc="x"),), group.checks)
    af = load_deployment(write(tmp_path, BASE)).airframe
    ctl = dict(BASE["control"], profile="ardupilot")
    assert extended.read(Section(ctl, "f.yaml", "control"), {"airframe": af, "base_dir": str(tmp_path)}).profile == "ardupilot"
    assert extended.read(Section(BASE["control"], "f.yaml", "control"), {"airframe": af, "base_dir": "."}).profile == "px4"
    assert "`control.profile`" in Group("D", "", (extended,)).doc_table()


# ------------------------------------------------------------- the simulator: section


def sitl_like(tmp_path, simulator):
    """config/sitl.yaml with its airframe path made absolute and `simulator` replaced."""
    data = yaml.safe_load(open(os.path.join(ROOT, "config", "sitl.yaml")))
    data["airframe"] = os.path.join(ROOT, "config", data["airframe"])
    data["simulator"] = simulator
    data["logging"] = {"dir": str(tmp_path / "logs")}
    return write(tmp_path, data, "mine.yaml")


def test_check_validates_the_simulator_section_with_the_simulators_reader(tmp_path, capsys):
    path = sitl_like(tmp_path, {"physics_rat": 2000})
    err = expect_exit_2(capsys, path, "simulator.physics_rat")
    assert "unknown key" in err
    assert cli.main(["check", "--config", sitl_like(tmp_path, {"physics_rate": 2000})]) == 0
    assert "simulator section: valid; physics 2000 Hz" in capsys.readouterr().out


def test_demo_names_the_users_file_for_a_simulator_typo_and_starts_nothing(tmp_path, capsys):
    path = sitl_like(tmp_path, {"pacing": {"mode": "warp"}})
    code = cli.main(["demo", "--config", path, "--no-plots"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0, err
    assert path in err and "simulator.pacing.mode" in err and "deployment.yaml" not in err
    assert not (tmp_path / "logs").exists()  # no demo folder, no processes


# ---------------------------------------------------------------------------- hostile files

# the anchors live in the simulator's section, which the service skips: only the value is the bomb
BOMB = """simulator:
  a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]
  b: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]
  c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]
  d: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c]
  e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d]
  f: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e]
  g: &g [*f, *f, *f, *f, *f, *f, *f, *f, *f]
  h: &h [*g, *g, *g, *g, *g, *g, *g, *g, *g]
  i: &i [*h, *h, *h, *h, *h, *h, *h, *h, *h]
"""


@pytest.mark.parametrize("where", [["control", "rate_hz"], ["link", "connection"], ["mission", "trajectory", "type"], ["telemetry", "source"]])
def test_an_alias_bomb_as_a_value_is_refused_without_expanding_it(tmp_path, where):
    """9^9 strings once expanded: the error message's repr() of it used to take gigabytes and end
    in a traceback. Now the message shows a few items and the key, in milliseconds."""
    import time as _time

    data = copy.deepcopy(BASE)
    del data["simulator"]
    node = data
    for k in where[:-1]:
        node = node.setdefault(k, {})
    node[where[-1]] = "BOMB"
    text = BOMB + yaml.safe_dump(data).replace("BOMB", "*i")
    path = tmp_path / "bomb.yaml"
    path.write_text(text)
    t0 = _time.perf_counter()
    with pytest.raises(ConfigError) as exc:
        load_deployment(str(path))
    assert _time.perf_counter() - t0 < 5.0  # not a timing test: a guard against hanging for minutes
    assert exc.value.key == ".".join(where) and len(str(exc.value)) < 600


def test_a_fifo_or_a_device_as_the_airframe_is_refused_not_waited_on(tmp_path):
    fifo = tmp_path / "airframe.yaml"
    os.mkfifo(fifo)  # opening it for reading would block until a writer came: for ever
    data = copy.deepcopy(BASE)
    data["airframe"] = str(fifo)
    with pytest.raises(ConfigError) as exc:
        load_deployment(write(tmp_path, data))
    assert "not a regular file" in str(exc.value) and exc.value.key == "airframe"
    data["airframe"] = "/dev/zero"  # would never end
    with pytest.raises(ConfigError) as exc:
        load_deployment(write(tmp_path, data))
    assert "not a regular file" in str(exc.value)


def test_an_oversized_configuration_file_is_refused(tmp_path):
    from hexa_offboard.yamlcheck import MAX_YAML_BYTES

    path = tmp_path / "huge.yaml"
    path.write_text(yaml.safe_dump(BASE) + "#" * (MAX_YAML_BYTES + 1) + "\n")
    with pytest.raises(ConfigError) as exc:
        load_deployment(str(path))
    assert f"at most {MAX_YAML_BYTES} bytes" in str(exc.value)


@pytest.mark.parametrize("connection, every", [("udpin:0:14540", True), ("udpin:0.0.0.0:14540", True), ("udpin:[::]:14540", True),
                                               ("udpin:127.0.0.1:14540", False), ("udpin:localhost:14540", False), ("udpout:0.0.0.0:14540", False)])
def test_binding_every_interface_is_judged_on_the_resolved_address(tmp_path, connection, every):
    """`udpin:0:` binds every interface as surely as 0.0.0.0 does, and got no warning."""
    from hexa_offboard.config import link_warnings

    data = copy.deepcopy(BASE)
    data["link"]["connection"] = connection
    warnings = link_warnings(load_deployment(write(tmp_path, data)))
    assert any("listens on every interface" in w for w in warnings) == every


@pytest.mark.parametrize("gains, words", [
    ({"kp2": 1.0e300}, "the translation x loop is unstable at 250 Hz"),  # passed check and flew into the ground
    ({"kp1": [500.0, 500.0, 500.0]}, "the rotation x loop is unstable"),
    ({"kd": [0.4, 0.4, 0.55, 1.0e6, 1.0e6, 1.0e6]}, "saturate at any error"),
])
def test_gains_that_cannot_fly_the_airframe_are_refused_with_the_figure(tmp_path, gains, words):
    data = copy.deepcopy(BASE)
    data["control"]["gains"].update(gains)
    with pytest.raises(ConfigError) as exc:
        load_deployment(write(tmp_path, data))
    assert exc.value.key == "control.gains" and words in str(exc.value)


def test_the_shipped_gains_are_stable_with_margin_at_their_rate():
    from hexa_offboard.gaincheck import check_gains, loop_radius

    dep = load_deployment(os.path.join(ROOT, "config", "sitl.yaml"))
    r = check_gains(dep.airframe, dep.control.gains, dep.control.rate_hz)
    assert r.refusals == [] and max(r.radius.values()) < 0.995
    # kp2 40 (the retune for the simulator's physics: a sagging pack leaves ~4 % of the thrust
    # short and nothing integrates) asks for the 3.3 N the A2807s spare at zero torque in their
    # weakest direction (F_min 18.0 N less the 14.7 N weight) at 8.3 cm of position error; kp2
    # 13.5 did at 25 cm. The check says so, and that is all it says.
    assert r.warnings == ["kp2 saturates the rotors at an error of 0.0827 m"]
    # the same loop by hand: kp2 13.5, kd 9 on 1.5 kg is 1.5 s^2 + 9 s + 13.5 = 1.5 (s + 3)^2, a
    # double pole at -3 rad/s, so z = e^{-3 T} = 0.98807 at 250 Hz; the hold and the delay move it
    # a little at this rate, and across 1 at 2 Hz
    assert loop_radius(1.5, 13.5, 9.0, 1 / 250) == pytest.approx(math.exp(-3 / 250), abs=2e-3)
    assert loop_radius(1.5, 13.5, 9.0, 1 / 10) < 1.0 and loop_radius(1.5, 13.5, 9.0, 1 / 2) >= 1.0
