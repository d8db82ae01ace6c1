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
from dataclasses import dataclass, field, replace

from hexa_offboard.airframe import Airframe, airframe_from_section, load_airframe
from hexa_offboard.errors import ConfigError
from hexa_offboard.signing import SigningConfig, signing_from_section
from hexa_offboard.yamlcheck import Section, load_yaml_file
from sim.params import PARAM_DEFS
from sim.physics import PhysicsConfig, motor_time_constant_default, physics_from_section

# Telemetry streams the simulator can send, with their default rates (Hz). PX4's onboard link
# sends about 50 Hz attitude and 30 Hz local position; the others are typical PX4 SITL figures.
STREAM_DEFAULTS_HZ = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "HIGHRES_IMU": 50.0,
    "ACTUATOR_OUTPUT_STATUS": 10.0,
}

PACING_MODES = ("realtime", "lockstep")
EVENT_TYPES = ("impulse", "wrench", "rotor_failure", "wind")


@dataclass(frozen=True)
class LinkConfig:
    name: str
    bind: tuple[str, int]  # local address of the simulator's socket (port 0 = any free port)
    send_to: tuple[str, int] | None  # where to send before anyone has talked to us (None: wait)
    streams_hz: dict  # stream name -> Hz for this link (0 = off)


@dataclass(frozen=True)
class DirectionFaults:
    loss: float = 0.0  # probability a datagram is dropped
    latency: float = 0.0  # s, added to every datagram (simulated time)
    jitter: float = 0.0  # s, extra uniform [0, jitter) delay; never reorders datagrams


@dataclass(frozen=True)
class SensorNoise:
    gyro: float = 0.0  # rad/s, standard deviation of white noise
    accel: float = 0.0  # m/s^2
    attitude: float = 0.0  # rad, small rotation about a random axis
    position: float = 0.0  # m
    velocity: float = 0.0  # m/s


@dataclass(frozen=True)
class FaultConfig:
    seed: int = 1
    rx: DirectionFaults = field(default_factory=DirectionFaults)  # towards the simulator
    tx: DirectionFaults = field(default_factory=DirectionFaults)  # from the simulator
    noise: SensorNoise = field(default_factory=SensorNoise)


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


@dataclass(frozen=True)
class FailsafeConfig:
    """Gains of the autopilot's own position controller (AUTO.LAND and AUTO.LOITER in the air)."""

    kp_rot: tuple = (0.6, 0.6, 0.4)  # diagonal of K_p1 (N m)
    kp_pos: float = 6.0  # k_p2 (N/m)
    kd_rot: tuple = (0.12, 0.12, 0.15)  # rotational damping (N m s/rad)
    kd_pos: tuple = (4.0, 4.0, 5.0)  # translational damping (N s/m)
    rate: float = 250.0  # Hz at which the controller runs


@dataclass(frozen=True)
class SimConfig:
    airframe: Airframe
    source: str = "<code>"
    system_id: int = 1
    component_id: int = 1
    physics_rate: float = 1000.0  # Hz
    motor_time_constant: float = 0.02  # s, first-order lag of the rotor speed (default: the airframe's hardware.motor)
    ground_friction: float = 0.6  # Coulomb friction coefficient of the ground contact
    pacing: str = "realtime"
    speed: float = 1.0  # realtime: simulated seconds per wall second
    lockstep_step: float = 0.004  # lockstep: simulated seconds per datagram from lockstep_link
    lockstep_link: str = "companion"
    status_interval: float = 5.0  # s (wall) between one-line status prints of the CLI
    links: tuple = ()
    params: dict = field(default_factory=dict)  # parameter name -> initial value
    faults: FaultConfig = field(default_factory=FaultConfig)
    events: tuple = ()
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    signing: SigningConfig = field(default_factory=SigningConfig)  # applied on every link
    physics: PhysicsConfig = field(default_factory=PhysicsConfig.ideal)  # sim/physics.py

    def link(self, name: str) -> LinkConfig:
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(name)

    def with_changes(self, **changes) -> "SimConfig":
        return replace(self, **changes)


# ------------------------------------------------------------------------------ loading


def default_links() -> tuple:
    """PX4 SITL's: the onboard link binds 14580 and sends to 14540, the GCS link 18570 -> 14550."""
    return (
        LinkConfig("companion", ("127.0.0.1", 14580), ("127.0.0.1", 14540), dict(STREAM_DEFAULTS_HZ)),
        LinkConfig("gcs", ("127.0.0.1", 18570), ("127.0.0.1", 14550), _gcs_streams()),
    )


def _gcs_streams() -> dict:
    rates = dict(STREAM_DEFAULTS_HZ)
    rates.update(ATTITUDE_QUATERNION=10.0, LOCAL_POSITION_NED=5.0, ODOMETRY=0.0, HIGHRES_IMU=0.0, ACTUATOR_OUTPUT_STATUS=2.0)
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
    return _simulator_from_section(sec, airframe, source, base_dir)


def _read_airframe(sec: Section, base_dir: str) -> Airframe:
    value = sec.raw("airframe")
    if isinstance(value, str):
        path = value if os.path.isabs(value) else os.path.join(base_dir, value)
        return load_airframe(path)
    if isinstance(value, dict):
        return airframe_from_section(Section(value, sec.source, sec.key("airframe")))
    raise sec.error("airframe", "expected a path to an airframe YAML or an airframe mapping")


def _simulator_from_section(sec: Section, airframe: Airframe, source: str, base_dir: str) -> SimConfig:
    sysid = sec.integer("system_id", 1, ge=1, le=255)
    compid = sec.integer("component_id", 1, ge=1, le=255)
    physics_rate = sec.number("physics_rate", 1000.0, ge=1000.0, le=20000.0)
    physics = _read_physics(sec, airframe)
    tau = sec.number("motor_time_constant", motor_time_constant_default(physics), ge=0.0, le=1.0)
    friction = sec.number("ground_friction", 0.6, ge=0.0, le=5.0)
    status_interval = sec.number("status_interval", 5.0, gt=0.0)

    pacing = sec.section("pacing", {})
    mode = pacing.string("mode", "realtime", choices=PACING_MODES)
    speed = pacing.number("speed", 1.0, gt=0.0, le=1000.0)
    step = pacing.number("lockstep_step", 0.004, gt=0.0, le=1.0)
    lockstep_link = pacing.string("lockstep_link", "companion")
    pacing.finish()

    default_rates = _read_rates(sec.section("streams", {}), dict(STREAM_DEFAULTS_HZ))
    links = _read_links(sec, default_rates)
    if mode == "lockstep" and lockstep_link not in {l.name for l in links}:
        raise sec.error("pacing.lockstep_link", f"no link named {lockstep_link!r}")

    params_sec = sec.section("params", {})
    params = {}
    for name in list(params_sec.data):
        if name not in PARAM_DEFS:
            raise params_sec.error(str(name), f"unknown parameter (known: {', '.join(sorted(PARAM_DEFS))})")
        d = PARAM_DEFS[name]
        params[name] = params_sec.number(name, ge=d.minimum, le=d.maximum)
    params_sec.finish()

    faults = _read_faults(sec.section("faults", {}))
    events = tuple(event_from_section(e, airframe.n_rotors) for e in sec.list_of_sections("events", []))
    failsafe = _read_failsafe(sec.section("failsafe", {}))
    signing = signing_from_section(sec.section("signing", {}), base_dir)
    sec.finish()
    return SimConfig(
        airframe=airframe,
        source=source,
        system_id=sysid,
        component_id=compid,
        physics_rate=physics_rate,
        motor_time_constant=tau,
        ground_friction=friction,
        pacing=mode,
        speed=speed,
        lockstep_step=step,
        lockstep_link=lockstep_link,
        status_interval=status_interval,
        links=links,
        params=params,
        faults=faults,
        events=events,
        failsafe=failsafe,
        signing=signing,
        physics=physics,
    )


def _read_physics(sec: Section, airframe: Airframe) -> PhysicsConfig:
    """`physics:` (sim/physics.py): effect switches and parameters, with the airframe's `hardware:`."""
    return physics_from_section(sec.section("physics", {}), airframe)


def _read_rates(sec: Section, rates: dict) -> dict:
    for name in list(sec.data):
        if name not in STREAM_DEFAULTS_HZ:
            raise sec.error(str(name), f"unknown stream (known: {', '.join(STREAM_DEFAULTS_HZ)})")
        rates[name] = sec.number(name, ge=0.0, le=1000.0)
    sec.finish()
    return rates


def _read_links(sec: Section, default_rates: dict) -> tuple:
    if not sec.has("links"):
        links = default_links()
        return tuple(replace(l, streams_hz=_merge_gcs(l.name, default_rates)) for l in links)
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
        rates = _read_rates(ls.section("streams", {}), _merge_gcs(str(name), default_rates))
        ls.finish()
        if bind[1] != 0 and bind in bound:
            raise ls.error("bind", f"{bind[0]}:{bind[1]} is used by another link")
        bound.add(bind)
        links.append(LinkConfig(str(name), bind, send_to, rates))
    return tuple(links)


def _merge_gcs(name: str, default_rates: dict) -> dict:
    # A link named 'gcs' starts from the lighter GCS rates unless the file sets defaults itself.
    if name != "gcs":
        return dict(default_rates)
    rates = _gcs_streams()
    for k, v in default_rates.items():
        if v != STREAM_DEFAULTS_HZ[k]:
            rates[k] = v
    return rates


def parse_address(sec: Section, key: str, text: str, allow_zero: bool = True) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise sec.error(key, f"expected HOST:PORT, got {text!r}")
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise sec.error(key, f"host must be an IPv4 address such as 127.0.0.1, got {host!r}") from None
    if not port.isdigit() or not (0 if allow_zero else 1) <= int(port) <= 65535:
        raise sec.error(key, f"port must be {'0' if allow_zero else '1'}..65535, got {port!r}")
    return host, int(port)


def _read_direction(sec: Section) -> DirectionFaults:
    d = DirectionFaults(
        loss=sec.number("loss", 0.0, ge=0.0, le=1.0),
        latency=sec.number("latency", 0.0, ge=0.0, le=10.0),
        jitter=sec.number("jitter", 0.0, ge=0.0, le=10.0),
    )
    sec.finish()
    return d


def _read_faults(sec: Section) -> FaultConfig:
    seed = sec.integer("seed", 1, ge=0)
    rx = _read_direction(sec.section("rx", {}))
    tx = _read_direction(sec.section("tx", {}))
    ns = sec.section("noise", {})
    noise = SensorNoise(**{k: ns.number(k, 0.0, ge=0.0, le=100.0) for k in SensorNoise.__dataclass_fields__})
    ns.finish()
    sec.finish()
    return FaultConfig(seed, rx, tx, noise)


def _read_failsafe(sec: Section) -> FailsafeConfig:
    d = FailsafeConfig()
    f = FailsafeConfig(
        kp_rot=tuple(sec.vector("kp_rot", 3, list(d.kp_rot), ge=0.0)),
        kp_pos=sec.number("kp_pos", d.kp_pos, ge=0.0),
        kd_rot=tuple(sec.vector("kd_rot", 3, list(d.kd_rot), ge=0.0)),
        kd_pos=tuple(sec.vector("kd_pos", 3, list(d.kd_pos), ge=0.0)),
        rate=sec.number("rate", d.rate, ge=10.0, le=1000.0),
    )
    sec.finish()
    return f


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
