"""Rotor thrust (N) <-> normalised motor command u in [-1, 1], per the airframe's `motor:` section.

    motor:
      model: signed_square     # default: thrust = thrust_max u|u| (u >= 0), |thrust_min| u|u| (u < 0)
      dead_band: 0.05          # |u| < dead_band is sent as 0 (and produces no thrust)
      command_sign: thrust     # u > 0 pushes along the rotor axis (default); `spin`: u > 0 turns the
                               # motor in its sigma = +1 direction, so sigma = -1 rotors get -u
      spin: [1, -1, ...]       # sigma_i, only for command_sign: spin when the airframe's km are 0
    motor:
      model: table             # a measured curve, linearly interpolated, the same for every rotor
      table: [[-1.0, -9.1], [-0.5, -2.4], [0.0, 0.0], [0.5, 2.9], [1.0, 12.3]]   # [command, N]
      thrust_scale: [1.02, 0.97, ...]   # table only, optional: rotor i gives thrust_scale[i] x the
                                        # table (a built vehicle that differs from its model:
                                        # campaign truths); thrust_min/max are then rotor i's own

The output stage never emits NaN or Inf: a non-finite thrust becomes command 0 and is counted in
`nonfinite_count` (NaN on the wire means "motor stop" and is only sent on purpose by the caller).
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from hexa_offboard.yamlcheck import Section, short

MODELS = ("signed_square", "table")


class MotorMap:
    def __init__(self, thrust_min, thrust_max, *, model="signed_square", dead_band=0.0, table=None, signs=None, thrust_scale=None):
        self.thrust_min = np.asarray(thrust_min, dtype=float).copy()
        self.thrust_max = np.asarray(thrust_max, dtype=float).copy()
        self.n_rotors = self.thrust_max.size
        self.model = model
        self.dead_band = float(dead_band)
        # Per-rotor sign between "thrust along the axis" and the wire command (command_sign: spin).
        self.signs = np.ones(self.n_rotors) if signs is None else np.asarray(signs, dtype=float).copy()
        self.nonfinite_count = 0  # thrusts that were NaN/Inf and were sent as 0 (cumulative)
        if model == "table":
            tab = np.asarray(table, dtype=float)
            self._cmd, self._thr = tab[:, 0].copy(), tab[:, 1].copy()
            self._scale = np.ones(self.n_rotors) if thrust_scale is None else np.asarray(thrust_scale, dtype=float).copy()
            self._cmd_l, self._thr_l, self._scale_l = self._cmd.tolist(), self._thr.tolist(), self._scale.tolist()
        # Python-float copies for the scalar hot path (small numpy ops cost ~1 us each here).
        self._tmax = self.thrust_max.tolist()
        self._tneg = (-self.thrust_min).tolist()
        self._sg = self.signs.tolist()

    @classmethod
    def from_airframe(cls, airframe) -> "MotorMap":
        sec = Section(airframe.motor_config, airframe.source, "motor")
        model = sec.string("model", "signed_square", choices=MODELS)
        dead_band = sec.number("dead_band", 0.0, ge=0.0, lt=1.0)
        command_sign = sec.string("command_sign", "thrust", choices=("thrust", "spin"))
        n = airframe.n_rotors
        signs = None
        if command_sign == "spin":
            if sec.has("spin"):
                spins = sec.vector("spin", n)
                if any(s not in (-1.0, 1.0) for s in spins):
                    raise sec.error("spin", "each spin direction must be 1 or -1")
                signs = spins
            else:
                km = [r.km for r in airframe.rotors]
                if any(k == 0.0 for k in km):
                    raise sec.error(
                        "spin",
                        "command_sign: spin needs the rotors' spin directions; the airframe's drag "
                        "ratios (km) are zero, so give them here as a list of 1 / -1",
                    )
                signs = [math.copysign(1.0, k) for k in km]
        elif sec.has("spin"):
            raise sec.error("spin", "only used with command_sign: spin")
        table = scale = None
        if model == "table":
            if sec.has("thrust_scale"):
                scale = sec.vector("thrust_scale", n, gt=0.0)
            s = np.ones(n) if scale is None else np.asarray(scale)
            table = _read_table(sec, airframe.thrust_min / s, airframe.thrust_max / s)
        elif sec.has("thrust_scale"):
            raise sec.error("thrust_scale", "only for model: table (signed_square scales thrust_max and thrust_min themselves)")
        sec.finish()
        return cls(airframe.thrust_min, airframe.thrust_max, model=model, dead_band=dead_band, table=table, signs=signs, thrust_scale=scale)

    # -- thrust -> command (the service's output stage)
    def thrust_to_command(self, thrusts) -> np.ndarray:
        """Finite commands in [-1, 1]; NaN/Inf thrust -> 0 (counted in nonfinite_count)."""
        return np.array(self.thrust_to_command_list(thrusts))

    def thrust_to_command_list(self, thrusts) -> list:
        """The same as a list of Python floats (what a MAVLink message field takes)."""
        if self.model == "table":
            return self._table_thrust_to_command(thrusts)
        out = []
        db = self.dead_band
        sqrt = math.sqrt
        for i, t in enumerate(thrusts):
            t = float(t)
            if t > 0.0:
                if t == math.inf:
                    self.nonfinite_count += 1
                    out.append(0.0)
                    continue
                u = sqrt(t / self._tmax[i])
                if u > 1.0:
                    u = 1.0
            elif t < 0.0:
                neg = self._tneg[i]
                if t == -math.inf:
                    self.nonfinite_count += 1
                    out.append(0.0)
                    continue
                u = -sqrt(-t / neg) if neg > 0.0 else 0.0
                if u < -1.0:
                    u = -1.0
            elif t == 0.0:
                u = 0.0
            else:  # NaN
                self.nonfinite_count += 1
                out.append(0.0)
                continue
            if -db < u < db:
                u = 0.0
            out.append(u * self._sg[i])
        return out

    def _table_thrust_to_command(self, thrusts) -> list:
        t = np.asarray(thrusts, dtype=float)
        bad = ~np.isfinite(t)
        if bad.any():
            self.nonfinite_count += int(bad.sum())
            t = np.where(bad, 0.0, t)
        t = np.clip(t, self.thrust_min, self.thrust_max)
        u = np.interp(t / self._scale, self._thr, self._cmd)
        u = np.where(np.abs(u) < self.dead_band, 0.0, np.clip(u, -1.0, 1.0))
        u = np.where(bad, 0.0, u) * self.signs
        return u.tolist()

    # -- command -> thrust (the simulator's motor model)
    def command_to_thrust(self, commands) -> np.ndarray:
        """Thrusts (N) for wire commands; NaN (motor stop) -> 0; commands are clamped to [-1, 1]."""
        if self.model == "signed_square":
            return np.array(self.command_to_thrust_list(commands))
        u = np.asarray(commands, dtype=float) * self.signs
        u = np.where(np.isnan(u), 0.0, np.clip(u, -1.0, 1.0))
        u = np.where(np.abs(u) < self.dead_band, 0.0, u)
        if self.model == "table":
            thrust = np.interp(u, self._cmd, self._thr) * self._scale
            return np.clip(thrust, self.thrust_min, self.thrust_max)
        sq = u * np.abs(u)
        return np.where(sq >= 0.0, self.thrust_max * sq, -self.thrust_min * sq)

    def command_to_thrust_list(self, commands) -> list:
        """command_to_thrust as Python floats (scalar: ~5x faster here than numpy at six rotors)."""
        if self.model == "table":
            return self._table_command_to_thrust_list(commands)
        out = []
        db = self.dead_band
        for i, c in enumerate(commands):
            u = float(c) * self._sg[i]
            if not -db < u < db:  # also catches NaN, which fails every comparison
                if u >= db:
                    out.append(self._tmax[i] * (u * u if u < 1.0 else 1.0))
                    continue
                if u <= -db:
                    out.append(-self._tneg[i] * (u * u if u > -1.0 else 1.0))
                    continue
            out.append(0.0)
        return out


    def _table_command_to_thrust_list(self, commands) -> list:
        """np.interp over the table per rotor in floats (the service's observer, every tick)."""
        cmd, thr, db = self._cmd_l, self._thr_l, self.dead_band
        lo, hi = self.thrust_min.tolist(), self._tmax
        out = []
        for i, c in enumerate(commands):
            u = float(c) * self._sg[i]
            if u != u or -db < u < db:  # NaN (a motor stop) or inside the dead band
                out.append(0.0)
                continue
            u = -1.0 if u < -1.0 else (1.0 if u > 1.0 else u)
            k = bisect.bisect_right(cmd, u)
            if k == 0:
                t = thr[0]
            elif k == len(cmd):
                t = thr[-1]
            else:
                a, b = cmd[k - 1], cmd[k]
                t = thr[k - 1] + (thr[k] - thr[k - 1]) * (u - a) / (b - a)
            t *= self._scale_l[i]
            out.append(lo[i] if t < lo[i] else (hi[i] if t > hi[i] else t))
        return out


def _read_table(sec: Section, thrust_min, thrust_max) -> np.ndarray:
    raw = sec.raw("table")
    if not isinstance(raw, list) or len(raw) < 2:
        raise sec.error("table", "expected a list of at least two [command, thrust_N] pairs")
    rows = []
    for i, pair in enumerate(raw):
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            raise sec.error(f"table[{i}]", "expected a pair [command, thrust_N]")
        vals = []
        for v in pair:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                raise sec.error(f"table[{i}]", f"expected two finite numbers, got {short(pair)}")
            vals.append(float(v))
        if not -1.0 <= vals[0] <= 1.0:
            raise sec.error(f"table[{i}]", f"command must be in [-1, 1], got {vals[0]}")
        rows.append(vals)
    tab = np.array(rows)
    for i in range(1, len(rows)):
        if not tab[i, 0] > tab[i - 1, 0]:
            raise sec.error(f"table[{i}]", "commands must be strictly increasing")
        if not tab[i, 1] > tab[i - 1, 1]:
            raise sec.error(f"table[{i}]", "thrust must be strictly increasing with the command (monotonic curve)")
    lo_t, hi_t = float(tab[0, 1]), float(tab[-1, 1])
    if not (tab[0, 0] <= 0.0 <= tab[-1, 0]) or abs(float(np.interp(0.0, tab[:, 0], tab[:, 1]))) > 1e-9:
        raise sec.error("table", "the curve must give zero thrust at command 0 (include the point [0, 0])")
    if float(np.max(thrust_max)) > hi_t + 1e-9:
        raise sec.error("table", f"largest thrust {hi_t} N is below the airframe's thrust_max {float(np.max(thrust_max))} N")
    if float(np.min(thrust_min)) < lo_t - 1e-9:
        raise sec.error("table", f"smallest thrust {lo_t} N is above the airframe's thrust_min {float(np.min(thrust_min))} N")
    return tab
