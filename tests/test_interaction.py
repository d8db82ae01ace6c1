"""The interaction core (hexa_offboard/interaction.py) and the simulator's contact (sim/vehicle.py):
plain function calls with explicit times. The flights are in tests/test_interaction_sitl.py."""

import math
import os

import numpy as np
import pytest

from hexa_offboard.airframe import load_airframe
from hexa_offboard.config import DEFAULTS
from hexa_offboard.dynamics import RigidBody, RigidBodyState
from hexa_offboard.errors import ConfigError
from hexa_offboard.interaction import APPROACH, CONTACT, FREE, LOST, RELEASE, ContactController, WrenchObserver, WrenchObserverNumpy
from hexa_offboard.se3 import rot_y
from sim.config import config_from_data
from sim.vehicle import GRAVITY_NED, V_STICK, Vehicle

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
AIRFRAME = os.path.join(ROOT, "config", "airframes", "tilted_hex_1p5kg.yaml")


@pytest.fixture(scope="module")
def airframe():
    return load_airframe(AIRFRAME)


def hover_thrusts(airframe):
    """The least-norm thrusts that hold the weight at level attitude (body FRD: f = [0, 0, -m g])."""
    W = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -airframe.mass * GRAVITY_NED[2]])
    return np.linalg.pinv(airframe.effectiveness) @ W


# ------------------------------------------------------------------------------ the observer


def _fly_observer(airframe, K, W_ext, t_step, T=1.0, tau_m=0.02, omega0=(0.0, 0.0, 0.0), thrust_wobble=0.0):
    """RigidBody at 1 kHz with the motors' lag; the observer sampled at 250 Hz with the commands
    changing at each sample. W_ext = [tau (body); f (world)] from t_step on: the observer's
    momenta are body angular and world linear, so these are the components it low-passes.
    Returns t and the estimates [tau (body); f (world)]."""
    body = RigidBody(airframe.mass, airframe.inertia, GRAVITY_NED)
    M = np.array(airframe.effectiveness)
    obs = WrenchObserver(airframe.mass, airframe.inertia, GRAVITY_NED, M, K, tau_m)
    x = RigidBodyState(np.eye(3), np.zeros(3), np.array(omega0, dtype=float), np.zeros(3)).flat()
    cmd = hover_thrusts(airframe)
    lam = cmd.copy()  # the motors already spinning at hover
    obs.command(cmd)
    h, t = 1e-3, 0.0
    ts, est = [], []
    rng = np.random.default_rng(3)
    for k in range(int(round(T / h))):
        if k % 4 == 0:  # a 250 Hz control tick: sample, estimate, command
            ts.append(t)
            est.append(np.concatenate([obs.update(t, x)[:3], obs.force_world]))
            cmd = hover_thrusts(airframe) + thrust_wobble * rng.standard_normal(airframe.n_rotors)
            obs.command(cmd)
        # the lag in continuous time: the step's mean thrust is the midpoint value to O(h^2)
        # (the simulator's own lag holds the end value over its 1 ms step: about h early)
        mid = cmd + (lam - cmd) * math.exp(-0.5 * h / tau_m) if tau_m > 0 else cmd
        lam = cmd + (lam - cmd) * math.exp(-h / tau_m) if tau_m > 0 else cmd.copy()
        w = M @ mid
        if t >= t_step - 1e-12:
            R = np.array(x[:9]).reshape(3, 3)
            w = w + np.concatenate([W_ext[:3], R.T @ np.asarray(W_ext[3:])])
        x = body.step_flat(x, tuple(w.tolist()), h)
        t += h
    return np.array(ts), np.array(est)


def test_the_observer_is_the_external_wrench_through_a_first_order_low_pass_even_while_tumbling(airframe):
    """dr/dt = K (W_e - r): after a step at t0 the estimate is W_e (1 - exp(-K (t - t0))), in every
    component (torque in body axes, force in world axes), with the body spinning (the gyroscopic term J omega x omega is in the model) and
    the commands changing every tick through the motor lag (modelled exactly between samples)."""
    K = 25.0
    W = np.array([0.08, -0.05, 0.06, 1.0, -0.6, 0.8])
    t0 = 0.3
    t, r = _fly_observer(airframe, K, W, t0, omega0=(0.6, -0.4, 1.0), thrust_wobble=0.3)
    before = t < t0
    assert np.max(np.abs(r[before])) < 2e-3  # no wrench, no estimate (to the model's exactness)
    after = t >= t0 + 1e-9
    expected = W[None, :] * (1.0 - np.exp(-K * (t[after] - t0)))[:, None]
    # the 1 kHz physics against a 250 Hz observer: the step lands inside a sample interval and the
    # command changes every 4 ms, so allow 3 % of the step plus 2 mN / 2 mN m of discretisation
    assert np.all(np.abs(r[after] - expected) <= 0.03 * np.abs(W)[None, :] + 2e-3)
    settled = t >= t0 + 5.0 / K
    assert np.all(np.abs(r[settled] - W) <= 0.01 * np.abs(W) + 2e-3)


def test_the_observer_delay_is_one_over_its_bandwidth(airframe):
    """The 63 % point of a force step comes 1/K after it, within a control period (4 ms)."""
    for K in (10.0, 25.0, 50.0):
        W = np.array([0.0, 0.0, 0.0, 0.0, 2.0, 0.0])
        t, r = _fly_observer(airframe, K, W, 0.2, T=0.2 + 8.0 / K)
        i = np.argmax(r[:, 4] >= (1.0 - math.exp(-1.0)) * 2.0)
        assert abs((t[i] - 0.2) - 1.0 / K) <= 0.004 + 1e-9, K


def test_without_the_motor_lag_model_the_observer_reads_the_lag_as_a_disturbance(airframe):
    """Why the observer models the motors: commanded and applied thrust differ for tau_m after each
    command change; unmodelled, that difference shows up as a fake external wrench."""
    common = dict(W_ext=np.zeros(6), t_step=10.0, T=0.6, thrust_wobble=0.5)
    body = RigidBody(airframe.mass, airframe.inertia, GRAVITY_NED)
    _, with_lag = _fly_observer(airframe, 25.0, **common)
    # the same flight, the observer told there is no lag (a separate instance, same physics)
    M = np.array(airframe.effectiveness)
    obs = WrenchObserver(airframe.mass, airframe.inertia, GRAVITY_NED, M, 25.0, 0.0)
    x = RigidBodyState.at_rest().flat()
    cmd = hover_thrusts(airframe)
    lam = cmd.copy()
    obs.command(cmd)
    rng = np.random.default_rng(3)
    wrong = []
    for k in range(600):
        if k % 4 == 0:
            wrong.append(np.array(obs.update(k * 1e-3, x)))
            cmd = hover_thrusts(airframe) + 0.5 * rng.standard_normal(airframe.n_rotors)
            obs.command(cmd)
        mid = cmd + (lam - cmd) * math.exp(-0.5e-3 / 0.02)
        lam = cmd + (lam - cmd) * math.exp(-1e-3 / 0.02)
        x = body.step_flat(x, tuple((M @ mid).tolist()), 1e-3)
    late = slice(40, None)  # after the first thrust build-up
    assert np.max(np.abs(with_lag[late])) < 0.02
    assert np.max(np.abs(np.array(wrong)[late])) > 10 * np.max(np.abs(with_lag[late]))


def test_the_fast_observer_is_its_numpy_oracle_to_rounding(airframe):
    """The scalar observer the service runs against the numpy one, on a random tumbling flight
    with a non-diagonal inertia and irregular sample intervals."""
    rng = np.random.default_rng(11)
    J = np.array([[0.021, 0.001, -0.002], [0.001, 0.023, 0.0005], [-0.002, 0.0005, 0.038]])
    a = WrenchObserver(airframe.mass, J, GRAVITY_NED, airframe.effectiveness, 25.0, 0.02)
    b = WrenchObserverNumpy(airframe.mass, J, GRAVITY_NED, airframe.effectiveness, 25.0, 0.02)
    t = 0.0
    from hexa_offboard.se3 import exp_so3

    for _ in range(300):
        R = exp_so3(rng.normal(size=3))
        x = (*R.ravel().tolist(), *rng.normal(size=3).tolist(), *rng.normal(size=3).tolist(), *rng.normal(size=3).tolist())
        ra, rb = np.array(a.update(t, x)), b.update(t, x)
        assert np.allclose(ra, rb, rtol=1e-12, atol=1e-9) and np.allclose(a.force_world, b.force_world, rtol=1e-12, atol=1e-9)
        cmd = rng.normal(2.0, 1.0, size=airframe.n_rotors)
        a.command(cmd)
        b.command(cmd)
        t += rng.uniform(0.002, 0.006)
    assert np.max(np.abs(ra)) > 1.0  # the comparison saw large numbers, not zeros


def test_the_observer_refuses_bad_samples_and_keeps_its_estimate(airframe):
    obs = WrenchObserver(airframe.mass, airframe.inertia, GRAVITY_NED, airframe.effectiveness, 25.0, 0.02)
    x = RigidBodyState.at_rest().flat()
    obs.update(0.0, x)
    bad = list(x)
    bad[15] = math.nan
    obs.update(0.004, bad)
    obs.command([math.inf] * airframe.n_rotors)
    assert obs.rejected == 2 and np.all(np.isfinite(obs.r_body))
    with pytest.raises(ValueError, match="bandwidth"):
        WrenchObserver(airframe.mass, airframe.inertia, GRAVITY_NED, airframe.effectiveness, 0.0)


# ------------------------------------------------------------------------------ the force layer


class Gains:
    """control.interaction's defaults (config.DEFAULTS), as the record has them."""

    def __init__(self, **over):
        for k, v in DEFAULTS.items():
            if k.startswith("control.interaction."):
                setattr(self, k.rsplit(".", 1)[1], v)
        for k, v in over.items():
            setattr(self, k, v)


N_WALL = np.array([-math.cos(math.radians(30)), 0.0, -math.sin(math.radians(30))])


def _hover_ref(p=(0.0, 0.0, -1.5)):
    R = rot_y(math.radians(-30))
    return (*R.ravel().tolist(), *p, *([0.0] * 12))


def test_the_force_layer_approaches_detects_ramps_holds_releases_and_retreats():
    g = Gains(detect_s=0.02, force_ramp_s=1.0, retreat_s=1.0)
    cc = ContactController(g, N_WALL, 2.0, hold_s=2.0)
    r = _hover_ref()
    x = r[:12] + (0.0,) * 6
    dt, t = 0.004, 0.0
    cc.begin(t)
    assert cc.state == APPROACH
    for _ in range(50):  # 0.2 s of approach, nothing felt: the reference moves along -n
        t += dt
        r2, w = cc.shape(t, dt, x, r, np.zeros(3), np.zeros(3))
        assert w is None
    moved = np.array(r2[9:12]) - np.array(r[9:12])
    assert np.allclose(moved, -g.approach_speed_m_s * 0.2 * N_WALL, atol=1e-9)
    assert np.allclose(np.array(r2[15:18]), rot_y(math.radians(-30)).T @ (-g.approach_speed_m_s * N_WALL))  # v_D feed-forward
    # the surface pushes back along n: contact after detect_s
    F = 1.0 * N_WALL
    for _ in range(6):
        t += dt
        cc.shape(t, dt, x, r, F, np.zeros(3))
    assert cc.state == CONTACT and cc.contacts == 1
    # the force reference ramps from detect_n to the command; the feed-forward pushes along -n
    # in body axes, and the estimated torque is cancelled (clipped to the torque limit)
    tau_hat = np.array([0.0, 3.0, 0.0])  # above the 1.5 N m default limit
    for _ in range(int(1.0 / dt) + 2):
        t += dt
        _, w = cc.shape(t, dt, x, r, 2.0 * N_WALL, tau_hat)
    assert cc.force_ref == pytest.approx(2.0)
    R = rot_y(math.radians(-30))
    assert np.allclose(w[3:], R.T @ (-2.0 * N_WALL)) and np.allclose(w[:3], [0.0, -g.torque_limit_nm, 0.0])
    # admittance: an estimate above the reference moves the reference out (+n) at (F - F_d) / D_a
    o = cc.offset
    t += dt
    cc.shape(t, dt, x, r, 2.2 * N_WALL, np.zeros(3))
    assert cc.offset - o == pytest.approx(dt * 0.2 / g.admittance_damping_n_s_m)
    t += dt  # and no faster than the approach speed
    cc.shape(t, dt, x, r, 20.0 * N_WALL, np.zeros(3))
    assert cc.offset_rate == g.approach_speed_m_s
    # hold_s after the ramp: release (force down over the ramp), then retreat to offset 0
    while cc.state == CONTACT:
        t += dt
        cc.shape(t, dt, x, r, cc.force_ref * N_WALL, np.zeros(3))
    assert cc.state == RELEASE and cc.contact_time == pytest.approx(1.0 + 2.0, abs=dt)  # ramp + hold
    while cc.state != FREE:
        t += dt
        r2, w = cc.shape(t, dt, x, r, cc.force_ref * N_WALL, np.zeros(3))
    assert cc.offset == 0.0 and tuple(r2) == tuple(r) and w is None and cc.losses == 0


def test_losing_the_surface_drops_the_feed_forward_at_once_and_retreats_to_the_stand_off_pose():
    g = Gains(detect_s=0.0, force_ramp_s=0.2, lost_s=0.04, retreat_s=1.0)
    cc = ContactController(g, N_WALL, 2.0, hold_s=10.0)
    r = _hover_ref()
    x = r[:12] + (0.0,) * 6
    dt, t = 0.004, 0.0
    cc.begin(t)
    for _ in range(60):
        t += dt
        cc.shape(t, dt, x, r, (0.0 if cc.offset > -0.01 else 2.0) * N_WALL, np.zeros(3))
    assert cc.state == CONTACT
    for _ in range(100):
        t += dt
        _, w = cc.shape(t, dt, x, r, 2.0 * N_WALL, np.zeros(3))
    assert w is not None
    off = cc.offset
    ticks = 0
    while cc.state == CONTACT:  # the surface is gone: the estimate falls to zero
        t += dt
        ticks += 1
        _, w = cc.shape(t, dt, x, r, np.zeros(3), np.zeros(3))
    assert cc.state == LOST and cc.losses == 1 and w is None
    assert ticks == pytest.approx(g.lost_s / dt, abs=1.01)
    # the reference goes back from where it was to offset 0 (never further in), then stays
    offsets = []
    for _ in range(int(1.5 / dt)):
        t += dt
        r2, w = cc.shape(t, dt, x, r, np.zeros(3), np.zeros(3))
        offsets.append(cc.offset)
        assert w is None
    # while the loss is being confirmed the admittance may creep in, at most approach speed x lost_s
    assert min(offsets) >= off - g.approach_speed_m_s * (g.lost_s + dt) - 1e-12
    assert np.all(np.diff(offsets) >= -1e-15) and offsets[-1] == 0.0 and cc.state == LOST
    assert tuple(r2) == tuple(r)


def test_an_interrupted_mission_lets_go_at_once_and_retreats_within_the_retreat_time():
    g = Gains(detect_s=0.0, force_ramp_s=0.2, retreat_s=1.0)
    cc = ContactController(g, N_WALL, 2.0, hold_s=10.0)
    r = _hover_ref()
    x = r[:12] + (0.0,) * 6
    t, dt = 0.0, 0.004
    cc.begin(t)
    while cc.state != CONTACT or cc.force_ref < 2.0:
        t += dt
        cc.shape(t, dt, x, r, (0.0 if cc.offset > -0.01 else cc.force_ref + 1.0) * N_WALL, np.zeros(3))
    cc.abort(t)
    t += dt
    _, w = cc.shape(t, dt, x, r, 2.0 * N_WALL, np.zeros(3))
    assert w is None and cc.force_ref == 0.0  # no ramp down: the push ends on this tick
    t_end = t + g.retreat_s
    while t < t_end + dt:
        t += dt
        cc.shape(t, dt, x, r, np.zeros(3), np.zeros(3))
    assert cc.state == FREE and cc.offset == 0.0 and cc.losses == 0


def test_an_approach_that_finds_nothing_gives_up_after_max_travel():
    g = Gains(max_travel_m=0.05, approach_speed_m_s=0.05, retreat_s=0.5)
    cc = ContactController(g, N_WALL, 2.0, hold_s=1.0)
    r = _hover_ref()
    x = r[:12] + (0.0,) * 6
    t, dt = 0.0, 0.004
    cc.begin(t)
    for _ in range(int(2.0 / dt)):
        t += dt
        cc.shape(t, dt, x, r, np.zeros(3), np.zeros(3))
    assert cc.no_contact == 1 and cc.state == FREE and cc.offset == 0.0


# ------------------------------------------------------------------------------ the simulator's contact


def _vehicle_at(airframe, p, R=None, v_world=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0), surfaces=None, tip=(0.45, 0.0, 0.0), events=()):
    from sim.config import Surface

    if surfaces is None:
        surfaces = (Surface("wall", (1.0, 0.0, -1.5), tuple(N_WALL.tolist()), 500.0, 25.0, 0.3),)
    veh = Vehicle(airframe, 0.0, 0.6, events, surfaces=surfaces, tool_tip=tip)
    R = np.eye(3) if R is None else R
    veh.x = (*R.ravel().tolist(), *p, *omega, *(R.T @ np.array(v_world)).tolist())
    veh.landed = False
    return veh


def test_a_penetrating_tip_is_pushed_out_along_the_normal_with_the_spring_force_and_its_moment(airframe):
    R = rot_y(math.radians(-30))  # the tool (body x) along -n
    tip = np.array([0.45, 0.0, 0.0])
    d = 0.004  # m into the surface
    p_tip = np.array([1.0, 0.0, -1.5]) - d * N_WALL
    veh = _vehicle_at(airframe, tuple((p_tip - R @ tip).tolist()), R)
    veh.step(0.001)
    F_world = R @ veh.contact_wrench[3:]
    assert np.allclose(F_world, 500.0 * d * N_WALL, atol=1e-9)  # k d, at rest: no damping, no friction
    assert np.allclose(veh.contact_wrench[:3], np.cross(tip, veh.contact_wrench[3:]), atol=1e-12)
    assert veh.in_contact and np.allclose(veh.external_wrench, veh.contact_wrench)


def test_with_the_full_physics_the_external_wrench_is_the_contact_and_not_the_rotors_aerodynamics(airframe):
    """On the airframe's whole physics (rotor lag on speed, inflow, rotor and body drag, rotor
    inertia, the battery), moving and with the rotors turning: the contact is added to the
    rotors' wrench, and external_wrench is the contact alone (drag and inflow are the rotors'
    and the body's own, not an external force the observer is judged against)."""
    from sim.config import Surface

    physics = config_from_data({"airframe": AIRFRAME}, "test", ROOT).physics
    assert physics.rotor_drag and physics.body_drag and physics.inflow and physics.battery
    R = rot_y(math.radians(-30))
    tip = np.array([0.45, 0.0, 0.0])
    p_tip = np.array([1.0, 0.0, -1.5]) - 0.004 * N_WALL
    wall = (Surface("wall", (1.0, 0.0, -1.5), tuple(N_WALL.tolist()), 500.0, 25.0, 0.3),)
    veh = Vehicle(airframe, 0.05, 0.6, (), physics, surfaces=wall, tool_tip=tuple(tip))
    veh.x = (*R.ravel().tolist(), *(p_tip - R @ tip).tolist(), 0.1, 0.0, 0.0, *(R.T @ np.array([0.5, 0.2, 0.0])).tolist())
    veh.landed = False
    veh.set_commands([0.3] * 6)
    for _ in range(3):
        veh.step(0.001)
        assert veh.in_contact and np.allclose(veh.external_wrench, veh.contact_wrench, atol=1e-12)


def test_the_surface_never_pulls_and_friction_opposes_sliding_at_mu_times_the_normal_force(airframe):
    R = rot_y(math.radians(-30))
    tip = np.array([0.45, 0.0, 0.0])
    p_tip = np.array([1.0, 0.0, -1.5]) - 0.002 * N_WALL
    p = tuple((p_tip - R @ tip).tolist())
    # leaving fast (0.2 m/s along +n): k d - c v = 1 - 5 < 0: no force at all, not a pull
    veh = _vehicle_at(airframe, p, R, v_world=tuple((0.2 * N_WALL).tolist()))
    veh.step(0.001)
    assert not veh.contact_wrench.any() and not veh.in_contact
    # sliding along the surface (east, tangential) faster than V_STICK
    veh = _vehicle_at(airframe, p, R, v_world=(0.0, 10 * V_STICK, 0.0))
    veh.step(0.001)
    F = R @ veh.contact_wrench[3:]
    fn = F @ N_WALL
    ft = F - fn * N_WALL
    assert fn == pytest.approx(500.0 * 0.002, rel=1e-6)
    assert np.allclose(ft, [0.0, -0.3 * fn, 0.0], atol=1e-9)
    # away from the surface: nothing
    veh = _vehicle_at(airframe, (0.0, 0.0, -1.5), R)
    veh.step(0.001)
    assert not veh.contact_wrench.any()


def _cfg(events, surfaces=None):
    data = {
        "airframe": AIRFRAME,
        "tool_tip": [0.45, 0, 0],
        "surfaces": surfaces if surfaces is not None else [{"name": "wall", "point": [1.0, 0, -1.5], "normal": N_WALL.tolist(), "stiffness": 500, "damping": 25, "friction": 0.3}],
        "events": events,
    }
    return config_from_data(data, "test.yaml", ROOT)


def test_events_add_move_and_remove_surfaces(airframe):
    cfg = _cfg([
        {"type": "surface_move", "at": 0.01, "name": "wall", "point": [2.0, 0, -1.5], "normal": [-1, 0, 0]},
        {"type": "surface_add", "at": 0.02, "name": "floor2", "point": [0, 0, -0.5], "normal": [0, 0, -2], "stiffness": 1000},
        {"type": "surface_remove", "at": 0.03, "name": "wall"},
    ])
    veh = Vehicle(airframe, 0.0, 0.6, cfg.events, surfaces=cfg.surfaces, tool_tip=cfg.tool_tip)
    veh.x = RigidBodyState.at_rest(p=[0.0, 0.0, -1.5]).flat()
    veh.landed = False
    while veh.time < 0.015:
        veh.step(0.001)
    assert veh.surfaces["wall"].point == (2.0, 0.0, -1.5) and veh.surfaces["wall"].normal == (-1.0, 0.0, 0.0)
    assert veh.surfaces["wall"].stiffness == 500.0  # a move keeps the material
    while veh.time < 0.035:
        veh.step(0.001)
    assert set(veh.surfaces) == {"floor2"} and veh.surfaces["floor2"].normal == (0.0, 0.0, -1.0)


@pytest.mark.parametrize("surfaces, events, match", [
    (None, [{"type": "surface_remove", "at": 1, "name": "door"}], "no surface named 'door'"),
    (None, [{"type": "surface_remove", "at": 1, "name": "wall"}, {"type": "surface_move", "at": 2, "name": "wall", "point": [0, 0, 0], "normal": [1, 0, 0]}], "surface_move at 2 s: no surface"),
    (None, [{"type": "surface_add", "at": 1, "name": "wall", "point": [0, 0, 0], "normal": [1, 0, 0], "stiffness": 100}], "already exists"),
    ([{"name": "w", "point": [1, 0, 0], "normal": [0, 0, 0], "stiffness": 100}], [], "non-zero"),
    ([{"name": "w", "point": [1, 0, 0], "normal": [1, 0, 0], "stiffness": -5}], [], "stiffness"),
    ([{"name": "w", "point": [1, 0, 0], "normal": [1, 0, 0], "stiffness": 5}, {"name": "w", "point": [2, 0, 0], "normal": [1, 0, 0], "stiffness": 5}], [], "two surfaces"),
])
def test_bad_surfaces_and_surface_events_are_refused_naming_the_key(surfaces, events, match):
    with pytest.raises(ConfigError, match=match):
        _cfg(events, surfaces)


# ------------------------------------------------------------------------------ the deployment


def _contact_deployment(tmp_path, change):
    import yaml

    from hexa_offboard.config import load_deployment

    with open(os.path.join(ROOT, "config", "contact_sitl.yaml"), encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    data["airframe"] = AIRFRAME
    change(data)
    path = tmp_path / "d.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_deployment(str(path))


def test_the_bundled_contact_deployment_reads_and_its_mission_plans_the_stand_off_pose(tmp_path):
    from hexa_offboard.mission import Mission

    dep = _contact_deployment(tmp_path, lambda d: None)
    m = Mission(dep.mission, interaction=dep.control.interaction)
    m.start(0.0, np.eye(4))
    t_contact = dep.mission.takeoff_duration_s + dep.mission.trajectory.transit_s
    assert m.phase(t_contact - 0.1) == "approach" and m.phase(t_contact + 0.1) == "contact"
    r = m.reference_flat(t_contact + 1.0)
    R = np.array(r[:9]).reshape(3, 3)
    tip = np.array(r[9:12]) + R @ np.array(dep.control.interaction.tool_tip_m)
    # the tool tip stand-off m out of the wall along its normal, the tool square to the wall
    assert (tip - np.array([2.0, 0.0, -1.5])) @ N_WALL == pytest.approx(0.15, abs=1e-9)
    assert np.allclose(R[:, 0], -N_WALL, atol=1e-7)
    assert m.phase(t_contact + m.contact_budget_s + 0.1) == "retract"


@pytest.mark.parametrize("change, match", [
    (lambda d: d["control"].update(output="attitude_thrust"), "a contact mission flies control.output: motors"),
    (lambda d: d["mission"]["trajectory"].update(surface_normal=[0, 0, 1]), "points down"),
    (lambda d: d["mission"]["trajectory"].update(surface_normal=[0, 0, 0]), "non-zero"),
    (lambda d: d["mission"]["trajectory"].update(surface_point_m=[2.0, 0.0, 0.1]), "stand-off pose is"),
])
def test_contact_missions_the_service_cannot_fly_are_refused_with_the_reason(tmp_path, change, match):
    with pytest.raises(ConfigError, match=match):
        _contact_deployment(tmp_path, change)


def test_surface_events_on_the_command_line_are_checked_against_the_file(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "s.yaml"
    import yaml

    path.write_text(yaml.safe_dump({"airframe": AIRFRAME, "tool_tip": [0.45, 0, 0], "surfaces": [{"name": "wall", "point": [2, 0, -1.5], "normal": [-1, 0, 0], "stiffness": 500}]}))
    p = subprocess.run([sys.executable, "-m", "sim", "--config", str(path), "--event", "type=surface_remove at=3 name=door", "--duration", "0.1"],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert p.returncode == 2 and "no surface named 'door'" in p.stderr and "Traceback" not in p.stderr
