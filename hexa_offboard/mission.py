"""The mission: take off to the start pose, fly the trajectory, land; a C2 reference throughout.

All poses are in world NED, body FRD. The mission frame has its origin at the take-off point
(the measured pose when the service took over) and keeps its heading; waypoint positions are NED
offsets from it, their attitudes absolute NED.

    takeoff     PoseTransition from the measured pose to the start pose (height_m above)
    trajectory  hover for duration_s | the paper's reference | waypoints with attitude
    hold        at the last pose, at rest
    stopping    (landing or failsafe) the mission clock slows smoothly to a stop: every phase
                can be interrupted without a jump in the reference
    leveling    PoseTransition to a level attitude, heading kept
    descending  PoseTransition down to sink_m below the take-off point at land speed_m_s
    on_ground   landing complete once the vehicle has been within touchdown_tolerance_m of the
                take-off height for settle_s

The paper's trajectory (Section V) is converted from its z-up frame to NED (a rotation by pi
about x, for the world and the body frame alike). It starts with velocity r_d w_d and angular
acceleration sin(0) = 0, so it is entered through a time warp: its clock tau(t) speeds up from 0
to 1 over ramp_s with a quintic speed profile (and slows down the same way at the end), so the
reference starts and ends at rest and stays C2. The warp of a reference is exact:
T(t) = tau' T(tau), dT(t) = tau'' T(tau) + tau'^2 dT(tau).
"""

from __future__ import annotations

import math

import numpy as np

from hexa_offboard.control import Reference
from hexa_offboard.se3 import make_pose, rot_x, rot_y, rot_z
from hexa_offboard.trajectory import Hover, InFrame, PaperTrajectory, PoseTransition, Trajectory, min_jerk

F_ZUP_TO_NED = np.diag([1.0, -1.0, -1.0])
AIRBORNE_TAKEOFF_S = 1.0  # the take-off phase after the autopilot's own take-off: the last few cm
PAPER_AXIS = np.array([1.0, 2.0, 1.0])  # d(omega_D)/dt = sin(t) [1, 2, 1] (Section V)


def _ramp_integral(u: float) -> float:
    """Integral of min_jerk from 0 to u (u in [0, 1]): 2.5u^4 - 3u^5 + u^6."""
    u = min(max(u, 0.0), 1.0)
    u4 = u ** 4
    return u4 * (2.5 - 3.0 * u + u * u)


class WarpedClock:
    """tau(t) for a segment lasting `wall` s, entered and left through speed ramps of `ramp` s:
    the speed rises 0 -> 1 (quintic), stays 1, falls 1 -> 0. Each ramp covers ramp/2 of tau, so
    the segment covers wall - ramp of its own clock. Returns (tau, tau', tau'')."""

    def __init__(self, wall: float, ramp: float):
        if not 0.0 < 2.0 * ramp <= wall:
            raise ValueError(f"two ramps of {ramp} s do not fit in {wall} s")
        self.wall, self.ramp = wall, ramp
        self.length = wall - ramp

    def __call__(self, t: float) -> tuple[float, float, float]:
        T = self.ramp
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        if t < T:
            h, dh, _ = min_jerk(t / T)
            return T * _ramp_integral(t / T), h, dh / T
        t_down = self.wall - T
        if t <= t_down:
            return t - 0.5 * T, 1.0, 0.0
        if t < self.wall:
            u = (t - t_down) / T
            h, dh, _ = min_jerk(u)
            return t_down - 0.5 * T + T * (u - _ramp_integral(u)), 1.0 - h, -dh / T
        return self.length, 0.0, 0.0


def warp_flat(flat, dtau: float, ddtau: float) -> tuple:
    """A flat reference sampled at tau, re-timed: T -> tau' T, dT -> tau'' T + tau'^2 dT."""
    T = flat[12:18]
    dT = flat[18:24]
    d2 = dtau * dtau
    return (*flat[:12], *(dtau * x for x in T), *(ddtau * x + d2 * y for x, y in zip(T, dT)))


class Warped(Trajectory):
    """`inner` flown from tau = 0 for `wall` s from time t0, entered and left at rest."""

    def __init__(self, inner: Trajectory, t0: float, wall: float, ramp: float):
        self.inner, self.t0 = inner, t0
        self.clock = WarpedClock(wall, ramp)
        self.end = t0 + wall

    def sample_flat(self, t: float) -> tuple:
        tau, dtau, ddtau = self.clock(t - self.t0)
        return warp_flat(self.inner.sample_flat(tau), dtau, ddtau)


class Timeline(Trajectory):
    """Segments (start time, Trajectory); each holds from its start until the next begins."""

    def __init__(self, segments):
        self.segments = list(segments)
        self.names = []

    def add(self, t0: float, traj: Trajectory, name: str) -> None:
        self.segments.append((t0, traj))
        self.names.append(name)

    def index(self, t: float) -> int:
        i = 0
        for k, (t0, _) in enumerate(self.segments):
            if t >= t0:
                i = k
        return i

    def sample_flat(self, t: float) -> tuple:
        return self.segments[self.index(t)][1].sample_flat(t)


def level_pose_like(H) -> np.ndarray:
    """Same position, attitude level with the heading of H (yaw of its body x axis)."""
    R = H[:3, :3]
    yaw = math.atan2(R[1, 0], R[0, 0])
    return make_pose(rot_z(yaw), H[:3, 3])


def attitude_from_rpy(roll, pitch, yaw) -> np.ndarray:
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def _pose_of(flat) -> np.ndarray:
    H = np.eye(4)
    H[:3, :3] = np.array(flat[:9]).reshape(3, 3)
    H[:3, 3] = flat[9:12]
    return H


class Mission:
    """Built from a MissionConfig; `start(now, H_measured)` plans it from where the vehicle is."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.home = None
        self.flight: Timeline | None = None
        self.t_start = 0.0
        self.flight_end = math.inf  # mission time at which the flight part is over
        self.landing: Timeline | None = None
        self.stop_t = None  # wall time the stop began
        self._stop = None  # (tau at stop, speed at stop, duration)
        self.land_start = math.inf
        self.descent_end = math.inf
        self._settled_since = None

    # -- planning -------------------------------------------------------------------------
    def start(self, now: float, H_measured, ground=None) -> None:
        """Plan from the measured pose. `ground`: the NED point where the autopilot's own take-off
        began (ArduPilot: HandshakePlan.takeoff_first), the vehicle already hovering about
        takeoff.height_m above it: that point is the take-off point, and the take-off phase only
        closes the gap from the measured hover to the start pose in AIRBORNE_TAKEOFF_S."""
        cfg = self.cfg
        H0 = np.array(H_measured, dtype=float)
        origin = H0[:3, 3] if ground is None else np.array(ground, dtype=float)
        self.home = make_pose(H0[:3, :3], origin)
        self.t_start = now
        level = level_pose_like(H0)
        frame = level.copy()  # the mission frame: take-off point, heading kept, NED axes
        up = np.array([0.0, 0.0, -cfg.takeoff_height_m])
        start = make_pose(level[:3, :3], origin + up)
        tl = Timeline([])
        T_to = cfg.takeoff_duration_s if ground is None else min(cfg.takeoff_duration_s, AIRBORNE_TAKEOFF_S)
        tl.add(0.0, PoseTransition(H0, start, 0.0, T_to), "takeoff")
        tr = cfg.trajectory
        t = T_to
        if tr.type == "hover":
            tl.add(t, Hover(start), "hover")
            t += tr.duration_s
            end_pose = start
        elif tr.type == "paper":
            paper = self.paper_in_ned(frame, start)
            warped = Warped(paper, t, tr.duration_s, tr.ramp_s)
            tl.add(t, warped, "trajectory")
            t = warped.end
            end_pose = _pose_of(warped.sample_flat(t))
        else:
            prev = start
            for k, wp in enumerate(tr.waypoints):
                R = attitude_from_rpy(*wp.attitude)
                target = make_pose(R, origin + np.array(wp.position))
                tl.add(t, PoseTransition(prev, target, t, wp.transit_s), f"waypoint {k + 1}")
                t += wp.transit_s + wp.hold_s
                prev = target
            end_pose = prev
        tl.add(t, Hover(end_pose), "hold")
        self.flight = tl
        self.flight_end = t

    def paper_in_ned(self, frame, start) -> Trajectory:
        """The paper's reference, z-up converted to NED, its start pose at `start`, level and with
        the mission frame's heading."""
        tr = self.cfg.trajectory
        F = F_ZUP_TO_NED
        Rf = frame[:3, :3]
        # R_ned = Rf F R_paper F: R0 = F and axis F a inside, Rf F outside (docs in the module).
        inner = PaperTrajectory(tr.radius_m, tr.omega_rad_s, 0.0, R0=F, axis=F @ (tr.attitude_scale * PAPER_AXIS))
        G = np.eye(4)
        G[:3, :3] = Rf @ F
        x0 = np.array(inner.sample_flat(0.0)[9:12])
        G[:3, 3] = start[:3, 3] - G[:3, :3] @ x0
        return InFrame(G, inner)

    # -- the reference ---------------------------------------------------------------------
    def _mission_time(self, now: float) -> tuple[float, float, float]:
        """(tau, tau', tau'') of the flight timeline at wall time `now`."""
        t = now - self.t_start
        if self._stop is None:
            return t, 1.0, 0.0
        t_s, tau_s, v0, T = self._stop
        u = (t - t_s) / T
        if u >= 1.0:
            return tau_s + 0.5 * v0 * T, 0.0, 0.0
        h, dh, _ = min_jerk(u)
        return tau_s + v0 * T * (u - _ramp_integral(u)), v0 * (1.0 - h), -v0 * dh / T

    def reference_flat(self, now: float) -> tuple:
        if self.landing is not None and now - self.t_start >= self.land_start:
            return self.landing.sample_flat(now - self.t_start)
        tau, dtau, ddtau = self._mission_time(now)
        flat = self.flight.sample_flat(tau)
        if self._stop is None:
            return flat
        return warp_flat(flat, dtau, ddtau)

    def reference(self, now: float) -> Reference:
        a = np.array(self.reference_flat(now))
        return Reference(_pose_of(a), a[12:18], a[18:24])

    def phase(self, now: float) -> str:
        t = now - self.t_start
        if self.landing is not None:
            if t < self.land_start:
                return "stopping"
            return self.landing.names[self.landing.index(t)]
        return self.flight.names[self.flight.index(t)]

    def flight_complete(self, now: float) -> bool:
        return self.flight is not None and now - self.t_start >= self.flight_end

    # -- landing ---------------------------------------------------------------------------
    def begin_landing(self, now: float) -> None:
        """Slow the mission to rest (unless it already is), level, descend to the take-off height."""
        if self.landing is not None:
            return
        cfg = self.cfg
        t = now - self.t_start
        tau, speed, _ = self._mission_time(now)
        at_rest = t >= self.flight_end
        T = cfg.stop_s if not at_rest else 1e-9
        self._stop = (t, tau, 0.0 if at_rest else speed, T)
        t_rest = t if at_rest else t + T
        rest = _pose_of(self.flight.sample_flat(self._mission_time(self.t_start + t_rest)[0]))
        level = level_pose_like(rest)
        ground = level.copy()
        ground[2, 3] = self.home[2, 3] + cfg.sink_m
        height = ground[2, 3] - level[2, 3]
        # minimum-jerk peak speed is 1.875 x the mean: choose the duration so the peak is the land speed
        T_down = max(1.0, 1.875 * max(height, 0.0) / cfg.land_speed_m_s)
        tl = Timeline([])
        tl.add(t_rest, PoseTransition(rest, level, t_rest, cfg.level_s), "leveling")
        t_level = t_rest + cfg.level_s
        tl.add(t_level, PoseTransition(level, ground, t_level, T_down), "descending")
        self.descent_end = t_level + T_down
        tl.add(self.descent_end, Hover(ground), "on_ground")
        self.landing = tl
        self.land_start = t_rest

    def landing_complete(self, now: float, p) -> bool:
        """On the ground: the descent is over and the vehicle has stayed near the take-off height."""
        if self.landing is None or now - self.t_start < self.descent_end:
            return False
        near = abs(float(p[2]) - self.home[2, 3]) <= self.cfg.touchdown_tolerance_m
        if not near:
            self._settled_since = None
            return False
        if self._settled_since is None:
            self._settled_since = now
        return now - self._settled_since >= self.cfg.settle_s
