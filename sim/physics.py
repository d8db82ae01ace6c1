"""The simulator's physics beyond the rigid body: each effect a pure function with its formula.

Two places configure it:

* the airframe YAML's `hardware:` section says what the vehicle is made of (propeller, motor,
  battery, body): measured or published figures, with their source in comments;
* the simulator's `physics:` section switches each effect on or off and holds what belongs to
  the simulation rather than to the vehicle (air density, initial charge, crash limits).

A switch left out is on when the airframe gives the data the effect needs (ground effect: off
unless asked for); a switch set to true without that data is a ConfigError naming the missing
key. docs/simulator.md ("Physics") has the table of effects, formulas, values and sources.

Sign conventions: body FRD. Rotor i has unit axis u_i (thrust direction for positive thrust),
hub position r_i and drag-to-thrust ratio km_i = gamma sigma_i (airframe.py). Its signed speed
Omega_i > 0 gives positive thrust; the rotor's angular velocity is Omega_i s_i with
s_i = -sigma_i u_i, because the drag torque on the body, km_i T_i u_i, is the reaction to the
motor turning the rotor: it points against the rotor's spin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hexa_offboard.schema import Computed, Group, Key
from hexa_offboard.yamlcheck import Section

RHO_SEA_LEVEL = 1.225  # kg/m^3, ISA at sea level, 15 C

# Resting (open-circuit) voltage of one LiPo cell against state of charge: the typical curve
# (4.20 V full, flat near 3.8 V, falling fast below 10 %); override with battery.cell_voltage.
LIPO_CELL_OCV = ((0.0, 3.30), (0.05, 3.61), (0.10, 3.69), (0.20, 3.73), (0.30, 3.77), (0.40, 3.80),
                 (0.50, 3.84), (0.60, 3.87), (0.70, 3.95), (0.80, 4.02), (0.90, 4.11), (1.00, 4.20))

EFFECTS = ("rotor_drag", "body_drag", "inflow", "rotor_inertia", "battery", "ground_effect", "crash", "yaw_friction")


# ------------------------------------------------------------------------------ hardware


@dataclass(frozen=True)
class Propeller:
    name: str = ""
    diameter: float = 0.0  # m
    pitch: float = 0.0  # m, geometric pitch: the advance per revolution at zero angle of attack
    thrust_coefficient: float = 0.0  # k_T, N/(rad/s)^2: static thrust = k_T Omega^2
    inertia: float = 0.0  # J_r, kg m^2, propeller + motor bell about the rotor axis
    h_force: float = 0.0  # k_h, s/m: rotor drag force = -k_h |T| v_inplane


@dataclass(frozen=True)
class Motor:
    name: str = ""
    kv: float = 0.0  # rpm/V (documentation: the time constant was derived from it)
    time_constant: float | None = None  # s, first-order lag of the rotor speed
    power_coefficient: float = 0.0  # c_P, W/(rad/s)^3: electrical power = c_P |Omega|^3
    # The supply the thrust table was measured on, as V_oc - R I (a fit of the table's volts
    # against amps): the table's thrust at command u holds when the ESC sees that voltage.
    table_source_voltage: float = 0.0  # V
    table_source_resistance: float = 0.0  # ohm


@dataclass(frozen=True)
class BatteryData:
    name: str = ""
    cells: int = 4
    capacity_mah: float = 3000.0
    internal_resistance: float = 0.025  # ohm, the whole pack with its wiring
    avionics_power: float = 5.0  # W drawn besides the motors
    cell_voltage: tuple = LIPO_CELL_OCV  # (state of charge, V) pairs, increasing


@dataclass(frozen=True)
class Body:
    drag_area: tuple | None = None  # (Cd A_x, Cd A_y, Cd A_z), m^2, body FRD axes
    rotor_height: float | None = None  # m, rotor hubs above the ground when standing level
    gear_radius: float | None = None  # m, effective radius of the feet for the yaw friction


@dataclass(frozen=True)
class Hardware:
    propeller: Propeller | None = None
    motor: Motor | None = None
    battery: BatteryData | None = None
    body: Body = field(default_factory=Body)


def hardware_from_section(sec: Section) -> Hardware:
    """The airframe's `hardware:` section (every sub-section optional, keys checked)."""
    prop = motor = battery = None
    if sec.has("propeller"):
        p = sec.section("propeller")
        prop = Propeller(
            name=p.string("name", ""),
            diameter=p.number("diameter", gt=0.0, le=3.0),
            pitch=p.number("pitch", gt=0.0, le=3.0),
            thrust_coefficient=p.number("thrust_coefficient", gt=0.0),
            inertia=p.number("inertia", 0.0, ge=0.0, le=1.0),
            h_force=p.number("h_force", 0.0, ge=0.0, le=1.0),
        )
        p.finish()
    if sec.has("motor"):
        m = sec.section("motor")
        tc = m.raw("time_constant", None)
        motor = Motor(
            name=m.string("name", ""),
            kv=m.number("kv", 0.0, ge=0.0),
            time_constant=None if tc is None else m.number("time_constant", ge=0.0, le=1.0),
            power_coefficient=m.number("power_coefficient", 0.0, ge=0.0),
            table_source_voltage=m.number("table_source_voltage", 0.0, ge=0.0),
            table_source_resistance=m.number("table_source_resistance", 0.0, ge=0.0, le=10.0),
        )
        m.finish()
    if sec.has("battery"):
        b = sec.section("battery")
        table = _read_ocv(b) if b.has("cell_voltage") else LIPO_CELL_OCV
        battery = BatteryData(
            name=b.string("name", ""),
            cells=b.integer("cells", ge=1, le=24),
            capacity_mah=b.number("capacity_mah", gt=0.0),
            internal_resistance=b.number("internal_resistance", gt=0.0, le=10.0),
            avionics_power=b.number("avionics_power", 0.0, ge=0.0),
            cell_voltage=table,
        )
        b.finish()
    body = Body()
    if sec.has("body"):
        s = sec.section("body")
        da = s.raw("drag_area", None)
        rh = s.raw("rotor_height", None)
        gr = s.raw("gear_radius", None)
        body = Body(
            drag_area=None if da is None else tuple(s.vector("drag_area", 3, ge=0.0)),
            rotor_height=None if rh is None else s.number("rotor_height", ge=0.0),
            gear_radius=None if gr is None else s.number("gear_radius", gt=0.0),
        )
        s.finish()
    sec.finish()
    return Hardware(prop, motor, battery, body)


def _read_ocv(sec: Section) -> tuple:
    raw = sec.raw("cell_voltage")
    if not isinstance(raw, list) or len(raw) < 2:
        raise sec.error("cell_voltage", "expected a list of at least two [state_of_charge, volts] pairs")
    rows = []
    for i, pair in enumerate(raw):
        if not isinstance(pair, (list, tuple)) or len(pair) != 2 or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in pair
        ):
            raise sec.error(f"cell_voltage[{i}]", f"expected [state_of_charge, volts], got {pair!r}")
        rows.append((float(pair[0]), float(pair[1])))
    socs = [r[0] for r in rows]
    if socs[0] != 0.0 or socs[-1] != 1.0 or any(b <= a for a, b in zip(socs, socs[1:])):
        raise sec.error("cell_voltage", "states of charge must increase strictly from 0 to 1")
    return tuple(rows)


# ------------------------------------------------------------------------------ switches


# The simulator's `physics:` keys, declared once (hexa_offboard.schema): the reader, the checks,
# the PhysicsConfig record and the rows of docs/simulator.md's key table come from it.

CRASH_LIMITS = Group("CrashLimits", "crash_limits", (
    Key.number("vertical_speed", 3.0, gt=0.0, doc="m/s down at touch-down beyond which it is a crash (a free drop from 0.46 m)"),
    Key.number("horizontal_speed", 1.5, gt=0.0, doc="m/s across at touch-down beyond which it is a crash (a skid catches, the vehicle tips over)"),
    Key.number("tilt_deg", 30.0, gt=0.0, le=180.0, doc="deg from level at touch-down beyond which it is a crash (ArduCopter's crash check uses 30 too)"),
), doc="a touch-down past any of these is a crash (`crash: true`)")
CrashLimits = CRASH_LIMITS.record


def _needs(effect: str) -> dict:
    """effect -> {airframe key: predicate(hardware)} of the data it needs."""
    return {
        "rotor_drag": {"hardware.propeller.h_force": lambda h: h.propeller is not None and h.propeller.h_force > 0.0},
        "body_drag": {"hardware.body.drag_area": lambda h: h.body.drag_area is not None},
        "inflow": {"hardware.propeller": lambda h: h.propeller is not None},
        "rotor_inertia": {"hardware.propeller.inertia": lambda h: h.propeller is not None and h.propeller.inertia > 0.0},
        "battery": {
            "hardware.battery": lambda h: h.battery is not None,
            "hardware.propeller": lambda h: h.propeller is not None,
            "hardware.motor.power_coefficient": lambda h: h.motor is not None and h.motor.power_coefficient > 0.0,
            "hardware.motor.table_source_voltage": lambda h: h.motor is not None and h.motor.table_source_voltage > 0.0,
        },
        "ground_effect": {
            "hardware.propeller": lambda h: h.propeller is not None,
            "hardware.body.rotor_height": lambda h: h.body.rotor_height is not None,
        },
        "crash": {},
        "yaw_friction": {"hardware.body.gear_radius": lambda h: h.body.gear_radius is not None},
    }[effect]


def _missing(effect: str, hw: Hardware) -> str | None:
    """The first airframe key `effect` needs that `hw` lacks (None: it has them all)."""
    return next((k for k, ok in _needs(effect).items() if not ok(hw)), None)


def _switch(effect: str, doc: str) -> Key:
    """An effect's switch: by default on where the airframe has the data (ground effect: off)."""
    if effect == "ground_effect" or not _needs(effect):
        return Key.boolean(effect, effect != "ground_effect", doc=doc)
    return Key.boolean(effect, Computed(lambda v: _missing(effect, v["hardware"]) is None, "on with the data"), doc=doc)


def _check_physics(v, where, ctx) -> None:
    hw, airframe = ctx["hardware"], ctx["airframe"]
    for effect in EFFECTS:
        missing = _missing(effect, hw) if v[effect] else None
        if missing:
            raise where(effect, f"needs {missing} in the airframe file {airframe.source}")
    if v["rotor_inertia"] and any(r.km == 0.0 for r in airframe.rotors):
        raise where("rotor_inertia", "needs the rotors' spin directions: the airframe's drag ratios (km / gamma) are zero")
    if v["inflow"]:
        try:
            Inflow(hw.propeller, v["air_density"])
        except ValueError as exc:
            raise where("inflow", f"{exc} (airframe {airframe.source}, hardware.propeller)") from None


PHYSICS = Group("PhysicsConfig", "physics", (
    _switch("rotor_drag", "rotor H-force -k_h \\|T\\| v_inplane at each hub (needs hardware.propeller.h_force)"),
    _switch("body_drag", "quadratic body drag per body axis (needs hardware.body.drag_area)"),
    _switch("inflow", "thrust loss with axial inflow, zero at the pitch speed (needs hardware.propeller)"),
    _switch("rotor_inertia", "spin-up reaction torque and gyroscopic terms (needs hardware.propeller.inertia)"),
    _switch("battery", "pack voltage sag, thrust scaling, charge; BATTERY_STATUS from it (needs hardware.battery, .motor)"),
    _switch("ground_effect", "Cheeseman-Bennett thrust gain near the ground (needs hardware.body.rotor_height)"),
    _switch("crash", "a touch-down past crash_limits stops the vehicle for good"),
    _switch("yaw_friction", "Coulomb yaw friction of the feet on the ground (needs hardware.body.gear_radius)"),
    Key.number("air_density", RHO_SEA_LEVEL, gt=0.0, le=2.0, doc="kg/m^3 (ISA sea level)"),
    Key.number("initial_charge", 1.0, ge=0.0, le=1.0, doc="the pack's state of charge at start"),
    CRASH_LIMITS,
), checks=(_check_physics,), extra=(("hardware", Hardware, Hardware()),),
    doc="effect switches (\"Physics\" below); the vehicle's data is the airframe's `hardware:`")


@PHYSICS.reads_into
class PhysicsConfig(PHYSICS.record):
    """Which effects run, with the airframe's hardware (`hardware`, not a key: the airframe's)."""

    @classmethod
    def ideal(cls, hardware: Hardware | None = None) -> "PhysicsConfig":
        """Every effect off: the rigid body, the motor map and the first-order rotor lag only."""
        return cls(hardware=hardware or Hardware(), **{e: False for e in EFFECTS})

    def enabled(self) -> tuple:
        return tuple(e for e in EFFECTS if getattr(self, e))

    def describe(self) -> str:
        on = self.enabled()
        return "physics " + (" ".join(on) if on else "ideal")


for _group in (CRASH_LIMITS, PHYSICS):
    _group.record.__module__ = __name__


def airframe_hardware(airframe) -> Hardware:
    """The airframe's `hardware:` section, read and checked (empty when it has none)."""
    raw = getattr(airframe, "hardware_config", None)
    return Hardware() if raw is None else hardware_from_section(Section(raw, airframe.source, "hardware"))


def physics_from_section(sec: Section, airframe) -> PhysicsConfig:
    """`simulator.physics` against the airframe's `hardware:` (see the module docstring)."""
    hw = airframe_hardware(airframe)
    return PHYSICS.read(sec, {"airframe": airframe, "hardware": hw}, hardware=hw)


def motor_time_constant_default(physics: PhysicsConfig, fallback: float = 0.02) -> float:
    m = physics.hardware.motor
    return fallback if m is None or m.time_constant is None else m.time_constant


# ------------------------------------------------------------------------------ effects


def lag_coefficients(h: float, tau: float) -> tuple[float, float, float]:
    """(a, m1, m2) for the first-order lag over a step h: a = e^(-h/tau), m1 = mean of
    e^(-s/tau) over [0, h] = tau (1 - a) / h, m2 = mean of e^(-2s/tau) = tau (1 - a^2) / (2h).
    tau = 0 (no lag): (0, 0, 0)."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    a = math.exp(-h / tau)
    return a, tau * (1.0 - a) / h, tau * (1.0 - a * a) / (2.0 * h)


def lag_step(w0: float, target: float, h: float, tau: float, k_pos: float, k_neg: float):
    """Exact first-order lag of a rotor speed held at `target` over [0, h]:

        Omega(s) = c + d e^(-s/tau),  c = target, d = Omega(0) - c

    Returns (Omega(h), mean Omega, mean thrust), the thrust being k Omega |Omega| with
    k = k_pos for Omega >= 0 and k_neg below. The means are the exact integrals over the step
    divided by h (the thrust's through the zero crossing when the rotor reverses), so a wrench
    held over the step carries the impulse the rotor really gave: no half-step lead."""
    a, m1, m2 = lag_coefficients(h, tau)
    c, d = target, w0 - target
    w1 = c + d * a
    wm = c + d * m1
    if w0 * w1 >= 0.0 or tau <= 0.0:
        sq = c * c + 2.0 * c * d * m1 + d * d * m2  # mean of Omega^2
        s = w0 + w1 if tau > 0.0 else c
        thrust = k_pos * sq if s > 0.0 else (-k_neg * sq if s < 0.0 else 0.0)
        return w1, wm, thrust
    # The rotor reverses inside the step: integrate each sign separately.
    s_star = tau * math.log(-d / c)

    def F(s):  # integral of Omega^2 from 0 to s
        e = math.exp(-s / tau)
        return c * c * s + 2.0 * c * d * tau * (1.0 - e) + 0.5 * d * d * tau * (1.0 - e * e)

    first, total = F(s_star), F(h)
    k0, k1 = (k_pos, -k_neg) if w0 > 0.0 else (-k_neg, k_pos)
    return w1, wm, (k0 * first + k1 * (total - first)) / h


class Inflow:
    """Thrust with axial inflow, blade element + momentum theory with uniform inflow (Leishman,
    Principles of Helicopter Aerodynamics, 2nd ed., ch. 2-3), at a fixed rotor speed:

        blade element   C_T = K (lambda_p - lambda_c - lambda_i)
        momentum        C_T = 2 lambda_i (lambda_c + lambda_i)

    with inflow ratios lambda = V / (Omega R): lambda_c of the rotor's own speed along its
    thrust (climbing: air through the disc from the front), lambda_i induced, and
    lambda_p = p / (2 pi R) the pitch speed's, at which the blade meets the air at zero angle of
    attack. Eliminating lambda_i:

        lambda_i = (-(2 lambda_c + K) + sqrt((2 lambda_c + K)^2 + 8 K (lambda_p - lambda_c))) / 4

    T / T_static = C_T / C_T0: 1 at rest, 0 at the pitch speed. C_T0 = k_T / (rho A R^2) is the
    measured static coefficient (independent of Omega), lambda_i0 = sqrt(C_T0 / 2), and
    K = C_T0 / (lambda_p - lambda_i0) makes the static point exact (K ~ sigma a / 4). Descending
    onto its own wake the same formula holds down to lambda_c = -lambda_i0 (a descent at the
    hover induced velocity, 7.5 m/s here) and is held there: the vortex-ring state beyond is
    not modelled."""

    def __init__(self, prop: Propeller, rho: float):
        self.radius = 0.5 * prop.diameter
        area = math.pi * self.radius**2
        self.ct0 = prop.thrust_coefficient / (rho * area * self.radius**2)
        self.li0 = math.sqrt(0.5 * self.ct0)
        self.lp = prop.pitch / (2.0 * math.pi * self.radius)
        if not self.lp > self.li0:
            raise ValueError(
                f"propeller pitch speed ratio {self.lp:.3f} is not above its hover induced inflow "
                f"{self.li0:.3f}: thrust_coefficient, diameter and pitch do not describe a propeller")
        self.k = self.ct0 / (self.lp - self.li0)

    def factor(self, v_axial: float, omega: float) -> float:
        tip = abs(omega) * self.radius
        if tip <= 0.0:
            return 1.0
        lc = v_axial / tip
        if lc >= self.lp:
            return 0.0
        if lc < -self.li0:
            lc = -self.li0
        k = self.k
        b = 2.0 * lc + k
        li = 0.25 * (math.sqrt(b * b + 8.0 * k * (self.lp - lc)) - b)
        return k * (self.lp - lc - li) / self.ct0


def ground_effect_factor(height: float, radius: float) -> float:
    """Cheeseman & Bennett (1955): T_IGE / T_OGE = 1 / (1 - (R / 4z)^2), z the distance from
    the rotor to the ground along its wake; z below R/2 is taken as R/2 (the formula's validity)."""
    if height <= 0.0:
        z = 0.5 * radius
    else:
        z = max(height, 0.5 * radius)
    q = radius / (4.0 * z)
    return 1.0 / (1.0 - q * q)


def body_drag_force(v, drag_area, rho: float) -> tuple:
    """F = -1/2 rho |v| (Cd A) o v in body axes (v: air-relative body velocity)."""
    vx, vy, vz = v
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    q = -0.5 * rho * speed
    return (q * drag_area[0] * vx, q * drag_area[1] * vy, q * drag_area[2] * vz)


def cell_ocv(table, soc: float) -> float:
    """Open-circuit cell voltage at a state of charge (linear between the table's points)."""
    if soc <= table[0][0]:
        return table[0][1]
    for (s0, v0), (s1, v1) in zip(table, table[1:]):
        if soc <= s1:
            return v0 + (v1 - v0) * (soc - s0) / (s1 - s0)
    return table[-1][1]


class Battery:
    """A pack as an open-circuit voltage behind a resistance (Chen & Rincon-Mora 2006, without
    the RC transients): V = V_oc(SoC) - I R, with the load a power P, so
    V = (V_oc + sqrt(V_oc^2 - 4 R P)) / 2 and I = P / V; dSoC/dt = -I / capacity.
    Past the pack's power limit V_oc^2 / 4R the voltage is V_oc / 2 (the ESCs brown out)."""

    def __init__(self, data: BatteryData, charge: float = 1.0):
        self.data = data
        self.charge = float(charge)  # state of charge 0..1
        self.consumed_mah = 0.0
        self.energy_j = 0.0
        self.current = 0.0
        self.voltage = self.open_circuit_voltage()

    def open_circuit_voltage(self) -> float:
        return self.data.cells * cell_ocv(self.data.cell_voltage, self.charge)

    def step(self, power: float, dt: float) -> None:
        voc = self.open_circuit_voltage()
        r = self.data.internal_resistance
        disc = voc * voc - 4.0 * r * power
        v = 0.5 * (voc + math.sqrt(disc)) if disc > 0.0 else 0.5 * voc
        i = (voc - v) / r
        self.voltage, self.current = v, i
        self.consumed_mah += i * dt / 3.6
        self.energy_j += v * i * dt
        self.charge = max(0.0, self.charge - i * dt / (3.6 * self.data.capacity_mah))

    @property
    def remaining(self) -> float:
        """State of charge in percent (what BATTERY_STATUS.battery_remaining carries)."""
        return 100.0 * self.charge
