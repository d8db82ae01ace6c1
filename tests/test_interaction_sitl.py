"""Aerial interaction in SITL (docs/interaction.md): the service and the simulator over real UDP
on 127.0.0.1, in lockstep (the simulator advances one step per datagram; its truth is read at
every tick of the service: hexa_offboard.commands.contact.fly_contact).

The vehicle is config/contact_sitl.yaml: the 1.5 kg tilted hexarotor on px4-1.13 per-motor
commands, a 0.45 m probe along its nose, a wall tilted 30 deg from vertical (500 N/m, 25 N s/m,
mu 0.3), a commanded normal force of 2 N. The bounds are set from the physics with margin,
because the simulator's physics may grow (rotor and body drag, a battery); each says why.
"""

import math
import os

import numpy as np
import pytest
import yaml

from hexa_offboard.commands.contact import aligned_truth, fly_contact, true_normal_force
from hexa_offboard.interaction import CONTACT, LOST
from hexa_offboard.mission import contact_poses
from hexa_offboard.service import Mode

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, "config", "contact_sitl.yaml")
STEP = 0.004
N_WALL = np.array([-math.cos(math.radians(30)), 0.0, -math.sin(math.radians(30))])
WALL_POINT = np.array([2.0, 0.0, -1.5])
TIP = np.array([0.45, 0.0, 0.0])
K = 25.0  # control.interaction.observer_bandwidth_rad_s of the bundled config


def _variant(tmp_path, change):
    """The bundled deployment with `change(data)` applied, written beside the test's logs."""
    with open(CONFIG, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    data["airframe"] = os.path.join(ROOT, "config", "airframes", "tilted_hex_1p5kg.yaml")
    change(data)
    path = tmp_path / "deploy.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def _tip_depth(log, truth):
    """How far the tool tip is inside the wall's plane (m, > 0 inside), at each log row."""
    tr = aligned_truth(log, truth)
    R = np.stack([tr[f"R_{i}{j}"] for i in range(3) for j in range(3)], axis=1).reshape(-1, 3, 3)
    p = np.stack([tr["p_n_m"], tr["p_e_m"], tr["p_d_m"]], axis=1)
    tip = p + R @ TIP
    return (WALL_POINT - tip) @ N_WALL


@pytest.fixture(scope="module")
def pressed(tmp_path_factory):
    """`hexa-offboard demo --mission contact --json`, as a user runs it; then its files."""
    import contextlib
    import io
    import json
    from types import SimpleNamespace

    from hexa_offboard.cli import main
    from hexa_offboard.commands.contact import read_truth
    from hexa_offboard.flightlog import read_flight_log

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["demo", "--mission", "contact", "--config", CONFIG, "--json", "--no-plots", "--log-dir", str(tmp_path_factory.mktemp("contact"))])
    result = json.loads(out.getvalue())
    run_dir = os.path.dirname(result["log"])
    with open(os.path.join(run_dir, "summary.json"), encoding="utf-8") as fh:
        summary = json.load(fh)
    return SimpleNamespace(code=code, summary=summary, metrics=result, log=read_flight_log(result["log"]), truth=read_truth(os.path.join(run_dir, "truth.csv")))


def test_the_vehicle_holds_2_N_on_a_wall_tilted_30_deg_and_lands(pressed):
    run = pressed
    s = run.summary
    assert run.code == 0 and s["final_mode"] == "DONE" and run.metrics["ok"], s["reason"]
    ia, m = s["interaction"], run.metrics
    assert ia["contacts"] == 1 and ia["losses"] == 0 and ia["no_contact"] == 0
    # the hold is the commanded 5 s (the force ramp before it is not counted)
    assert m["hold_ticks"] * STEP == pytest.approx(5.0, abs=2 * STEP)
    # Force tracking against the simulator's true contact force. The floor is the estimate's
    # bias: every thrust the simulator does not produce as commanded reads as an external force.
    # On this airframe's physics the pack's sag leaves about 4 % of the hover thrust short
    # (V = V_oc - I R, thrust ~ V^2: 0.6 N downward, what the hover test below measures) and the
    # normal's vertical share is sin 30 = 0.5, so up to 0.3 N of the held force is that bias
    # (measured 0.17 N: mean 2.168 N, RMS error 0.170 N, max error 0.270 N). 0.3 N (15 % of the
    # command) is that bound, for the mean and for the RMS, which is mostly the same bias; with
    # the battery and the aerodynamics off the same flight holds 2.028 N (RMS error 0.057 N).
    assert m["force_rms_error_n"] < 0.3
    assert m["force_mean_n"] == pytest.approx(2.0, abs=0.3)
    # Peak overshoot over the whole contact, impact included. The impact at the approach speed
    # v = 0.05 m/s peaks near v sqrt(k m) + c v = 1.4 N (below the command); the force reference
    # is a 1 s minimum-jerk ramp behind a first-order admittance loop (rate kp2 / D_a =
    # 40 / 18 = 2.2 /s) and a 40 ms observer, which do not overshoot: the peak above the held
    # mean (the bias is bounded above) stays small. 0.3 N (15 %); measured 0.10 N (peak 2.270 N).
    assert m["true_peak_force_n"] - m["force_mean_n"] < 0.3
    # the attitude is held square to the wall while pushing. What tilts it is the motor dead
    # band: a rotor commanded inside it (|u| < 0.05) gives nothing instead of up to 0.79 N on
    # the A2807's linear table, at up to 0.19 m of moment arm (M's torque rows): 0.15 N m,
    # 4.3 deg on the kp1 = 2 N m/rad spring at worst, for the moments a rotor crosses zero; the
    # tool's own moment is cancelled. 2 deg; measured 0.37 deg RMS, 1.06 deg at most.
    assert m["attitude_max_in_contact_deg"] < 2.0
    # the observer along the normal, over the hold: the same bias as above, of the opposite sign
    # (the estimate reads the thrust deficit as a pull off the wall), and no lag to speak of;
    # measured -0.141 N mean, 0.141 N RMS
    assert abs(m["estimate_mean_error_n"]) < 0.3 and m["estimate_rms_error_n"] < 0.3
    # the tip goes into the compliant surface by about F / k = 4 mm, never much more
    depth = _tip_depth(run.log, run.truth)
    assert np.nanmax(depth) == pytest.approx(2.0 / 500.0, abs=0.004)
    # the demo's report is the summary's and the truth's
    assert run.metrics["interaction"] == ia
    assert ia["contact_time_s"] == pytest.approx(m["contact_time_s"], abs=2 * STEP)
    assert np.all(run.log["force_ref_N"][np.isfinite(run.log["force_ref_N"])] <= 2.0 + 1e-9)


@pytest.fixture(scope="module")
def pressed_without_unmodelled_physics(tmp_path_factory):
    """The same flight with the physics the observer does not model switched off (the battery's
    sag, rotor and body drag, inflow, rotor inertia): what is left is what it models, the rigid
    body, the motor map and the rotors' 50 ms lag. The contact test above bounds what the rest
    costs, on the full physics."""
    tmp = tmp_path_factory.mktemp("contact_model")
    off = {"rotor_drag": False, "body_drag": False, "inflow": False, "rotor_inertia": False, "battery": False}
    path = _variant(tmp, lambda d: d["simulator"].update(physics=off))
    return fly_contact(path, str(tmp / "logs"))


def test_the_truth_says_the_estimate_is_the_contact_wrench_through_its_low_pass(pressed_without_unmodelled_physics):
    """Over the whole flight in the air (the ground's force is external too, and its levelling
    torque is not in the truth), every component of the estimate is the true external wrench
    through 1/(1 + s/K): the residual after that filter is small next to the 2 N in play.
    Measured RMS: 0.070, 0.041, 0.081 N; 0.006, 0.003, 0.006 N m (on the full physics the
    force components carry the pack's sag, 0.57 N mean in body z, the torques stay at 6 mN m)."""
    run = pressed_without_unmodelled_physics
    assert run.code == 0 and run.metrics["force_mean_n"] == pytest.approx(2.0, abs=0.05)
    log, tr = run.log, aligned_truth(run.log, run.truth)
    flying = np.isin(log["mode"], [int(Mode.ACTIVE)]) & np.isfinite(log["ext_f_x_N"]) & (log["phase"] > 1)
    names = [f"ext_{q}_{a}_{u}" for q, u in (("tau", "Nm"), ("f", "N")) for a in "xyz"]
    t = log["t_s"]
    for name in names:
        true = tr[name]
        filt = np.zeros_like(true)  # the first-order filter of the truth, exact per step
        a = math.exp(-K * STEP)
        for k in range(1, len(true)):
            filt[k] = a * filt[k - 1] + (1.0 - a) * true[k - 1]
        err = (log[name] - filt)[flying]
        bound = 0.02 if name.startswith("ext_tau") else 0.1  # N m / N: 1 % of 2 N at 0.45 m, 5 % of 2 N
        assert np.sqrt(np.mean(err**2)) < bound, name
    assert t[flying].size > 10.0 / STEP


def test_losing_the_wall_mid_push_ends_in_a_stable_hover_without_a_lunge(tmp_path, pressed):
    # remove the wall 2.5 s into the hold of the flight above (lockstep: the same flight up to then)
    first = pressed.metrics["first_contact_t_s"]
    removal = first + 1.0 + 2.5  # ramp + 2.5 s of hold, simulated time = service time here
    path = _variant(tmp_path, lambda d: d["simulator"].update(events=[{"type": "surface_remove", "at": removal, "name": "wall"}]))
    run = fly_contact(path, str(tmp_path / "logs"))
    s = run.service.summary_data
    assert run.code == 0 and s["final_mode"] == "DONE", s["reason"]
    log, t = run.log, run.log["t_s"]
    at = np.argmax(t >= removal)
    # the premise: pushing with the full force when the wall went
    assert log["contact_state"][at - 1] == CONTACT and log["force_ref_N"][at - 1] == pytest.approx(2.0)
    ia = s["interaction"]
    assert ia["losses"] == 1 and ia["contacts"] == 1
    lost = np.flatnonzero(log["contact_state"] == LOST)
    assert lost.size and t[lost[0]] > removal
    detect = t[lost[0]] - removal
    # detection: the estimate falls from 2 N below lost_n = 0.4 N in ln(2/0.4)/K = 64 ms, then
    # lost_s = 40 ms of confirmation: about 0.1 s; allow 0.2 s (the truth force falls at once)
    assert 0.05 < detect < 0.2
    # No lunge: until detection the 2 N feed-forward accelerates the vehicle at 2/1.5 m/s^2,
    # 7 mm in 0.1 s, then the retreat brakes it. The tip's travel past where the wall was:
    depth = _tip_depth(log, run.truth)
    after = t >= removal
    lunge = np.nanmax(depth[after]) - depth[at - 1]
    assert lunge < 0.05  # measured about 0.02 m
    # then a hover at the stand-off pose (the last free-flight pose), still. Within 6 cm: the
    # controller has no integrator, and each rotor commanded inside the motor dead band misses
    # up to 0.79 N (2 cm on kp2 = 40 N/m), the pack's sag 0.6 N (1.5 cm); measured 4.6 cm
    # (3.6 cm short of the wall, 2.6 cm low), 1.2 cm before the approach
    H0 = np.eye(4)  # the take-off point is the simulator's origin
    stand = contact_poses(WALL_POINT, N_WALL, (0.0, math.radians(-30.0), 0.0), 0.15, TIP)
    settle = (t >= removal + 1.5 + 1.0) & (t <= removal + 1.5 + 2.5)
    p = np.stack([log["p_n_m"], log["p_e_m"], log["p_d_m"]], axis=1)[settle]
    assert np.max(np.linalg.norm(p - (H0[:3, 3] + stand[:3, 3]), axis=1)) < 0.06
    speed = np.linalg.norm(np.stack([log[f"v_{a}_m_s"] for a in "xyz"], axis=1)[settle], axis=1)
    assert np.max(speed) < 0.02
    assert np.all(log["contact_state"][settle] == LOST) and np.all(np.isnan(log["force_ref_N"][settle]) | (log["force_ref_N"][settle] == 0.0))


def _hover_with_a_force_step(data, t_step, force, noise=None):
    data["mission"]["trajectory"] = {"type": "hover", "duration_s": 8.0 if noise is None else 4.0}
    data["simulator"]["surfaces"] = []
    if noise is None:
        data["simulator"]["events"] = [{"type": "wrench", "at": t_step, "force": [float(x) for x in force], "frame": "world", "duration": 4.0}]
    else:
        data["simulator"]["faults"] = {"noise": {"velocity": noise}}


def test_the_estimate_follows_a_step_of_external_force_with_its_time_constant(tmp_path):
    """A 1.8 N world-frame force step (wind gust, a push) in hover: the estimate reaches 63 % of
    it one time constant 1/K = 40 ms after the step, plus the loop's own delay (the state a tick
    sees is one step old), and settles on it."""
    F = np.array([0.0, 1.5, -1.0])
    t_step = 8.0
    path = _variant(tmp_path, lambda d: _hover_with_a_force_step(d, t_step, F))
    run = fly_contact(path, str(tmp_path / "logs"))
    assert run.code == 0 and run.service.summary_data["final_mode"] == "DONE"
    log, tr = run.log, aligned_truth(run.log, run.truth)
    t = log["t_s"]
    R = np.stack([log[f"q_{a}"] for a in "wxyz"], axis=1)  # level hover: body axes are NED's to < 0.1 deg
    f_est = np.stack([log[f"ext_f_{a}_N"] for a in "xyz"], axis=1)
    f_true = np.stack([tr[f"ext_f_{a}_N"] for a in "xyz"], axis=1)
    assert np.max(np.abs(R[(t > 6.0) & (t < 14.0), 0])) == pytest.approx(1.0, abs=1e-5)
    airborne = log["phase"] == 2  # the hover (the ground's force is external too, before and after)
    on = np.flatnonzero(airborne & (np.linalg.norm(f_true, axis=1) > 0.0))
    t0 = t[on[0]] - STEP  # the first row whose truth has it; it began during the step before
    before = airborne & (t > t0 - 2.0) & (t < t0)
    assert before.sum() > 1.5 / STEP
    # In hover the estimate is a bias: the pack's sag (V = V_oc - I R, thrust ~ V^2) leaves
    # about 4 % of the hover thrust short (0.59 N), which reads as a downward force (body z, the
    # hover is level), growing as the charge drains; measured 0.61 -> 0.64 N over the 2 s.
    # Its straight-line trend over those 2 s is taken off what follows.
    assert np.max(np.abs(f_est[before][:, :2])) < 0.05
    assert 0.3 < np.mean(f_est[before][:, 2]) < 1.0
    trend = np.polyfit(t[before], f_est[before], 1)  # per axis: slope, intercept
    f_est = f_est - (np.outer(t, trend[0]) + trend[1])
    frac = (f_est @ F) / (F @ F)
    k63 = np.argmax((t > t0) & (frac >= 1.0 - math.exp(-1.0)))
    delay = t[k63] - t0
    # 1/K plus between one and three control periods (the telemetry sample a tick uses, the
    # command's step, the tick grid); measured 0.044 s
    assert 1.0 / K <= delay <= 1.0 / K + 3 * STEP + 1e-9
    settled = (t > t0 + 5.0 / K) & (t < t0 + 3.9)
    err = f_est[settled] - f_true[settled]
    # Settled on the step less the hover bias's trend. What is left is the sag's change: the
    # step lifts 1 N of the weight off the rotors, and the deficit d ~ T x 2 R I / V with the
    # current I ~ T^1.5 grows as T^2.5, so it falls by 2.5 x 1 / 14.7 x 0.6 N = 0.10 N (read as
    # an upward change, body -z). 0.15 N; measured -0.089 N (z), 0.032 N (y).
    assert np.max(np.abs(err.mean(axis=0))) < 0.15 and np.max(np.sqrt((err**2).mean(axis=0))) < 0.15
    run.metrics.update(step_delay_s=delay, step_error_n=float(np.max(np.abs(err.mean(axis=0)))))


def test_the_estimate_noise_is_the_velocity_noise_times_K_m(tmp_path):
    """White velocity noise sigma reaches the estimate as K m sigma (the momentum m V enters the
    residual directly, scaled by K; the integral feedback only adds its low-passed past), so the
    bandwidth trades delay against noise: at K = 25 rad/s and 5 mm/s, 0.19 N per axis."""
    sigma = 0.005
    path = _variant(tmp_path, lambda d: _hover_with_a_force_step(d, 0.0, (0, 0, 0), noise=sigma))
    run = fly_contact(path, str(tmp_path / "logs"))
    assert run.code == 0
    log = run.log
    t = log["t_s"]
    hover = (log["phase"] == 2) & (t > t[np.argmax(log["phase"] == 2)] + 1.0)
    f = np.stack([log[f"ext_f_{a}_N"] for a in "xyz"], axis=1)[hover]
    std = f.std(axis=0)
    expected = K * 1.5 * sigma
    assert np.all(std > 0.7 * expected) and np.all(std < 1.3 * expected), (std, expected)
