"""The mission reference: where it starts and ends, no jumps, and H_D, T_D, dT_D consistent."""

import math

import numpy as np
import pytest

from hexa_offboard.config import MissionConfig, TrajectoryConfig, Waypoint
from hexa_offboard.mission import F_ZUP_TO_NED, Mission, WarpedClock
from hexa_offboard.se3 import log_so3, make_pose, rot_x, rot_z
from hexa_offboard.trajectory import PaperTrajectory

DT = 1e-3


def mission_cfg(trajectory, height=1.5, takeoff_s=3.0):
    return MissionConfig(height, takeoff_s, trajectory, stop_s=1.5, level_s=2.0, land_speed_m_s=0.5, sink_m=0.1, settle_s=1.0, touchdown_tolerance_m=0.08)


PAPER = TrajectoryConfig("paper", 16.0, 2.0, 1.0, 0.5, 1.0)
HOME = make_pose(rot_z(0.7) @ rot_x(0.03), [2.0, -1.0, 0.0])  # parked with a slight tilt


def samples(m, t0, t1, dt=DT):
    ts = np.arange(t0, t1, dt)
    return ts, np.array([m.reference_flat(t) for t in ts])


def assert_consistent(ts, S, tol):
    """Finite differences: d(xi)/dt = R v, (R^T dR/dt)^v = omega, dT/dt = twist_dot."""
    dt = ts[1] - ts[0]
    R = S[:, :9].reshape(-1, 3, 3)
    xi = S[:, 9:12]
    T, dT = S[:, 12:18], S[:, 18:24]
    dxi = (xi[2:] - xi[:-2]) / (2 * dt)
    v_world = np.einsum("kij,kj->ki", R[1:-1], T[1:-1, 3:])
    np.testing.assert_allclose(dxi, v_world, atol=tol)
    omega = np.array([log_so3(R[k].T @ R[k + 2]) / (2 * dt) for k in range(len(ts) - 2)])
    np.testing.assert_allclose(omega, T[1:-1, :3], atol=tol)
    np.testing.assert_allclose((T[2:] - T[:-2]) / (2 * dt), dT[1:-1], atol=50 * tol)


def test_take_off_starts_at_the_measured_pose_and_reaches_the_start_pose_level():
    m = Mission(mission_cfg(PAPER))
    m.start(10.0, HOME)
    first = np.array(m.reference_flat(10.0))
    np.testing.assert_allclose(first[:9].reshape(3, 3), HOME[:3, :3], atol=1e-12)
    np.testing.assert_allclose(first[9:12], HOME[:3, 3], atol=1e-12)
    np.testing.assert_allclose(first[12:], 0.0, atol=1e-12)  # at rest
    top = np.array(m.reference_flat(13.0))
    np.testing.assert_allclose(top[9:12], HOME[:3, 3] + [0, 0, -1.5], atol=1e-12)
    np.testing.assert_allclose(top[:9].reshape(3, 3), rot_z(0.7), atol=1e-12)  # level, heading kept
    np.testing.assert_allclose(top[12:], 0.0, atol=1e-12)


def test_the_paper_trajectory_starts_at_rest_without_a_jump_and_is_consistent():
    m = Mission(mission_cfg(PAPER))
    m.start(0.0, HOME)
    ts, S = samples(m, 2.0, 7.0)
    speed = np.linalg.norm(S[:, 12:18], axis=1)
    k3 = np.searchsorted(ts, 3.0)
    assert speed[k3] < 1e-9  # the junction take-off -> trajectory is at rest
    assert np.max(np.abs(np.diff(S[:, 12:18], axis=0))) < 0.01  # no step in the twist anywhere
    assert speed[np.searchsorted(ts, 6.0)] > 0.4  # and the trajectory does move
    assert_consistent(ts, S, 2e-5)


def test_the_paper_trajectory_in_ned_is_the_papers_converted():
    m = Mission(mission_cfg(PAPER))
    home = make_pose(np.eye(3), [0.0, 0.0, 0.0])
    m.start(0.0, home)
    paper = PaperTrajectory(1.0, 0.5, 0.0)
    F = F_ZUP_TO_NED
    start = np.array([0.0, 0.0, -1.5])
    t_cruise = 3.0 + 2.0 + 4.0  # take-off, ramp, then 4 s at speed 1
    tau = 4.0 + 0.5 * 2.0  # the ramp covers half its length
    ours = np.array(m.reference_flat(t_cruise))
    theirs = np.array(paper.sample_flat(tau))
    x0 = np.array(paper.sample_flat(0.0)[9:12])
    np.testing.assert_allclose(ours[9:12], start + F @ (theirs[9:12] - x0), atol=1e-12)
    np.testing.assert_allclose(ours[:9].reshape(3, 3), F @ theirs[:9].reshape(3, 3) @ F, atol=1e-12)
    np.testing.assert_allclose(ours[12:15], F @ theirs[12:15], atol=1e-12)  # body twist, FRD
    np.testing.assert_allclose(ours[15:18], F @ theirs[15:18], atol=1e-12)


def test_warped_clock_is_smooth_and_covers_its_length():
    c = WarpedClock(10.0, 2.0)
    ts = np.linspace(-0.5, 10.5, 110001)
    v = np.array([c(t) for t in ts])
    np.testing.assert_allclose(np.gradient(v[:, 0], ts)[5:-5], v[5:-5, 1], atol=1e-6)
    np.testing.assert_allclose(np.gradient(v[:, 1], ts)[5:-5], v[5:-5, 2], atol=1e-4)
    assert v[0, 1] == 0.0 and v[-1, 1] == 0.0 and v[-1, 0] == pytest.approx(8.0)


@pytest.mark.parametrize("t_stop", [1.7, 6.3, 12.0])  # during take-off, the ramp, the cruise
def test_landing_from_anywhere_stops_smoothly_levels_and_descends(t_stop):
    m = Mission(mission_cfg(PAPER))
    m.start(0.0, HOME)
    before = np.array(m.reference_flat(t_stop))
    m.begin_landing(t_stop)
    after = np.array(m.reference_flat(t_stop))
    np.testing.assert_allclose(after[:18], before[:18], atol=1e-12)  # pose and twist continuous
    ts, S = samples(m, t_stop, t_stop + 20.0, dt=2e-3)
    assert np.max(np.abs(np.diff(S[:, 12:18], axis=0))) < 0.02
    assert_consistent(ts, S, 1e-4)
    end = S[-1]
    np.testing.assert_allclose(end[9:12][2], HOME[2, 3] + 0.1, atol=1e-12)  # sink_m below take-off
    R_end = end[:9].reshape(3, 3)
    np.testing.assert_allclose(R_end[:, 2], [0, 0, 1], atol=1e-12)  # level: body z down
    np.testing.assert_allclose(end[12:], 0.0, atol=1e-12)
    assert m.phase(t_stop + 20.0) == "on_ground"


def test_landing_complete_needs_the_descent_over_and_the_vehicle_settled():
    m = Mission(mission_cfg(TrajectoryConfig("hover", 2.0, 0, 0, 0, 0)))
    m.start(0.0, HOME)
    assert m.flight_complete(5.0) and not m.flight_complete(4.9)
    m.begin_landing(5.0)
    ground = HOME[:3, 3]
    assert not m.landing_complete(6.0, ground)  # the reference is still up
    t_end = m.t_start + m.descent_end
    assert not m.landing_complete(t_end + 0.1, ground + [0, 0, -0.5])  # vehicle still in the air
    assert not m.landing_complete(t_end + 0.2, ground)
    assert m.landing_complete(t_end + 1.3, ground)  # settle_s = 1 on the ground


def test_waypoints_are_reached_with_their_attitude():
    wps = (
        Waypoint((1.0, 0.0, -1.5), (0.0, 0.0, math.pi / 2), 3.0, 1.0),
        Waypoint((1.0, 1.0, -2.0), (math.radians(30), 0.0, 0.0), 3.0, 1.0),
    )
    m = Mission(mission_cfg(TrajectoryConfig("waypoints", 0, 0, 0, 0, 0, wps)))
    m.start(0.0, HOME)
    for t_reach, wp in ((6.0, wps[0]), (10.0, wps[1])):
        f = np.array(m.reference_flat(t_reach + 0.5))
        np.testing.assert_allclose(f[9:12], HOME[:3, 3] + wp.position, atol=1e-12)
        roll, _, yaw = wp.attitude
        np.testing.assert_allclose(f[:9].reshape(3, 3), rot_z(yaw) @ rot_x(roll), atol=1e-12)
    assert m.flight_complete(11.0)
    ts, S = samples(m, 0.0, 11.0, dt=2e-3)
    assert_consistent(ts, S, 1e-4)
