"""The simulator's vehicle against an independent integrator written here from the equations.

The oracle is Newton-Euler with a unit quaternion, rotor speeds and the battery's charge as
states, integrated by scipy's solve_ivp (DOP853, tight tolerances) between command changes. It
imports neither sim/ nor hexa_offboard.dynamics: the geometry comes from the paper's formulas,
the data straight from the airframe YAML, and every effect from the formulas of
docs/simulator.md ("Physics"), in continuous time. The simulator (sim.vehicle.Vehicle: RKMK4
with the wrench held over each step, the rotor lag solved exactly per step, the
velocity-dependent terms and the pack at the step's extrapolated midpoint) flies the same
open-loop motor sequence, with each effect alone, none and all.

Agreement over 3 s (a climb, a tumble at up to 5 rad/s, two rotors reversed for 0.2 s, 13 to 34
m/s depending on the drag), at 1 kHz: position within 0.5 mm, velocity within 1 mm/s, body
rates within 1e-3 rad/s, attitude within 0.02 deg, rotor speeds within 1e-4 (relative), charge
within 1e-4 %. What is left is discretisation: halving the step divides it by about four
(second order, tested below; the inflow alone is first order through the steps where a rotor
reverses, its factor changing fast as Omega passes zero: 0.3 mm).
"""

import math
import os

import numpy as np
import pytest
import yaml
from scipy.integrate import solve_ivp

from hexa_offboard.airframe import load_airframe

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
AIRFRAME = os.path.join(ROOT, "config", "airframes", "tilted_hex_1p5kg.yaml")
EFFECTS = ("rotor_drag", "body_drag", "inflow", "rotor_inertia", "battery")
G = np.array([0.0, 0.0, 9.81])
SEGMENT = 0.05  # s between command changes
DURATION = 3.0


def rot(axis, a):
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


class Oracle:
    """The vehicle's equations from the YAML, for one set of effects."""

    def __init__(self, effects):
        with open(AIRFRAME) as fh:
            d = yaml.safe_load(fh)
        g = d["geometry"]
        L, alpha, gamma = g["arm_length"], math.radians(g["alpha_deg"]), g["gamma"]
        flu_to_frd = np.diag([1.0, -1.0, -1.0])
        # Paper eq. 1-2, 6-7 (z up), alternate tilt signs, then to body FRD.
        self.r = np.array([flu_to_frd @ (L * rot("z", k * math.pi / 3) @ [1, 0, 0]) for k in range(6)])
        self.u = np.array([flu_to_frd @ (rot("z", k * math.pi / 3) @ rot("x", (-1) ** k * alpha) @ [0, 0, 1]) for k in range(6)])
        self.km = gamma * np.array(g["spin"], dtype=float)
        self.s = -np.sign(self.km)[:, None] * self.u  # rotor spin axes for Omega > 0
        self.m = d["mass"]
        self.J = np.diag(d["inertia"])
        self.t_max, self.t_min = g["thrust_max"], g["thrust_min"]
        mot = d["motor"]
        tab = np.array(mot["table"], dtype=float)
        self.cmd, self.thr, self.dead = tab[:, 0], tab[:, 1], mot["dead_band"]
        hw = d["hardware"]
        p, mo, b, body = hw["propeller"], hw["motor"], hw["battery"], hw["body"]
        self.kT, self.pitch, self.Jr, self.kh = p["thrust_coefficient"], p["pitch"], p["inertia"], p["h_force"]
        self.diameter = p["diameter"]
        self.k_neg = self.kT * -self.t_min / self.t_max
        self.tau, self.cP = mo["time_constant"], mo["power_coefficient"]
        self.v0_table, self.r_table = mo["table_source_voltage"], mo["table_source_resistance"]
        self.cells, self.cap_mah, self.R_b, self.p_av = b["cells"], b["capacity_mah"], b["internal_resistance"], b["avionics_power"]
        ocv = np.array(b["cell_voltage"], dtype=float)
        self.ocv_soc, self.ocv_v = ocv[:, 0], ocv[:, 1]
        self.CdA = np.array(body["drag_area"])
        self.rho = 1.225
        self.on = {e: e in effects for e in EFFECTS}

    def inflow(self, v_axial, omega):
        """T / T_static: C_T = K (lp - lc - li) and C_T = 2 li (lc + li), K from the static point."""
        R = self.diameter / 2
        ct0 = self.kT / (self.rho * math.pi * R**4)
        li0 = math.sqrt(ct0 / 2)
        lp = self.pitch / (2 * math.pi * R)
        K = ct0 / (lp - li0)
        lc = max(v_axial / (abs(omega) * R), -li0)
        if lc >= lp:
            return 0.0
        li = (-(2 * lc + K) + math.sqrt((2 * lc + K) ** 2 + 8 * K * (lp - lc))) / 4
        return K * (lp - lc - li) / ct0

    def target_speeds(self, commands):
        u = np.clip(np.asarray(commands, float), -1.0, 1.0)
        T = np.where(np.abs(u) < self.dead, 0.0, np.clip(np.interp(u, self.cmd, self.thr), self.t_min, self.t_max))
        return np.where(T > 0, np.sqrt(np.abs(T) / self.kT), -np.sqrt(np.abs(T) / self.k_neg))

    def battery(self, w, soc):
        P = self.cP * np.sum(np.abs(w) ** 3) + self.p_av
        voc = self.cells * np.interp(soc, self.ocv_soc, self.ocv_v)
        V = 0.5 * (voc + math.sqrt(voc * voc - 4 * self.R_b * P))
        return V, P / V

    def rhs(self, t, y, w_star):
        V, q, om, w, soc = y[3:6], y[6:10], y[10:13], y[13:19], y[19]
        q = q / np.linalg.norm(q)
        qw, qx, qy, qz = q
        R = np.array([
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
            [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
            [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)],
        ])
        dsoc = 0.0
        target = w_star
        if self.on["battery"]:
            Vb, I = self.battery(w, soc)
            i_motor = self.cP * np.abs(w) ** 3 / Vb
            target = w_star * Vb / (self.v0_table - self.r_table * i_motor)
            dsoc = -I / (3.6 * self.cap_mah)
        dw = (target - w) / self.tau
        T = np.where(w >= 0, self.kT, self.k_neg) * w * np.abs(w)
        vb = R.T @ V
        F = np.zeros(3)
        tau = np.zeros(3)
        for i in range(6):
            vh = vb + np.cross(om, self.r[i])
            va = vh @ self.u[i]
            Ti = T[i]
            if self.on["inflow"] and Ti != 0.0:
                Ti *= self.inflow(math.copysign(1.0, Ti) * va, w[i])
            f = Ti * self.u[i]
            if self.on["rotor_drag"]:
                f = f - self.kh * abs(Ti) * (vh - va * self.u[i])
            F += f
            tau += np.cross(self.r[i], f) + self.km[i] * Ti * self.u[i]
        if self.on["body_drag"]:
            F += -0.5 * self.rho * np.linalg.norm(vb) * self.CdA * vb
        if self.on["rotor_inertia"]:
            tau += -self.Jr * (dw @ self.s) - np.cross(om, self.Jr * (w @ self.s))
        dom = np.linalg.solve(self.J, tau - np.cross(om, self.J @ om))
        dq = 0.5 * np.array([
            -qx * om[0] - qy * om[1] - qz * om[2],
            qw * om[0] + qy * om[2] - qz * om[1],
            qw * om[1] - qx * om[2] + qz * om[0],
            qw * om[2] + qx * om[1] - qy * om[0],
        ])
        return np.concatenate([V, G + R @ F / self.m, dq, dom, dw, [dsoc]])


def command_sequence():
    """Open loop: a climb, a rocking pattern across the rotors that tumbles the vehicle, and
    rotors 1 and 4 reversed together for 0.2 s (opposite each other with the same axis: their
    torques cancel, so it stays a push, not a spin)."""
    seq = []
    for k in range(int(round(DURATION / SEGMENT))):
        t = k * SEGMENT
        u = 0.235 + 0.03 * np.sin(2 * np.pi * (0.8 * t + np.arange(6) / 6.0))
        if t < 0.8:
            u = u + 0.12  # climb
        if 1.5 <= t < 1.7:
            u[0] = u[3] = -0.15  # reversed: thrust and spin go through zero
        seq.append(u)
    return np.array(seq)


def fly_oracle(effects):
    o = Oracle(effects)
    y = np.zeros(20)
    y[6] = 1.0  # identity attitude
    y[2] = -100.0  # high up: no ground
    y[19] = 1.0  # full charge
    out = []
    for k, u in enumerate(command_sequence()):
        sol = solve_ivp(o.rhs, (k * SEGMENT, (k + 1) * SEGMENT), y, method="DOP853", rtol=1e-11, atol=1e-11,
                        args=(o.target_speeds(u),))
        y = sol.y[:, -1].copy()
        y[6:10] /= np.linalg.norm(y[6:10])
        out.append(y.copy())
    return np.array(out)


def fly_sim(effects, h=0.001):
    import dataclasses

    from sim.config import config_from_data
    from sim.physics import EFFECTS as ALL
    from sim.vehicle import Vehicle

    cfg = config_from_data({"airframe": AIRFRAME}, "test", ROOT)
    phys = dataclasses.replace(cfg.physics, **{e: e in effects for e in ALL})
    v = Vehicle(cfg.airframe, cfg.motor_time_constant, cfg.ground_friction, (), phys)
    v.x = tuple([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0, 0.0, 0.0, -100.0] + [0.0] * 6)
    v.landed = False
    out = []
    for u in command_sequence():
        v.set_commands(u)
        for _ in range(int(round(SEGMENT / h))):
            v.step(h)
        s = v.state
        out.append((s.p.copy(), s.R.copy(), s.R @ s.v, s.omega.copy(), v.rotor_speeds.copy(), v.battery_remaining))
    return out


def quat_to_rot(q):
    qw, qx, qy, qz = q
    return np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
        [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
        [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)],
    ])


def test_oracle_geometry_is_the_airframes():
    o = Oracle(())
    af = load_airframe(AIRFRAME)
    assert np.allclose(o.r, [r.position for r in af.rotors], atol=1e-15)
    assert np.allclose(o.u, [r.axis for r in af.rotors], atol=1e-15)
    assert np.allclose(o.km, [r.km for r in af.rotors], atol=1e-15)


def worst_errors(ref, sim):
    worst = {"p": 0.0, "att_deg": 0.0, "V": 0.0, "omega": 0.0, "rotor_rel": 0.0, "charge_pct": 0.0}
    for y, (p, R, V, om, w, remaining) in zip(ref, sim):
        worst["p"] = max(worst["p"], float(np.linalg.norm(p - y[0:3])))
        worst["V"] = max(worst["V"], float(np.linalg.norm(V - y[3:6])))
        dR = quat_to_rot(y[6:10]).T @ R
        worst["att_deg"] = max(worst["att_deg"], math.degrees(math.acos(min(1.0, (np.trace(dR) - 1) / 2))))
        worst["omega"] = max(worst["omega"], float(np.linalg.norm(om - y[10:13])))
        worst["rotor_rel"] = max(worst["rotor_rel"], float(np.max(np.abs(w - y[13:19]))) / float(np.max(np.abs(y[13:19]))))
        if not math.isnan(remaining):
            worst["charge_pct"] = max(worst["charge_pct"], abs(remaining - 100.0 * y[19]))
    return worst


@pytest.mark.parametrize("effects", [(), *[(e,) for e in EFFECTS], EFFECTS], ids=["ideal", *EFFECTS, "all"])
def test_simulator_agrees_with_the_independent_integrator(effects):
    ref = fly_oracle(effects)
    worst = worst_errors(ref, fly_sim(effects))
    # the flight is not trivial: it goes places, turns, and the charge moves
    assert np.linalg.norm(ref[-1][0:3] - [0, 0, -100]) > 10.0 and max(np.linalg.norm(y[10:13]) for y in ref) > 3.0
    if "battery" in effects:
        assert ref[-1][19] < 0.995
    assert worst["p"] < 5e-4 and worst["V"] < 1e-3, worst
    assert worst["att_deg"] < 0.02 and worst["omega"] < 1e-3, worst
    assert worst["rotor_rel"] < 1e-4 and worst["charge_pct"] < 1e-4, worst


def test_the_difference_is_discretisation_of_second_order():
    ref = fly_oracle(EFFECTS)
    coarse, fine = worst_errors(ref, fly_sim(EFFECTS, 0.002)), worst_errors(ref, fly_sim(EFFECTS, 0.001))
    for key in ("p", "att_deg", "rotor_rel", "charge_pct"):
        assert coarse[key] / fine[key] > 3.0, (key, coarse, fine)
