"""The campaign file, its distributions, the per-sample seeds, and pass/fail judgement (pure).

A campaign YAML (config/campaigns/*.yaml, every key in docs/campaign.md):

    name: tilted-hex-robustness
    deployment: tilted_hex_short.yaml        # the base deployment (and its `simulator:` section)
    seed: 2027                               # the campaign seed (--seed overrides it)
    gain_sets: {nominal: {kp1: ..., kp2: ..., kd: ...}, stiff: {...}}   # optional
    parameters:                              # name: distribution (PARAMETERS lists the names)
      airframe.mass_scale: {normal: {mean: 1.0, std: 0.07, low: 0.8, high: 1.2}}
      link.latency_s: {uniform: [0.0, 0.010]}
      gains: {choice: [nominal, stiff]}
      deployment.mission.trajectory.duration_s: {choice: [3.0, 4.0]}
    criteria:                                # metric: {max: x} | {min: x} | [allowed values] | value
      final_mode: [DONE]
      max_position_error_m: {max: 0.25}

Reproducibility: sample i's seed is derived from (campaign seed, i) alone
(numpy SeedSequence with spawn key (i,)), so it does not depend on N, on the order the samples
run in, or on the worker that runs it; each parameter is drawn from its own stream keyed by its
name (adding a parameter to the file does not change the others' draws), and the simulator's
fault/noise seed is one more stream of the same sample seed. build_sample() returns the exact
deployment (for the service) and simulator configuration (the sampled truth) that are flown and
recorded.

The service always flies the nominal airframe of the deployment (what the engineers believe);
the airframe.* parameters perturb only the simulator's truth (mass, inertia, centre of mass,
thrust constants, motor lag), as a real vehicle differs from its model.
"""

from __future__ import annotations

import copy
import math
import os
import re
import zlib
from dataclasses import dataclass, field

import numpy as np

from hexa_offboard.errors import ConfigError
from hexa_offboard.yamlcheck import Section, load_yaml_file

RUNNERS = ("core", "udp")
SERVICE_CONNECTION = "udpin:127.0.0.1:0"  # the core runner moves bytes itself; udp replaces it


# ----------------------------------------------------------------------------- distributions


@dataclass(frozen=True)
class Distribution:
    """One parameter's distribution. `draw(rng, size)` takes exactly one uniform per value for
    the continuous kinds (inverse CDF), so a sample's draws are stable under refactoring."""

    kind: str  # constant | uniform | loguniform | normal | choice
    args: tuple = ()  # constant (value,); uniform/loguniform (low, high); normal (mean, std, low, high)
    values: tuple = ()  # choice
    weights: tuple = ()  # choice (normalised), empty: equal

    @property
    def numeric(self) -> bool:
        vals = self.values if self.kind == "choice" else self.args[:1] if self.kind == "constant" else (0.0,)
        return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)

    def support(self):
        """(low, high) of the values it can give (None for non-numeric choices)."""
        if self.kind == "constant":
            v = self.args[0]
            return (v, v) if self.numeric else None
        if self.kind in ("uniform", "loguniform"):
            return self.args
        if self.kind == "normal":
            return self.args[2], self.args[3]
        return (min(self.values), max(self.values)) if self.numeric else None

    def draw(self, rng: np.random.Generator, size: int | None = None):
        n = 1 if size is None else size
        if self.kind == "constant":
            out = [self.args[0]] * n
        elif self.kind == "choice":
            p = np.asarray(self.weights) if self.weights else None
            idx = rng.choice(len(self.values), size=n, p=p)
            out = [self.values[int(i)] for i in idx]
        else:
            u = rng.random(n)
            if self.kind == "uniform":
                lo, hi = self.args
                x = lo + (hi - lo) * u
            elif self.kind == "loguniform":
                lo, hi = self.args
                x = np.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * u)
            else:
                from scipy.special import ndtr, ndtri

                mean, std, lo, hi = self.args
                a = ndtr((lo - mean) / std) if math.isfinite(lo) else 0.0
                b = ndtr((hi - mean) / std) if math.isfinite(hi) else 1.0
                x = mean + std * ndtri(a + (b - a) * u)
                x = np.clip(x, lo, hi)  # ndtri rounding at a truncation bound
            out = [float(v) for v in x]
        return out[0] if size is None else out

    def describe(self) -> str:
        if self.kind == "constant":
            return repr(self.args[0])
        if self.kind == "choice":
            w = f" weights {list(self.weights)}" if self.weights else ""
            return f"choice {list(self.values)}{w}"
        if self.kind == "normal":
            mean, std, lo, hi = self.args
            cut = f" truncated to [{lo:g}, {hi:g}]" if math.isfinite(lo) or math.isfinite(hi) else ""
            return f"normal(mean {mean:g}, std {std:g}){cut}"
        return f"{self.kind} [{self.args[0]:g}, {self.args[1]:g}]"


def parse_distribution(value, source: str, key: str) -> Distribution:
    """`{uniform: [lo, hi]}`, `{loguniform: [lo, hi]}`, `{normal: [mean, std]}` or
    `{normal: {mean, std, low, high}}`, `{choice: [..]}` or `{choice: {values, weights}}`, or a
    plain value (a constant)."""
    if not isinstance(value, dict):
        if isinstance(value, (list, tuple)):
            raise ConfigError("a list is ambiguous here: write {choice: [...]} for a choice", source=source, key=key)
        return Distribution("constant", (value,))
    if len(value) != 1:
        raise ConfigError(f"expected one distribution (uniform, loguniform, normal, choice), got keys {sorted(map(str, value))}", source=source, key=key)
    kind, body = next(iter(value.items()))
    sub = f"{key}.{kind}"
    if kind in ("uniform", "loguniform"):
        lo, hi = _pair(body, source, sub)
        if not hi > lo:
            raise ConfigError(f"high must be > low, got [{lo:g}, {hi:g}]", source=source, key=sub)
        if kind == "loguniform" and not lo > 0.0:
            raise ConfigError(f"loguniform needs low > 0, got {lo:g}", source=source, key=sub)
        return Distribution(kind, (lo, hi))
    if kind == "normal":
        if isinstance(body, (list, tuple)):
            mean, std = _pair(body, source, sub)
            lo, hi = -math.inf, math.inf
        else:
            s = Section(body, source, sub)
            mean, std = s.number("mean"), s.number("std", gt=0.0)
            lo, hi = s.number("low", -math.inf), s.number("high", math.inf)
            s.finish()
        if not std > 0.0:
            raise ConfigError(f"std must be > 0, got {std:g}", source=source, key=sub)
        if not hi > lo:
            raise ConfigError(f"high must be > low, got [{lo:g}, {hi:g}]", source=source, key=sub)
        return Distribution("normal", (mean, std, lo, hi))
    if kind == "choice":
        weights = ()
        if isinstance(body, dict):
            s = Section(body, source, sub)
            values = s.raw("values")
            if s.has("weights"):
                weights = tuple(s.vector("weights", len(values) if isinstance(values, list) else None, ge=0.0))
            s.finish()
        else:
            values = body
        if not isinstance(values, list) or not values:
            raise ConfigError("expected a non-empty list of values", source=source, key=sub)
        if any(isinstance(v, (dict, list)) for v in values):
            raise ConfigError("choice values must be numbers or strings", source=source, key=sub)
        if weights:
            total = sum(weights)
            if not total > 0.0:
                raise ConfigError("weights must not all be zero", source=source, key=sub)
            weights = tuple(w / total for w in weights)
        return Distribution("choice", values=tuple(values), weights=weights)
    raise ConfigError(f"unknown distribution {kind!r} (known: uniform, loguniform, normal, choice)", source=source, key=key)


def _pair(body, source, key) -> tuple[float, float]:
    if not isinstance(body, (list, tuple)) or len(body) != 2 or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in body):
        raise ConfigError(f"expected [low, high] (two numbers), got {body!r}", source=source, key=key)
    a, b = float(body[0]), float(body[1])
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ConfigError("must be finite", source=source, key=key)
    return a, b


# ------------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class ParamDef:
    """One named parameter: its unit, the values it may take, what it does (docs/campaign.md)."""

    unit: str
    doc: str
    low: float = -math.inf  # inclusive bounds on the sampled value (numeric parameters)
    high: float = math.inf
    per_rotor: bool = False  # one independent draw per rotor (columns name[1] .. name[n])
    integer: bool = False
    positive: bool = False  # strictly > low


PARAMETERS: dict[str, ParamDef] = {
    "airframe.mass_scale": ParamDef("-", "true mass = nominal mass x this (the service keeps the nominal)", 0.0, 10.0, positive=True),
    "airframe.inertia_scale": ParamDef("-", "true inertia = nominal inertia x this (every axis)", 0.0, 10.0, positive=True),
    "airframe.com_offset_x_m": ParamDef("m", "true centre of mass ahead of the modelled one (body FRD x): every rotor sits this much further back", -0.2, 0.2),
    "airframe.com_offset_y_m": ParamDef("m", "true centre of mass right of the modelled one (body FRD y)", -0.2, 0.2),
    "airframe.com_offset_z_m": ParamDef("m", "true centre of mass below the modelled one (body FRD z)", -0.2, 0.2),
    "airframe.thrust_scale": ParamDef("-", "every rotor's true thrust constant (thrust at a command, and so its limits) x this", 0.0, 5.0, positive=True),
    "airframe.rotor_thrust_scale": ParamDef("-", "each rotor's own thrust-constant factor, drawn independently per rotor (x thrust_scale)", 0.0, 5.0, per_rotor=True, positive=True),
    "airframe.motor_time_constant_s": ParamDef("s", "the motors' first-order lag (simulator motor_time_constant)", 0.0, 1.0),
    "link.latency_s": ParamDef("s", "latency added to every datagram, each direction (simulated time)", 0.0, 10.0),
    "link.jitter_s": ParamDef("s", "extra uniform [0, jitter) delay per datagram, each direction (never reorders)", 0.0, 10.0),
    "link.loss": ParamDef("-", "probability that a datagram is dropped, each direction", 0.0, 1.0),
    "noise.gyro_rad_s": ParamDef("rad/s", "white noise (std) on the reported body rates", 0.0, 100.0),
    "noise.accel_m_s2": ParamDef("m/s^2", "white noise (std) on the reported acceleration (HIGHRES_IMU)", 0.0, 100.0),
    "noise.attitude_rad": ParamDef("rad", "reported attitude rotated by a random small angle (std per axis)", 0.0, 100.0),
    "noise.position_m": ParamDef("m", "white noise (std) on the reported position", 0.0, 100.0),
    "noise.velocity_m_s": ParamDef("m/s", "white noise (std) on the reported velocity", 0.0, 100.0),
    "wind.speed_m_s": ParamDef("m/s", "steady wind from wind.at_s on: world force drag x (wind velocity - vehicle velocity)", 0.0, 100.0),
    "wind.direction_deg": ParamDef("deg", "heading the wind blows towards (0 north, 90 east)", -360.0, 360.0),
    "wind.drag_N_s_m": ParamDef("N s/m", "linear drag coefficient of the wind model (default 0.4)", 0.0, 100.0),
    "wind.at_s": ParamDef("s", "simulated time the wind starts (default 0)", 0.0, math.inf),
    "gust.force_N": ParamDef("N", "a horizontal world-frame force pulse (0: none)", 0.0, 1000.0),
    "gust.direction_deg": ParamDef("deg", "heading the gust pushes towards", -360.0, 360.0),
    "gust.at_s": ParamDef("s", "simulated time of the gust (default 6.0, inside the bundled mission's hover)", 0.0, math.inf),
    "gust.duration_s": ParamDef("s", "how long the gust lasts (default 0.1; at most 1)", 0.0, 1.0, positive=True),
    "rotor_failure.rotor": ParamDef("-", "rotor (1-based) that stops producing thrust at rotor_failure.at_s; 0: none", 0, 64, integer=True),
    "rotor_failure.at_s": ParamDef("s", "simulated time of the rotor failure (default 6.0)", 0.0, math.inf),
    "gains": ParamDef("-", "name of a gain set in gain_sets: the deployment's control.gains for this run", per_rotor=False),
}
PREFIX_PARAMS = {
    "deployment.": "any key of the service's deployment, dotted, [i] for a list element (e.g. deployment.control.gains.kd[3])",
    "simulator.": "any key of the simulator section, dotted (e.g. simulator.params.COM_OF_LOSS_T)",
}
WIND_DRAG_DEFAULT = 0.4
EVENT_TIME_DEFAULT = 6.0
GUST_DURATION_DEFAULT = 0.1
_PATH_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(\[(\d+)\])?$")


def _split_path(name: str, source: str) -> list:
    parts = []
    for token in name.split(".")[1:]:
        m = _PATH_RE.match(token)
        if not m:
            raise ConfigError(f"bad path element {token!r} (expected name or name[i])", source=source, key=f"parameters.{name}")
        parts.append(m.group(1))
        if m.group(3) is not None:
            parts.append(int(m.group(3)))
    if not parts:
        raise ConfigError("the path names no key", source=source, key=f"parameters.{name}")
    return parts


def _set_path(root: dict, path: list, value, where: str) -> None:
    node = root
    for i, k in enumerate(path[:-1]):
        nxt = path[i + 1]
        if isinstance(k, int):
            if not isinstance(node, list) or k >= len(node):
                raise ConfigError(f"no list element [{k}] to set", source="campaign", key=where)
            node = node[k]
            continue
        if k not in node or node[k] is None:
            node[k] = [] if isinstance(nxt, int) else {}
        node = node[k]
    last = path[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise ConfigError(f"no list element [{last}] to set", source="campaign", key=where)
    elif not isinstance(node, dict):
        raise ConfigError("the path goes through a value that is not a mapping", source="campaign", key=where)
    node[last] = value


# --------------------------------------------------------------------------------- metrics


@dataclass(frozen=True)
class MetricDef:
    unit: str
    doc: str
    numeric: bool = True


METRICS: dict[str, MetricDef] = {
    "exit_code": MetricDef("-", "the service's exit code (0: mission flown and landed)"),
    "final_mode": MetricDef("-", "the service's final mode (DONE, STALE_TELEMETRY, FC_LOST, ...)", numeric=False),
    "reason": MetricDef("-", "the service's reason for its final mode", numeric=False),
    "position_rms_m": MetricDef("m", "position tracking error RMS from the end of the take-off to the start of the descent"),
    "max_position_error_m": MetricDef("m", "largest position tracking error over the same span"),
    "attitude_rms_deg": MetricDef("deg", "attitude tracking error RMS over the same span"),
    "max_attitude_error_deg": MetricDef("deg", "largest attitude tracking error over the same span"),
    "saturated_fraction": MetricDef("-", "fraction of commanded ticks with a rotor at a thrust limit"),
    "tracked_ticks": MetricDef("-", "control ticks in the tracking span"),
    "flight_time_s": MetricDef("s", "simulated time from the first datagram to the service's end"),
    "touchdown_speed_m_s": MetricDef("m/s", "truth: fastest vertical speed at a touch-down after lifting off, the coast after the service included (0: it never came down)"),
    "touchdowns": MetricDef("-", "truth: touch-downs after lifting off (1 for a clean landing; more: it bounced)"),
    "max_tilt_deg": MetricDef("deg", "truth: largest tilt of the body z axis from the vertical while airborne"),
    "landed_offset_m": MetricDef("m", "truth: horizontal distance from the take-off spot to where the vehicle ended"),
    "landed": MetricDef("-", "truth: 1 if the vehicle ended on the ground"),
    "disarmed": MetricDef("-", "truth: 1 if the autopilot ended disarmed"),
    "coast_s": MetricDef("s", "truth: simulated time after the service finished until the vehicle was disarmed on the ground (15: it was not)"),
    "sim_mode": MetricDef("-", "truth: the simulated autopilot's mode at the end (OFFBOARD, AUTO.LAND, ...)", numeric=False),
}
NUMERIC_METRICS = tuple(k for k, m in METRICS.items() if m.numeric)


@dataclass(frozen=True)
class Criterion:
    metric: str
    max: float | None = None
    min: float | None = None
    allowed: tuple = ()

    def describe(self) -> str:
        if self.allowed:
            return f"{self.metric} in {list(self.allowed)}"
        parts = []
        if self.min is not None:
            parts.append(f">= {self.min:g}")
        if self.max is not None:
            parts.append(f"<= {self.max:g}")
        return f"{self.metric} " + " and ".join(parts)


def parse_criteria(sec: Section) -> tuple:
    out = []
    for name in list(sec.data):
        name = str(name)
        if name not in METRICS:
            raise sec.error(name, f"unknown metric (known: {', '.join(METRICS)})")
        value = sec.raw(name)
        if isinstance(value, dict):
            s = sec.section(name)
            lo = s.number("min", None) if s.has("min") else None
            hi = s.number("max", None) if s.has("max") else None
            s.finish()
            if lo is None and hi is None:
                raise sec.error(name, "give max and/or min")
            if not METRICS[name].numeric:
                raise sec.error(name, "not a numeric metric: give the allowed values as a list")
            out.append(Criterion(name, max=hi, min=lo))
        else:
            allowed = tuple(value) if isinstance(value, list) else (value,)
            if not allowed:
                raise sec.error(name, "the list of allowed values is empty")
            out.append(Criterion(name, allowed=allowed))
    sec.finish()
    return tuple(out)


def judge(criteria, metrics: dict) -> tuple[bool, str, float]:
    """(passed, failure reason, severity). Severity orders the worst cases: each numeric bound
    gives value/max (or min/value), > 1 when it fails; a failed value criterion (the final mode,
    the exit code) or a missing/NaN metric counts as 1000 plus the worst numeric ratio, so a
    crash ranks above any tracking miss and crashes are ordered by how badly they also tracked."""
    reasons = []
    worst = 0.0
    hard = False
    for c in criteria:
        v = metrics.get(c.metric)
        if c.allowed:
            if v not in c.allowed and not _numeric_in(v, c.allowed):
                reasons.append(f"{c.metric} {v} not in {list(c.allowed)}")
                hard = True
            continue
        if v is None or not isinstance(v, (int, float)) or not math.isfinite(v):
            reasons.append(f"{c.metric} missing")
            hard = True
            continue
        if c.max is not None:
            r = v / c.max if c.max > 0 else (math.inf if v > c.max else 0.0)
            worst = max(worst, r)
            if v > c.max:
                reasons.append(f"{c.metric} {v:.4g} > {c.max:g}")
        if c.min is not None:
            r = c.min / v if v > 0 else (math.inf if v < c.min else 0.0)
            worst = max(worst, r)
            if v < c.min:
                reasons.append(f"{c.metric} {v:.4g} < {c.min:g}")
    worst = min(worst, 999.0)
    return (not reasons, "; ".join(reasons), (1000.0 + worst) if hard else worst)


def _numeric_in(v, allowed) -> bool:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    return any(isinstance(a, (int, float)) and not isinstance(a, bool) and float(a) == float(v) for a in allowed)


# --------------------------------------------------------------------------------- the spec


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    source: str  # the campaign file
    deployment_path: str  # absolute
    seed: int
    runner: str
    base_deployment: dict  # the deployment's service sections, airframe inlined
    base_simulator: dict  # its `simulator:` section
    airframe: object  # the nominal hexa_offboard.airframe.Airframe
    parameters: tuple  # ((name, Distribution), ...) in file order
    gain_sets: dict = field(default_factory=dict)
    criteria: tuple = ()

    def with_seed(self, seed: int) -> "CampaignSpec":
        from dataclasses import replace

        return replace(self, seed=int(seed))

    def columns(self) -> list[str]:
        """The parameter columns of the results table, in order."""
        cols = []
        for name, _ in self.parameters:
            if name in PARAMETERS and PARAMETERS[name].per_rotor:
                cols += [f"{name}[{i + 1}]" for i in range(self.airframe.n_rotors)]
            else:
                cols.append(name)
        return cols

    def categorical(self) -> set:
        """Columns drawn from a choice (their sensitivity is per level)."""
        return {c for c in self.columns() if dict(self.parameters)[c.split("[")[0]].kind == "choice"}

    def as_record(self) -> dict:
        """What campaign.json records about the spec (enough to rebuild every sample)."""
        return {
            "name": self.name,
            "source": os.path.abspath(self.source),
            "deployment": self.deployment_path,
            "seed": self.seed,
            "runner": self.runner,
            "parameters": {n: d.describe() for n, d in self.parameters},
            "gain_sets": self.gain_sets,
            "criteria": [c.describe() for c in self.criteria],
        }


def load_campaign(path) -> CampaignSpec:
    path = os.fspath(path)
    return campaign_from_data(load_yaml_file(path), source=path, base_dir=os.path.dirname(os.path.abspath(path)))


def campaign_from_data(data, source: str = "<data>", base_dir: str = ".") -> CampaignSpec:
    from hexa_offboard.airframe import airframe_from_section

    top = Section(data, source)
    name = top.string("name", os.path.splitext(os.path.basename(source))[0])
    dep_rel = top.string("deployment")
    dep_path = dep_rel if os.path.isabs(dep_rel) else os.path.normpath(os.path.join(base_dir, dep_rel))
    seed = top.integer("seed", 0, ge=0)
    runner = top.string("runner", "core", choices=RUNNERS)
    base, simulator = _read_base_deployment(dep_path, source)
    airframe = airframe_from_section(Section(base["airframe"], dep_path, "airframe"))

    gain_sets = {}
    gs = top.section("gain_sets", {})
    for gname in list(gs.data):
        body = gs.raw(gname)
        if not isinstance(body, dict):
            raise gs.error(str(gname), "expected a mapping of gains (kp1, kp2, kd, ...)")
        gain_sets[str(gname)] = copy.deepcopy(body)
    gs.finish()

    params_sec = top.section("parameters", {})
    parameters = []
    for pname in list(params_sec.data):
        pname = str(pname)
        dist = parse_distribution(params_sec.raw(pname), source, f"parameters.{pname}")
        _check_parameter(pname, dist, airframe, gain_sets, source)
        parameters.append((pname, dist))
    params_sec.finish()
    criteria = parse_criteria(top.section("criteria", {}))
    if not criteria:
        raise top.error("criteria", "give at least one pass criterion (e.g. final_mode: [DONE])")
    top.finish()
    spec = CampaignSpec(name, source, dep_path, seed, runner, base, simulator, airframe, tuple(parameters), gain_sets, criteria)
    validate_sample(build_sample(spec, 0), source)  # a bad key or value shows now, not in run 1
    return spec


def _read_base_deployment(dep_path: str, source: str) -> tuple[dict, dict]:
    from hexa_offboard.config import load_deployment

    try:
        load_deployment(dep_path)  # every error of the base deployment, named as usual
    except ConfigError as exc:
        raise ConfigError(f"{exc}", source=source, key="deployment") from None
    data = copy.deepcopy(load_yaml_file(dep_path))
    simulator = data.pop("simulator", None) or {}
    af = data.get("airframe")
    if isinstance(af, str):  # inline it: a sample is then self-contained (a cluster worker has no files)
        af_path = af if os.path.isabs(af) else os.path.join(os.path.dirname(dep_path), af)
        data["airframe"] = load_yaml_file(af_path)
    return data, simulator


def _check_parameter(name: str, dist: Distribution, airframe, gain_sets: dict, source: str) -> None:
    key = f"parameters.{name}"
    if any(name.startswith(p) for p in PREFIX_PARAMS):
        _split_path(name, source)
        return
    if name not in PARAMETERS:
        known = ", ".join(list(PARAMETERS) + [p + "..." for p in PREFIX_PARAMS])
        raise ConfigError(f"unknown parameter (known: {known})", source=source, key=key)
    d = PARAMETERS[name]
    if name == "gains":
        if not gain_sets:
            raise ConfigError("`gains` picks a gain set: define them under gain_sets", source=source, key=key)
        values = dist.values if dist.kind == "choice" else dist.args[:1] if dist.kind == "constant" else None
        if values is None:
            raise ConfigError("`gains` takes a choice of gain-set names", source=source, key=key)
        for v in values:
            if v not in gain_sets:
                raise ConfigError(f"no gain set named {v!r} (defined: {', '.join(gain_sets)})", source=source, key=key)
        return
    if not dist.numeric:
        raise ConfigError("this parameter takes numbers", source=source, key=key)
    lo, hi = dist.support()
    if d.integer:
        if dist.kind not in ("choice", "constant") or any(float(v) != int(v) for v in (dist.values or dist.args)):
            raise ConfigError("this parameter takes whole numbers: use choice", source=source, key=key)
    if lo < d.low or hi > d.high or (d.positive and not lo > d.low):
        lo_txt = f"> {d.low:g}" if d.positive else f">= {d.low:g}"
        raise ConfigError(
            f"the distribution reaches [{lo:g}, {hi:g}]; this parameter must be {lo_txt} and <= {d.high:g} "
            "(truncate a normal with low/high)", source=source, key=key)
    if name == "rotor_failure.rotor" and hi > airframe.n_rotors:
        raise ConfigError(f"the airframe has {airframe.n_rotors} rotors", source=source, key=key)


# -------------------------------------------------------------------------------- sampling


def sample_seed(campaign_seed: int, index: int) -> int:
    """Sample `index`'s seed: a 63-bit integer that depends only on (campaign_seed, index)."""
    state = np.random.SeedSequence(int(campaign_seed), spawn_key=(int(index),)).generate_state(2, np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1])) & ((1 << 63) - 1)


def stream(seed: int, name: str) -> np.random.Generator:
    """The random stream of one named quantity of a sample (a parameter, or 'simulator.faults')."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(zlib.crc32(name.encode("utf-8")),)))


def sample_values(spec: CampaignSpec, seed: int) -> dict:
    """Column -> sampled value for one sample seed (per-rotor parameters give n columns)."""
    out = {}
    n = spec.airframe.n_rotors
    for name, dist in spec.parameters:
        d = PARAMETERS.get(name)
        rng = stream(seed, name)
        if d is not None and d.per_rotor:
            for i, v in enumerate(dist.draw(rng, n)):
                out[f"{name}[{i + 1}]"] = v
        else:
            v = dist.draw(rng)
            if d is not None and d.integer:
                v = int(v)
            out[name] = v
    return out


def build_sample(spec: CampaignSpec, index: int) -> dict:
    """Sample `index`: {"id", "seed", "params", "deployment", "simulator"} — the exact
    deployment the service flies (nominal airframe inlined) and the simulator configuration
    (a standalone simulator mapping: the sampled truth airframe and every simulator key)."""
    seed = sample_seed(spec.seed, index)
    values = sample_values(spec, seed)
    dep = copy.deepcopy(spec.base_deployment)
    sim = copy.deepcopy(spec.base_simulator)
    af = spec.airframe
    n = af.n_rotors
    named = {k: v for k, v in values.items() if not any(k.startswith(p) for p in PREFIX_PARAMS)}

    def get(name, default=None):
        return named.get(name, default)

    if "gains" in named:
        dep.setdefault("control", {})["gains"] = copy.deepcopy(spec.gain_sets[named["gains"]])
    for name, _ in spec.parameters:  # explicit keys last: they override what a gain set set
        if name.startswith("deployment."):
            _set_path(dep, _split_path(name, spec.source), values[name], f"parameters.{name}")
        elif name.startswith("simulator."):
            _set_path(sim, _split_path(name, spec.source), values[name], f"parameters.{name}")

    rotor_scale = [get("airframe.thrust_scale", 1.0) * get(f"airframe.rotor_thrust_scale[{i + 1}]", 1.0) for i in range(n)]
    com = np.array([get("airframe.com_offset_x_m", 0.0), get("airframe.com_offset_y_m", 0.0), get("airframe.com_offset_z_m", 0.0)])
    truth = truth_airframe(af, get("airframe.mass_scale", 1.0), get("airframe.inertia_scale", 1.0), com, rotor_scale)
    if "airframe.motor_time_constant_s" in named:
        sim["motor_time_constant"] = named["airframe.motor_time_constant_s"]

    faults = sim.setdefault("faults", {})
    for direction in ("rx", "tx"):
        d = faults.setdefault(direction, {})
        for key, pname in (("latency", "link.latency_s"), ("jitter", "link.jitter_s"), ("loss", "link.loss")):
            if pname in named:
                d[key] = named[pname]
    noise = faults.setdefault("noise", {})
    for key, pname in (("gyro", "noise.gyro_rad_s"), ("accel", "noise.accel_m_s2"), ("attitude", "noise.attitude_rad"), ("position", "noise.position_m"), ("velocity", "noise.velocity_m_s")):
        if pname in named:
            noise[key] = named[pname]
    faults["seed"] = int(stream(seed, "simulator.faults").integers(0, 2**31 - 1))

    events = list(sim.get("events") or [])
    if get("wind.speed_m_s", 0.0) > 0.0:
        h = math.radians(get("wind.direction_deg", 0.0))
        speed = get("wind.speed_m_s")
        events.append({"type": "wind", "at": get("wind.at_s", 0.0), "velocity": [speed * math.cos(h), speed * math.sin(h), 0.0], "drag": get("wind.drag_N_s_m", WIND_DRAG_DEFAULT)})
    if get("gust.force_N", 0.0) > 0.0:
        h = math.radians(get("gust.direction_deg", 0.0))
        f = get("gust.force_N")
        events.append({"type": "impulse", "at": get("gust.at_s", EVENT_TIME_DEFAULT), "force": [f * math.cos(h), f * math.sin(h), 0.0], "duration": get("gust.duration_s", GUST_DURATION_DEFAULT), "frame": "world"})
    if get("rotor_failure.rotor", 0):
        events.append({"type": "rotor_failure", "at": get("rotor_failure.at_s", EVENT_TIME_DEFAULT), "rotor": int(get("rotor_failure.rotor"))})
    sim["events"] = events

    # Lockstep on loopback: one simulator step per datagram, the step the service's clock counts.
    rate = float(dep.get("control", {}).get("rate_hz", 250.0))
    sim["links"] = {"companion": {"bind": "127.0.0.1:0"}, "gcs": {"bind": "127.0.0.1:0"}}
    sim["pacing"] = {"mode": "lockstep", "lockstep_step": 1.0 / rate, "lockstep_link": "companion"}
    sim["status_interval"] = 3600.0
    dep.setdefault("link", {})["connection"] = SERVICE_CONNECTION
    log = dep.setdefault("logging", {})
    log.update({"flight_log": True, "tlog": False, "status_interval_s": 3600.0})
    simulator = {"airframe": truth}
    simulator.update(sim)
    return {"id": int(index), "seed": seed, "params": values, "deployment": dep, "simulator": simulator}


def truth_airframe(af, mass_scale: float, inertia_scale: float, com_offset, rotor_scale) -> dict:
    """The simulator's airframe: the nominal one with the sampled truth, as a rotor list (body
    FRD). A centre of mass offset c moves every rotor by -c relative to it; a thrust factor s
    scales a rotor's thrust at every command (signed-square model: lambda_max -> s lambda_max; a
    measured table: motor.thrust_scale). The airframe's `hardware:` (the simulator's physics)
    comes along as it is."""
    motor = copy.deepcopy(af.motor_config) if af.motor_config is not None else None
    if motor is not None and motor.get("model", "signed_square") == "table":
        base = motor.get("thrust_scale", [1.0] * len(rotor_scale))
        motor["thrust_scale"] = [float(b * s) for b, s in zip(base, rotor_scale)]
    c = np.asarray(com_offset, dtype=float)
    rotors = []
    for r, s in zip(af.rotors, rotor_scale):
        rotors.append({
            "position": [float(x) for x in (np.asarray(r.position) - c)],
            "axis": [float(x) for x in r.axis],
            "km": float(r.km),
            "thrust_max": float(r.thrust_max * s),
            "thrust_min": float(r.thrust_min * s),
        })
    out = {"name": f"{af.name} (sampled truth)", "mass": float(af.mass * mass_scale), "inertia": (np.asarray(af.inertia) * inertia_scale).tolist(), "rotors": rotors}
    if motor is not None:
        out["motor"] = motor
    if getattr(af, "hardware_config", None) is not None:
        out["hardware"] = copy.deepcopy(af.hardware_config)
    return out


def validate_sample(sample: dict, source: str) -> None:
    """Load the sample's deployment and simulator configuration as the flight will."""
    import tempfile

    import yaml

    from hexa_offboard.config import load_deployment
    from sim.config import config_from_data

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "deployment.yaml")
        with open(path, "w", encoding="utf-8") as fh:
            yaml.safe_dump(sample["deployment"], fh, sort_keys=False)
        try:
            load_deployment(path)
            config_from_data(copy.deepcopy(sample["simulator"]), source="sample simulator")
        except ConfigError as exc:
            raise ConfigError(f"sample {sample['id']} is not a valid configuration: {exc}", source=source) from None
