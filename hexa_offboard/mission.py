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

import bisect
import math
from dataclasses import dataclass
from typing import Callable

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
    if dtau == 1.0 and ddtau == 0.0:  # cruising on the segment's own clock: nothing to re-time
        return flat
    w0, w1, w2, v0, v1, v2, a0, a1, a2, b0, b1, b2 = flat[12:24]
    d2 = dtau * dtau
    return flat[:12] + (
        dtau * w0, dtau * w1, dtau * w2, dtau * v0, dtau * v1, dtau * v2,
        ddtau * w0 + d2 * a0, ddtau * w1 + d2 * a1, ddtau * w2 + d2 * a2,
        ddtau * v0 + d2 * b0, ddtau * v1 + d2 * b1, ddtau * v2 + d2 * b2,
    )  # fmt: skip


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
    """Segments (start time, Trajectory); each holds from its start until the next begins.
    Segments are added in order of their start (a later one with the same start replaces the
    earlier from then on); the lookup is a bisection, so a long API session (thousands of
    commands) costs the tick no more than a short mission."""

    def __init__(self, segments):
        self.segments = []
        self._starts = []
        self.names = []
        for t0, traj in segments:
            self.add(t0, traj, "")

    def add(self, t0: float, traj: Trajectory, name: str) -> None:
        if self._starts and t0 < self._starts[-1]:
            raise ValueError(f"segment '{name}' starts at {t0:g} s, before the last one ({self._starts[-1]:g} s)")
        self.segments.append((t0, traj))
        self._starts.append(t0)
        self.names.append(name)

    def index(self, t: float) -> int:
        return max(0, bisect.bisect_right(self._starts, t) - 1)

    def truncate(self, t: float) -> None:
        """Drop the segments planned to start after t (the plan is abandoned from t on)."""
        k = bisect.bisect_right(self._starts, t)
        del self.segments[k:], self._starts[k:], self.names[k:]

    def sample_flat(self, t: float) -> tuple:
        return self.segments[self.index(t)][1].sample_flat(t)


def level_pose_like(H) -> np.ndarray:
    """Same position, attitude level with the heading of H (yaw of its body x axis)."""
    R = H[:3, :3]
    yaw = math.atan2(R[1, 0], R[0, 0])
    return make_pose(rot_z(yaw), H[:3, 3])


def attitude_from_rpy(roll, pitch, yaw) -> np.ndarray:
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def contact_poses(point, normal, attitude, standoff, tool_tip) -> np.ndarray:
    """The stand-off pose of a contact mission (mission-frame offsets): attitude R (rad, ZYX) with
    the tool tip `standoff` m out of the surface along its normal, p = point + standoff n - R r_t."""
    n = np.array(normal, dtype=float)
    n = n / np.linalg.norm(n)
    R = attitude_from_rpy(*attitude)
    return make_pose(R, np.array(point, dtype=float) + standoff * n - R @ np.array(tool_tip, dtype=float))


def _pose_of(flat) -> np.ndarray:
    H = np.eye(4)
    H[:3, :3] = np.array(flat[:9]).reshape(3, 3)
    H[:3, 3] = flat[9:12]
    return H


@dataclass(frozen=True)
class Takeoff:
    """Climb to height_m above the take-off point, level, heading kept, in duration_s (min jerk)."""

    height_m: float
    duration_s: float


@dataclass(frozen=True)
class GoTo:
    """A pose transition (minimum jerk, transit_s) to position_m (NED offset from the take-off
    point) with `attitude` (3x3 rotation, absolute NED/FRD; None: level with the take-off
    heading), then held for hold_s."""

    position_m: tuple
    attitude: np.ndarray | None
    transit_s: float
    hold_s: float = 0.0
    name: str = "goto"


@dataclass(frozen=True)
class Follow:
    """A trajectory built when planned: build(mission, start_pose) -> Trajectory, flown from its
    own t = 0 for duration_s and entered and left at rest through speed ramps of ramp_s."""

    build: Callable
    duration_s: float
    ramp_s: float
    name: str = "trajectory"


@dataclass(frozen=True)
class Hold:
    """Hold the pose the plan ends at for duration_s."""

    duration_s: float
    name: str = "hover"


@dataclass(frozen=True)
class Land:
    """Land once the plan before it is flown (the machine's LANDING: stop, level, descend)."""


@dataclass(frozen=True)
class Contact:
    """A contact mission's flight (`trajectory`, a TrajectoryConfig of type contact): approach the
    stand-off pose, the contact phase (a hover there that hexa_offboard.interaction shapes, for
    Mission.contact_budget_s), retract to where it began."""

    trajectory: object
    name: str = "contact"


def commands_from_config(cfg) -> list:
    """The YAML mission as the command queue the API would send: take-off, the trajectory, land."""
    out = [Takeoff(cfg.takeoff_height_m, cfg.takeoff_duration_s)]
    tr = cfg.trajectory
    if tr.type == "hover":
        out.append(Hold(tr.duration_s))
    elif tr.type == "paper":
        out.append(Follow(lambda mission, start: mission.paper_in_ned(mission._frame, start, tr), tr.duration_s, tr.ramp_s))
    elif tr.type == "contact":
        out.append(Contact(tr))
    else:
        for k, wp in enumerate(tr.waypoints):
            out.append(GoTo(tuple(wp.position), attitude_from_rpy(*wp.attitude), wp.transit_s, wp.hold_s, f"waypoint {k + 1}"))
    out.append(Land())
    return out


class Mission:
    """Built from a MissionConfig (its landing keys, and its flight unless `plan` is given: a list
    of commands, [] for a flight the API commands); `start(now, H_measured)` plans the queued
    commands from where the vehicle is, `queue(cmd, now)` adds more while flying."""

    def __init__(self, cfg, plan=None, interaction=None):
        self.cfg = cfg
        # control.interaction (config.InteractionConfig): a contact mission's tool tip and timing
        self.interaction = interaction
        self.tool_tip = tuple(interaction.tool_tip_m) if interaction is not None else (0.0, 0.0, 0.0)
        self.contact_window = None  # (start, end) mission time of a contact mission's contact phase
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
        self._pending = list(commands_from_config(cfg)) if plan is None else list(plan)
        self._plan_end, self._end_pose, self._frame = 0.0, None, None
        self._airborne_takeoff = False
        self.live = None  # the live setpoints' Smoother, once they took over
        self.planned = {}  # id(command) -> (command, end in mission time, end pose)
        self._live_landing = False

    # -- planning -------------------------------------------------------------------------
    # The flight is a queue of commands (Takeoff, GoTo, Follow, Hover, Land: the records below).
    # The YAML mission is one such queue (`commands_from_config`), queued before take-off; the
    # Python API (hexa_offboard/api.py) queues the same records while flying. Each command is
    # planned to start where the plan before it ends (or now, if the vehicle is already holding
    # at the end of the plan), from the pose the plan ends at, so the reference stays C2.
    def start(self, now: float, H_measured, ground=None) -> None:
        """Plan the queued commands from the measured pose. `ground`: the NED point where the
        autopilot's own take-off began (ArduPilot: HandshakePlan.takeoff_first), the vehicle
        already hovering about takeoff.height_m above it: that point is the take-off point, and
        the first Takeoff only closes the gap from the measured hover in AIRBORNE_TAKEOFF_S."""
        H0 = np.array(H_measured, dtype=float)
        origin = H0[:3, 3] if ground is None else np.array(ground, dtype=float)
        self.home = make_pose(H0[:3, :3], origin)
        self.t_start = now
        self._frame = level_pose_like(H0)  # the mission frame: take-off point, heading kept, NED axes
        self.flight = Timeline([])
        self.flight.add(0.0, Hover(H0), "ground")  # until a command comes (the API may send none yet)
        self._plan_end, self._end_pose = 0.0, H0
        self._airborne_takeoff = ground is not None  # the first Takeoff closes the last few cm only
        pending, self._pending = self._pending, []
        for cmd in pending:
            self._plan(cmd, 0.0)

    def queue(self, cmd, now: float | None = None) -> tuple[float, np.ndarray | None]:
        """Add a command; before start() it waits and is planned from the measured pose. Returns
        (its end in mission time, its end pose) once planned, (inf, None) while waiting."""
        if self.landing is not None or self.flight_end < math.inf or self._live_landing or any(isinstance(c, Land) for c in self._pending):
            raise ValueError("the vehicle is landing (or a landing is planned): no more commands")
        if self.live is not None:
            raise ValueError("live setpoints have taken over: they keep control for the rest of the flight")
        if self.flight is None:
            self._pending.append(cmd)
            return math.inf, None
        return self._plan(cmd, max(0.0, (now if now is not None else self.t_start) - self.t_start))

    @property
    def plan_end(self) -> float:
        """Mission time at which the planned motion is over (then the last pose is held)."""
        return self._plan_end

    def _plan(self, cmd, t_now: float) -> tuple[float, np.ndarray]:
        tl, H0, prev = self.flight, self.home, self._end_pose
        t = max(self._plan_end, t_now)
        if isinstance(cmd, Land):
            self.flight_end = t
            self.planned[id(cmd)] = (cmd, t, prev)
            return t, prev
        if isinstance(cmd, Takeoff):
            level = level_pose_like(prev)
            up = np.array([0.0, 0.0, -cmd.height_m])
            target = make_pose(level[:3, :3], np.array([prev[0, 3], prev[1, 3], H0[2, 3]]) + up)
            T = min(cmd.duration_s, AIRBORNE_TAKEOFF_S) if self._airborne_takeoff else cmd.duration_s
            self._airborne_takeoff = False
            tl.add(t, PoseTransition(prev, target, t, T), "takeoff")
            t += T
            end = target
        elif isinstance(cmd, Hold):
            tl.add(t, Hover(prev), cmd.name)
            t += cmd.duration_s
            end = prev
        elif isinstance(cmd, GoTo):
            R = self._frame[:3, :3] if cmd.attitude is None else cmd.attitude  # None: level, take-off heading
            target = make_pose(R, H0[:3, 3] + np.asarray(cmd.position_m, dtype=float))
            tl.add(t, PoseTransition(prev, target, t, cmd.transit_s), cmd.name)
            t += cmd.transit_s + cmd.hold_s
            end = target
        elif isinstance(cmd, Follow):
            warped = Warped(cmd.build(self, prev), t, cmd.duration_s, cmd.ramp_s)
            tl.add(t, warped, cmd.name)
            t = warped.end
            end = _pose_of(warped.sample_flat(t))
        elif isinstance(cmd, Contact):
            # previous end -> stand-off pose (the last free-flight pose) -> the contact phase, a
            # hover at the stand-off pose that hexa_offboard.interaction shapes -> back again
            if self.interaction is None:
                raise ValueError("a contact command needs control.interaction (the tool tip and timing)")
            tr = cmd.trajectory
            stand = contact_poses(tr.surface_point_m, tr.surface_normal, tr.attitude, tr.standoff_m, self.tool_tip)
            stand[:3, 3] += H0[:3, 3]
            tl.add(t, PoseTransition(prev, stand, t, tr.transit_s), "approach")
            t += tr.transit_s
            budget = self._contact_budget(tr)
            tl.add(t, Hover(stand), "contact")
            self.contact_window = (t, t + budget)
            t += budget
            tl.add(t, PoseTransition(stand, prev, t, tr.retract_s), "retract")
            t += tr.retract_s
            end = prev
        else:
            raise TypeError(f"not a mission command: {cmd!r}")
        tl.add(t, Hover(end), "hold")
        self._plan_end, self._end_pose = t, end
        self.planned[id(cmd)] = (cmd, t, end)  # the API asks when its command is over, and where
        return t, end

    def paper_in_ned(self, frame, start, tr=None) -> Trajectory:
        """The paper's reference (`tr`, a TrajectoryConfig: the mission's by default), z-up
        converted to NED, its start pose at `start`, level and with the mission frame's heading."""
        tr = tr or self.cfg.trajectory
        F = F_ZUP_TO_NED
        Rf = frame[:3, :3]
        # R_ned = Rf F R_paper F: R0 = F and axis F a inside, Rf F outside (docs in the module).
        inner = PaperTrajectory(tr.radius_m, tr.omega_rad_s, 0.0, R0=F, axis=F @ (tr.attitude_scale * PAPER_AXIS))
        G = np.eye(4)
        G[:3, :3] = Rf @ F
        x0 = np.array(inner.sample_flat(0.0)[9:12])
        G[:3, 3] = start[:3, 3] - G[:3, :3] @ x0
        return InFrame(G, inner)

    @property
    def contact_budget_s(self) -> float:
        """The contact phase of the YAML mission's contact trajectory (see _contact_budget)."""
        return self._contact_budget(self.cfg.trajectory)

    def _contact_budget(self, tr) -> float:
        """The contact phase: the longest approach (max_travel at approach speed), the force ramp
        up, the hold (`tr.hold_s`), the ramp down and the retreat, and a second to settle."""
        ic = self.interaction
        return ic.max_travel_m / ic.approach_speed_m_s + 2.0 * ic.force_ramp_s + tr.hold_s + ic.retreat_s + 1.0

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

    # -- live setpoints (hexa_offboard/setpoints.py) -----------------------------------------
    def engage_live(self, now: float, smoother) -> None:
        """Live setpoints take over: from now the flight reference is the smoother's, for good
        (it starts from the reference of this tick, so nothing jumps)."""
        t = now - self.t_start
        self.flight.truncate(t)  # what the mission had planned after now is abandoned, its landing too
        self.flight.add(t, smoother, "live")
        self.live = smoother
        self._plan_end = math.inf  # no command is planned after it
        self.flight_end = math.inf  # the live setpoints' timeout lands (LiveSetpoints.land_request)

    def live_landing_due(self) -> bool:
        """A landing was asked for while live; it is planned once the smoother is at rest."""
        return self.live is not None and self._live_landing and self.landing is None

    def land_from_live(self, now: float) -> None:
        """The smoother came to rest: plan the landing from its pose, now."""
        t = now - self.t_start
        self._plan_landing(t, _pose_of(self.live.flat))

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
        if self._live_landing and self.landing is None:
            return "stopping"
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
        if self.live is not None:  # the smoother brakes to rest first (LiveSetpoints.step)
            self._live_landing = True
            return
        cfg = self.cfg
        t = now - self.t_start
        tau, speed, _ = self._mission_time(now)
        at_rest = t >= min(self.flight_end, self._plan_end)  # holding at the end of the plan
        T = cfg.stop_s if not at_rest else 1e-9
        self._stop = (t, tau, 0.0 if at_rest else speed, T)
        t_rest = t if at_rest else t + T
        rest = _pose_of(self.flight.sample_flat(self._mission_time(self.t_start + t_rest)[0]))
        self._plan_landing(t_rest, rest)

    def _plan_landing(self, t_rest: float, rest) -> None:
        cfg = self.cfg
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
