"""The simulator's configuration: YAML -> validated, typed `SimConfig` with errors naming the key.

Two file layouts are accepted:

* a deployment file such as config/sitl.yaml: a top-level `airframe:` (path relative to the
  file's folder) and a `simulator:` section; any other top-level section belongs to someone else
  (the service) and is ignored;
* a standalone simulator file: `airframe:` and the simulator keys at the top level.

Everything inside the simulator section is checked strictly (unknown keys are errors).
Events can also come from the command line as `key=value` tokens (see `parse_event_spec`).
"""

from __future__ import annotations

import ipaddress
import math
import os
import dataclasses
from dataclasses import dataclass, replace

from hexa_offboard.airframe import Airframe, airframe_from_section, load_airframe
from hexa_offboard.errors import ConfigError
from hexa_offboard.schema import Computed, DocTable, Group, Key
from hexa_offboard.signing import SIGNING_KEYS, SigningConfig, signing_from_section
from hexa_offboard.yamlcheck import Section, load_yaml_file, short
from sim.autopilots import DEFAULT_PROFILE, PROFILES, profile_class
from sim.params import SIM_DEFS, read_params_file
from sim.physics import PHYSICS, PhysicsConfig, motor_time_constant_default, physics_from_section

# Telemetry streams the simulator can send, with its own default rates (Hz): what a profile that
# does not say otherwise sends (AutopilotProfile.stream_set); the PX4 profiles send PX4's sets
# (px4_common.PX4_STREAMS). The streams after ACTUATOR_OUTPUT_STATUS are off unless a profile or
# the configuration turns them on.
STREAM_DEFAULTS_HZ = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "HIGHRES_IMU": 50.0,
    "ACTUATOR_OUTPUT_STATUS": 10.0,
    "ATTITUDE": 0.0,
    "GLOBAL_POSITION_INT": 0.0,
    "GPS_RAW_INT": 0.0,
    "HOME_POSITION": 0.0,
    "VFR_HUD": 0.0,
    "ALTITUDE": 0.0,
    "BATTERY_STATUS": 0.0,
    "TIMESYNC": 0.0,
}
GCS_GENERIC_HZ = {"ATTITUDE_QUATERNION": 10.0, "LOCAL_POSITION_NED": 5.0, "ODOMETRY": 0.0, "HIGHRES_IMU": 0.0, "ACTUATOR_OUTPUT_STATUS": 2.0}
LINK_KINDS = ("onboard", "normal")  # PX4's MAV_x_MODE names: a companion's link, a ground station's

PACING_MODES = ("realtime", "lockstep")
EVENT_TYPES = ("impulse", "wrench", "rotor_failure", "wind", "surface_add", "surface_move", "surface_remove")
MAX_TOOL_REACH_M = 2.0  # a tool tip further from the centre of mass than this is a typo


@dataclass(frozen=True)
class LinkConfig:
    name: str
    bind: tuple[str, int]  # local address of the simulator's socket (port 0 = any free port)
    send_to: tuple[str, int] | None  # where to send before anyone has talked to us (None: wait)
    streams_hz: dict  # stream name -> Hz for this link (0 = off)
    partner: str = "first"  # whom to answer: the first sender for good (PX4), or the latest one (opt-in)


@dataclass(frozen=True)
class Event:
    """A scripted disturbance at simulated time `at` (s).

    impulse/wrench: `force`/`torque` (N, N m) in `frame` ('world' NED or 'body' FRD) for
    `duration` s (an impulse is a short wrench; a wrench without duration lasts for ever);
    rotor_failure: rotor `rotor` (1-based) produces no thrust from `at` on;
    wind: from `at` on, the world-frame (NED) force `force` plus the drag
    `drag * (wind_velocity - vehicle_velocity)`.
    """

    type: str
    at: float
    force: tuple = (0.0, 0.0, 0.0)
    torque: tuple = (0.0, 0.0, 0.0)
    frame: str = "world"
    duration: float = math.inf
    rotor: int = 0
    velocity: tuple = (0.0, 0.0, 0.0)
    drag: float = 0.0
    surface: "Surface | None" = None  # surface_add: the new surface; surface_move: its new point/normal
    name: str = ""  # surface_move / surface_remove: which surface


@dataclass(frozen=True)
class Surface:
    """A rigid plane the tool tip can touch (sim/vehicle.py "Contact"): `point` on it (NED, m),
    unit `normal` out of it (towards free space), penalty `stiffness` (N/m) and `damping`
    (N s/m) on the tip's penetration, Coulomb `friction` coefficient on its sliding."""

    name: str
    point: tuple
    normal: tuple
    stiffness: float
    damping: float
    friction: float


# ------------------------------------------------------------------------------ loading


def default_links(autopilot: str = DEFAULT_PROFILE) -> tuple:
    """PX4 SITL's: the onboard link binds 14580 and sends to 14540, the GCS link 18570 -> 14550."""
    return (
        LinkConfig("companion", ("127.0.0.1", 14580), ("127.0.0.1", 14540), stream_defaults(autopilot)),
        LinkConfig("gcs", ("127.0.0.1", 18570), ("127.0.0.1", 14550), stream_defaults(autopilot, "normal")),
    )


def generic_streams(kind: str) -> dict:
    """The simulator's own stream set for a link kind (a profile's starting point)."""
    rates = dict(STREAM_DEFAULTS_HZ)
    if kind == "normal":
        rates.update(GCS_GENERIC_HZ)
    return rates


def load_config(path: str) -> SimConfig:
    """Read a deployment (config/sitl.yaml) or standalone simulator YAML."""
    path = os.fspath(path)
    return config_from_data(load_yaml_file(path), source=path, base_dir=os.path.dirname(os.path.abspath(path)))


def config_from_data(data, source: str = "<data>", base_dir: str = ".") -> SimConfig:
    top = Section(data, source)
    if top.has("simulator"):
        airframe = _read_airframe(top, base_dir)
        sec = top.section("simulator")  # the other top-level sections are the service's
    else:
        sec = top
        airframe = _read_airframe(sec, base_dir)
    return SIMULATOR.read(sec, {"airframe": airframe, "base_dir": base_dir}, airframe=airframe, source=source)


def _read_airframe(sec: Section, base_dir: str) -> Airframe:
    value = sec.raw("airframe")
    if isinstance(value, str):
        path = value if os.path.isabs(value) else os.path.join(base_dir, value)
        return load_airframe(path)
    if isinstance(value, dict):
        return airframe_from_section(Section(value, sec.source, sec.key("airframe")))
    raise sec.error("airframe", "expected a path to an airframe YAML or an airframe mapping")


def stream_defaults(autopilot: str, kind: str = "onboard") -> dict:
    """Every stream's default rate on a link of `kind`, as the profile's firmware sets it."""
    rates = {name: 0.0 for name in STREAM_DEFAULTS_HZ}
    rates.update(profile_class(autopilot).stream_set(kind))
    return rates


def _read_streams(sec: Section, name: str, values: dict, ctx: dict) -> dict:
    return _read_rates(sec.section(name, {}), stream_defaults(values["autopilot"]))


def _read_links_key(sec: Section, name: str, values: dict, ctx: dict) -> tuple:
    ap = values["autopilot"]
    return _read_links(sec, values["streams"], stream_defaults(ap), stream_defaults(ap, "normal"))


def _read_params(sec: Section, name: str, values: dict, ctx: dict) -> dict:
    autopilot = values["autopilot"]
    defs = {d.name: d for d in SIM_DEFS + profile_class(autopilot).PARAM_DEFS}
    params_sec = sec.section(name, {})
    params = {}
    for pname in list(params_sec.data):
        if pname not in defs:
            raise params_sec.error(str(pname), f"unknown parameter of {autopilot} (known: {', '.join(sorted(defs))})")
        d = defs[pname]
        params[pname] = params_sec.number(pname, ge=d.minimum, le=d.maximum)
    params_sec.finish()
    return params


def _read_params_file(sec: Section, name: str, values: dict, ctx: dict) -> str | None:
    if sec.raw(name, None) is None:
        return None
    path = sec.string(name)
    path = path if os.path.isabs(path) else os.path.join(ctx["base_dir"], path)
    params_file_values(path, values["autopilot"])  # errors now, at load time
    return path


def params_file_values(path: str, autopilot: str) -> dict:
    """The values of a parameter file the profile simulates. Names of parameters the profile
    models (its prefixes) but does not have are errors (a typo must not pass); others (MAV_1_*,
    SER_*, ...) are for hardware the simulator does not have and are skipped."""
    defs = {d.name: d for d in profile_class(autopilot).PARAM_DEFS}
    prefixes = {n.split("_", 1)[0] + "_" for n in defs}
    out = {}
    for pname, value in read_params_file(path).items():
        if pname in defs:
            d = defs[pname]
            if not d.minimum <= value <= d.maximum:
                raise ConfigError(f"{pname} = {value:g} is outside {d.minimum:g}..{d.maximum:g}", source=path)
            out[pname] = value
        elif any(pname.startswith(pfx) for pfx in prefixes) and not pname.startswith("MAV_"):
            raise ConfigError(f"{short(pname)}: not a parameter of the simulated {autopilot}", source=path)
    return out


def _read_scripts(sec: Section, name: str, values: dict, ctx: dict) -> str:
    """`fc-setup`, or a folder of *.lua (the SD card's APM/scripts) made absolute."""
    value = sec.string(name, "fc-setup")
    if value == "fc-setup":
        return value
    path = value if os.path.isabs(value) else os.path.join(ctx["base_dir"], value)
    if not os.path.isdir(path):
        raise sec.error(name, f"not a folder: {short(path)} (give the folder of *.lua scripts, or fc-setup)")
    return os.path.abspath(path)


def _read_events(sec: Section, name: str, values: dict, ctx: dict) -> tuple:
    return tuple(event_from_section(e, ctx["airframe"].n_rotors) for e in sec.list_of_sections(name, []))


def _read_surfaces(sec: Section, name: str, values: dict, ctx: dict) -> tuple:
    surfaces = tuple(surface_from_section(s, f"surface {i + 1}") for i, s in enumerate(sec.list_of_sections(name, [])))
    names = [s.name for s in surfaces]
    for n in names:
        if names.count(n) > 1:
            raise sec.error(name, f"two surfaces are named {short(n)}")
    return surfaces


def _read_tool_tip(sec: Section, name: str, values: dict, ctx: dict) -> tuple:
    tip = tuple(sec.vector(name, 3, [0.0, 0.0, 0.0]))
    if math.hypot(*tip) > MAX_TOOL_REACH_M:
        raise sec.error(name, f"the tool tip is {math.hypot(*tip):.3g} m from the centre of mass (at most {MAX_TOOL_REACH_M:g} m)")
    return tip


def _unit_normal(sec: Section, key: str) -> tuple:
    n = sec.vector(key, 3)
    norm = math.hypot(*n)
    if not norm > 1e-9:
        raise sec.error(key, "the normal must be a non-zero vector")
    return tuple(x / norm for x in n)


def surface_from_section(sec: Section, default_name: str, finish: bool = True) -> Surface:
    s = Surface(
        name=sec.string("name", default_name),
        point=tuple(sec.vector("point", 3)),
        normal=_unit_normal(sec, "normal"),
        stiffness=sec.number("stiffness", gt=0.0, le=1e6),
        damping=sec.number("damping", 0.0, ge=0.0, le=1e4),
        friction=sec.number("friction", 0.0, ge=0.0, le=5.0),
    )
    if finish:
        sec.finish()
    return s


def surface_event_problem(surfaces, events) -> str | None:
    """Why the events' surface_move / surface_remove / surface_add do not fit the surfaces
    present at their times (in time order), or None."""
    present = {s.name for s in surfaces}
    for ev in sorted(events, key=lambda e: e.at):
        if ev.type == "surface_add":
            if ev.name in present:
                return f"surface_add at {ev.at:g} s: a surface named {short(ev.name)} already exists"
            present.add(ev.name)
        elif ev.type in ("surface_move", "surface_remove"):
            if ev.name not in present:
                return f"{ev.type} at {ev.at:g} s: no surface named {short(ev.name)} then (known: {', '.join(sorted(present)) or 'none'})"
            if ev.type == "surface_remove":
                present.discard(ev.name)
    return None


def check_surface_events(surfaces, events, source: str) -> None:
    why = surface_event_problem(surfaces, events)
    if why:
        raise ConfigError(why, source=source, key="--event")


def _check_surface_events(v, where, ctx):
    why = surface_event_problem(v["surfaces"], v["events"])
    if why:
        raise where("events", why)


def _read_signing(sec: Section, name: str, values: dict, ctx: dict) -> SigningConfig:
    return signing_from_section(sec.section(name, {}), ctx["base_dir"])


def _read_physics(sec: Section, name: str, values: dict, ctx: dict) -> PhysicsConfig:
    return physics_from_section(sec.section(name, {}), ctx["airframe"])


def _read_direction(sec: Section, name: str, values: dict, ctx: dict):
    return DIRECTION.read(sec.section(name, {}))


def _check_pacing(v, where, ctx):
    if v["pacing.mode"] == "lockstep" and v["pacing.lockstep_link"] not in {l.name for l in v["links"]}:
        raise where("pacing.lockstep_link", f"no link named {short(v['pacing.lockstep_link'])}")


def _read_rates(sec: Section, rates: dict) -> dict:
    for name in list(sec.data):
        if name not in STREAM_DEFAULTS_HZ:
            raise sec.error(str(name), f"unknown stream (known: {', '.join(STREAM_DEFAULTS_HZ)})")
        rates[name] = sec.number(name, ge=0.0, le=1000.0)
    sec.finish()
    return rates


# PX4's UDP link takes the first sender as its partner and never changes it
# (src/modules/mavlink/mavlink_receiver.cpp: _src_addr is set only while not yet
# initialized); `last` answers whoever sent last, an opt-in for clients that come back from
# a new port: it lets any process on the network take the link's telemetry. The ardupilot profile
# uses the same rule: inferred, not checked in ArduPilot's source (AP_HAL_SITL's UDP driver).
PARTNER_RULES = ("first", "last")


def _read_links(sec: Section, default_rates: dict, base: dict, normal: dict) -> tuple:
    """`default_rates`: the `streams` section over `base`, the onboard defaults it started from;
    `normal`: the profile's rates for a ground station's link (the one named `gcs`)."""
    if not sec.has("links"):
        links = default_links()
        return tuple(replace(l, streams_hz=_merge_gcs(l.name, default_rates, base, normal)) for l in links)
    value = sec.raw("links")
    if not isinstance(value, dict) or not value:
        raise sec.error("links", "expected a mapping of link name -> {bind, send_to, streams}")
    links = []
    bound = set()
    for name, body in value.items():
        ls = Section(body, sec.source, sec.key(f"links.{name}"))
        bind = parse_address(ls, "bind", ls.string("bind", "127.0.0.1:0"))
        send_to = ls.raw("send_to", None)
        send_to = None if send_to is None else parse_address(ls, "send_to", ls.string("send_to"), allow_zero=False)
        rates = _read_rates(ls.section("streams", {}), _merge_gcs(str(name), default_rates, base, normal))
        partner = ls.string("partner", "first", choices=PARTNER_RULES)
        ls.finish()
        if bind[1] != 0 and bind in bound:
            raise ls.error("bind", f"{bind[0]}:{bind[1]} is used by another link")
        bound.add(bind)
        links.append(LinkConfig(str(name), bind, send_to, rates, partner))
    return tuple(links)


def _merge_gcs(name: str, default_rates: dict, base: dict, normal: dict) -> dict:
    # A link named 'gcs' starts from the profile's ground-station rates unless the file sets defaults itself.
    if name != "gcs":
        return dict(default_rates)
    rates = dict(normal)
    for k, v in default_rates.items():
        if v != base[k]:
            rates[k] = v
    return rates


def parse_address(sec: Section, key: str, text: str, allow_zero: bool = True) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise sec.error(key, f"expected HOST:PORT, got {short(text)}")
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise sec.error(key, f"host must be an IPv4 address such as 127.0.0.1, got {short(host)}") from None
    if not port.isdigit() or not (0 if allow_zero else 1) <= int(port) <= 65535:
        raise sec.error(key, f"port must be {'0' if allow_zero else '1'}..65535, got {short(port)}")
    return host, int(port)


# ------------------------------------------------------------------------------ the keys
# One declaration per key (hexa_offboard.schema, as for the service's deployment keys): the
# readers, the unknown-key check, the records below and the docs/simulator.md table come from it.

DIRECTION = Group("DirectionFaults", "rx", (
    Key.number("loss", 0.0, ge=0.0, le=1.0, doc="probability a datagram is dropped"),
    Key.number("latency", 0.0, ge=0.0, le=10.0, doc="s, added to every datagram (simulated time)"),
    Key.number("jitter", 0.0, ge=0.0, le=10.0, doc="s, extra uniform [0, jitter) delay; never reorders datagrams"),
))
DirectionFaults = DIRECTION.record

NOISE = Group("SensorNoise", "noise", tuple(
    Key.number(name, 0.0, ge=0.0, le=100.0, doc=f"standard deviation, {doc}") for name, doc in (
        ("gyro", "rad/s, white noise"), ("accel", "m/s^2"), ("attitude", "rad, a small rotation about a random axis"),
        ("position", "m"), ("velocity", "m/s"))
))
SensorNoise = NOISE.record

HOME = Group("HomeConfig", "home", (
    Key.number("lat_deg", 47.397742, ge=-90.0, le=90.0, doc="WGS-84 latitude of the local NED origin (PX4 SITL's default home)"),
    Key.number("lon_deg", 8.545594, ge=-180.0, le=180.0, doc="longitude"),
    Key.number("alt_m", 488.0, ge=-500.0, le=10000.0, doc="m above mean sea level of the ground at the origin"),
), doc="where the vehicle is on Earth: GLOBAL_POSITION_INT, GPS_RAW_INT, HOME_POSITION, ALTITUDE, VFR_HUD")
HomeConfig = HOME.record

FAULTS = Group("FaultConfig", "faults", (
    Key.integer("seed", 1, ge=0, doc="seed of every random process (loss, jitter, noise)"),
    Key.custom("rx", _read_direction, DirectionFaults(), items=DIRECTION, shown_default="none", shown_type="section", doc="datagrams towards the simulator"),
    Key.custom("tx", _read_direction, DirectionFaults(), items=DIRECTION, shown_default="none", shown_type="section", doc="datagrams from the simulator"),
    NOISE,
))
FaultConfig = FAULTS.record

SIMULATOR = Group("SimConfig", "simulator", (
    Key.string("autopilot", DEFAULT_PROFILE, choices=tuple(PROFILES), doc="the firmware the simulator behaves like (\"Autopilot profiles\" below); `--fc` overrides"),
    Key.integer("system_id", 1, ge=1, le=255, doc="MAVLink identity (PX4's)"),
    Key.integer("component_id", 1, ge=1, le=255, doc="MAVLink identity (PX4's)"),
    Key.number("physics_rate", 1000.0, ge=1000.0, le=20000.0, doc="Hz, rigid-body integration"),
    Key.custom("physics", _read_physics, PhysicsConfig.ideal(), items=PHYSICS, shown_default="", shown_type="section", doc=PHYSICS.doc),
    Key.number("motor_time_constant", Computed(lambda v: motor_time_constant_default(v["physics"]), "the airframe's hardware.motor.time_constant, else 0.02"),
               ge=0.0, le=1.0, doc="s, first-order lag of the rotor speed from its command (0: none)"),
    Key.number("ground_friction", 0.6, ge=0.0, le=5.0, doc="Coulomb coefficient of the ground contact"),
    Key.string("pacing.mode", "realtime", choices=PACING_MODES, field="pacing", doc="`realtime` or `lockstep` (below)"),
    Key.number("pacing.speed", 1.0, gt=0.0, le=1000.0, field="speed", doc="realtime: simulated seconds per wall second (also parameter SIM_SPEED)"),
    Key.number("pacing.lockstep_step", 0.004, gt=0.0, le=1.0, field="lockstep_step", doc="lockstep: simulated seconds per datagram"),
    Key.string("pacing.lockstep_link", "companion", field="lockstep_link", doc="lockstep: the link whose datagrams move time"),
    Key.number("status_interval", 5.0, gt=0.0, doc="s (wall) between status lines"),
    Key.custom("streams", _read_streams, None, field="", shown_default="see below", shown_type="section", doc="`NAME: Hz` rates on every link (0 = off)"),
    Key.custom("links", _read_links_key, (), shown_default="PX4 SITL's two", shown_type="section", doc="`NAME: {bind: HOST:PORT (127.0.0.1:0: any free port), send_to: HOST:PORT (where to send before anyone has talked to the link), streams: {...} (per-link rates over `streams`), partner: first (answer the first sender for good, as PX4's mavlink_receiver.cpp does) or last (answer the latest sender: opt-in)}`"),
    Key.custom("params_file", _read_params_file, None, shown_default="none", shown_type="path", doc="a QGC `.params` or MAVProxy parameter file loaded before `params` (relative to the YAML); `--params` overrides"),
    Key.custom("params", _read_params, {}, shown_default="", shown_type="section", doc="`NAME: value` initial parameter values of the profile (table below)"),
    Key.boolean("airframe_params", True, doc="start with the airframe's CA_* / THR_MDL_FAC / MPC_THR_HOVER / MAV_TYPE as fc-setup writes them (false: PX4's defaults, no rotors)"),
    Key.boolean("global_position", True, doc="the autopilot has a global position (GPS): Hold and Return can run (false: an indoor vehicle)"),
    HOME,
    Key.boolean("px4_lockstep_scheduler", False, field="lockstep_scheduler", doc="px4-1.13 built with PX4's lockstep scheduler (SITL): #139 is dropped"),
    Key.custom("ardupilot_scripts", _read_scripts, "fc-setup", shown_type="string", doc="ardupilot: the Lua scripts on the simulated SD card: `fc-setup` (what `hexa-offboard fc-setup --fc ardupilot` generates for this deployment file, or for the airframe alone in a standalone simulator file) or a folder of `*.lua` (relative to the YAML)"),
    Key.custom("tool_tip", _read_tool_tip, (0.0, 0.0, 0.0), shown_default="[0, 0, 0]", shown_type="3 numbers", doc="m, body FRD: the point of the vehicle that touches `surfaces` (a tool's tip)"),
    Key.custom("surfaces", _read_surfaces, (), shown_default="[]", shown_type="list", doc="planes the tool tip can push on: `{name, point: NED m, normal: out of the surface, stiffness: N/m, damping: N s/m, friction: Coulomb mu}` (section \"Contact\" below)"),
    FAULTS,
    Key.custom("events", _read_events, (), shown_default="[]", shown_type="list", doc="scripted events (below)"),
    Key.custom("signing", _read_signing, SigningConfig(), items=SIGNING_KEYS, shown_default="off", shown_type="section", doc="MAVLink 2 signing on every link (section \"Signing\" below)"),
), checks=(_check_pacing, _check_surface_events), extra=(("airframe", Airframe, dataclasses.MISSING), ("source", str, "<code>")))


@SIMULATOR.reads_into
class SimConfig(SIMULATOR.record):
    """The simulator's configuration: one field per declared key (SIMULATOR), plus the airframe
    and the file it came from."""

    def link(self, name: str) -> LinkConfig:
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(name)

    def with_changes(self, **changes) -> "SimConfig":
        return replace(self, **changes)


for _group in (DIRECTION, NOISE, HOME, FAULTS, SIMULATOR):
    _group.record.__module__ = __name__

DOC_TABLE = DocTable(
    SIMULATOR,
    os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "simulator.md"),
    "<!-- BEGIN simulator keys: generated by `python -m sim.doctable --write` -->",
    "<!-- END simulator keys -->",
)


def event_from_section(sec: Section, n_rotors: int) -> Event:
    kind = sec.string("type", choices=EVENT_TYPES)
    at = sec.number("at", ge=0.0)
    if kind in ("impulse", "wrench"):
        force = tuple(sec.vector("force", 3, [0.0, 0.0, 0.0]))
        torque = tuple(sec.vector("torque", 3, [0.0, 0.0, 0.0]))
        frame = sec.string("frame", "world", choices=("world", "body"))
        default_duration = 0.02 if kind == "impulse" else None
        duration = sec.raw("duration", default_duration)
        duration = math.inf if duration is None else sec.number("duration", gt=0.0)
        if kind == "impulse" and duration > 1.0:
            raise sec.error("duration", "an impulse lasts at most 1 s; use type: wrench for a lasting one")
        ev = Event(kind, at, force=force, torque=torque, frame=frame, duration=duration)
    elif kind == "rotor_failure":
        rotor = sec.integer("rotor", ge=1, le=n_rotors)
        ev = Event(kind, at, rotor=rotor)
    elif kind == "surface_add":
        surface = surface_from_section(sec, "added", finish=False)
        ev = Event(kind, at, surface=surface, name=surface.name)
    elif kind == "surface_move":
        name = sec.string("name")
        # the surface keeps its stiffness, damping and friction; point and normal are the new ones
        ev = Event(kind, at, surface=Surface(name, tuple(sec.vector("point", 3)), _unit_normal(sec, "normal"), 0.0, 0.0, 0.0), name=name)
    elif kind == "surface_remove":
        ev = Event(kind, at, name=sec.string("name"))
    else:
        force = tuple(sec.vector("force", 3, [0.0, 0.0, 0.0]))
        velocity = tuple(sec.vector("velocity", 3, [0.0, 0.0, 0.0]))
        drag = sec.number("drag", 0.0, ge=0.0)
        ev = Event(kind, at, force=force, velocity=velocity, drag=drag)
    sec.finish()
    return ev


def parse_event_spec(text: str, n_rotors: int) -> Event:
    """An event from the command line: 'type=impulse at=5 force=0,2,0 duration=0.05'."""
    data: dict = {}
    for token in text.replace(";", " ").split():
        key, sep, value = token.partition("=")
        if not sep or not key:
            raise ConfigError(f"event {text!r}: expected key=value tokens, got {token!r}", source="command line")
        data[key] = _parse_scalar_or_vector(value)
    return event_from_section(Section(data, "command line", "--event"), n_rotors)


def _parse_scalar_or_vector(value: str):
    parts = value.split(",")
    converted = []
    for p in parts:
        try:
            converted.append(int(p) if p.lstrip("-").isdigit() else float(p))
        except ValueError:
            converted.append(p)
    return converted if len(parts) > 1 else converted[0]
