"""Fly a hexa-offboard vehicle from your own asyncio program (shaped like MAVSDK-Python).

    from hexa_offboard.api import Attitude, PositionNed, Vehicle

    async with await Vehicle.connect("config/sitl.yaml") as vehicle:
        await vehicle.takeoff(height_m=1.5)
        await vehicle.goto(PositionNed(1.0, 0.0, -1.5), Attitude(roll_deg=10.0, yaw_deg=45.0))
        async for state in vehicle.telemetry():
            ...
        await vehicle.land()

It runs the same service as `hexa-offboard run` (OffboardService: the state machine, the
failsafes, the verdict, the logs), with a mission that the calls below build while it flies:
each call queues a command of hexa_offboard/mission.py, planned to start where the plan before
it ends (so the reference stays C2 whatever the timing of the calls), and returns a `Motion`,
an awaitable that finishes when the vehicle has done it. `run` queues the YAML mission's
commands (mission.commands_from_config) through the same queue: one path.

Positions are NED offsets from the take-off point in metres (down negative is up: 1.5 m above
it is down_m = -1.5); attitudes are absolute (NED world, FRD body). A Motion raises
`FlightEnded` (PilotTakeover, FlightControllerFailsafe, LinkLost, or the base class for the
other ends) when the flight ends before it is done, `Failsafe` when the service starts a
failsafe descent, `ControlTaken` when live setpoints take over (hexa_offboard/setpoints.py),
and `NotReached` when a goto is not within its tolerances by its timeout.
"""

from __future__ import annotations

import asyncio
import math
import os
from dataclasses import dataclass
from typing import AsyncIterator, Callable, Sequence

import numpy as np

from hexa_offboard.errors import HexaError
from hexa_offboard.mission import Follow, GoTo, Hold, Land, Takeoff, attitude_from_rpy
from hexa_offboard.se3 import exp_so3, log_so3, rot_to_quat
from hexa_offboard.service import FLYING, TERMINAL, Mode
from hexa_offboard.trajectory import Trajectory

MIN_TRANSIT_S = 1.0  # a goto never takes less (a small step would otherwise be a jerk)
PEAK_SPEED = 1.875  # minimum-jerk peak speed / mean speed
PEAK_ACCEL = 10.0 / math.sqrt(3.0)  # minimum-jerk peak acceleration x T^2 / distance


# ------------------------------------------------------------------------------ values


@dataclass(frozen=True)
class PositionNed:
    """A position: NED offset from the take-off point, metres (up is negative down_m)."""

    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0

    def as_tuple(self) -> tuple:
        return (float(self.north_m), float(self.east_m), float(self.down_m))


@dataclass(frozen=True)
class Attitude:
    """An attitude: roll, pitch, yaw in degrees (NED world, FRD body, Z-Y-X)."""

    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0

    def matrix(self) -> np.ndarray:
        return attitude_from_rpy(math.radians(self.roll_deg), math.radians(self.pitch_deg), math.radians(self.yaw_deg))


@dataclass(frozen=True)
class PoseSample:
    """One sample of a trajectory: at time_s (from the trajectory's start), this pose."""

    time_s: float
    position: PositionNed
    attitude: Attitude = Attitude()


@dataclass(frozen=True)
class VehicleState:
    """The vehicle at one control tick (`Vehicle.telemetry`)."""

    time_s: float  # the service's clock since it started
    mode: str  # the state machine's mode (WAIT_FC, ..., ACTIVE, LANDING, DONE, ...)
    phase: str  # the mission phase while flying ("takeoff", "waypoint", "trajectory", "hold", "live", ...), else ""
    position_ned_m: tuple  # absolute, the flight controller's local frame
    velocity_ned_m_s: tuple
    attitude_quaternion: tuple  # (w, x, y, z), FRD body to NED
    angular_velocity_body_rad_s: tuple
    home_ned_m: tuple | None  # the take-off point, once flying
    position_error_m: float  # |reference - measured| of the latest controlled tick (nan before)
    attitude_error_deg: float


# ------------------------------------------------------------------------------ errors


class VehicleError(HexaError):
    """Something the API was asked to do cannot be done (or done any more)."""


class FlightEnded(VehicleError):
    """The flight ended before the command was done; `mode` and `reason` say how."""

    def __init__(self, mode: str, reason: str):
        super().__init__(f"flight ended in {mode}: {reason}")
        self.mode, self.reason = mode, reason


class PilotTakeover(FlightEnded):
    """The pilot (or a GCS) took the vehicle: the flight controller left OFFBOARD or disarmed."""


class FlightControllerFailsafe(FlightEnded):
    """The flight controller's own failsafe took over."""


class LinkLost(FlightEnded):
    """The flight controller (FC_LOST) or its telemetry (STALE_TELEMETRY) was lost."""


class Failsafe(VehicleError):
    """The service started a failsafe descent (the state machine's FAILSAFE)."""


class ControlTaken(VehicleError):
    """Live setpoints took over (they keep control for the rest of the flight)."""


class NotReached(VehicleError):
    """A goto was not within its tolerances by its timeout (the vehicle holds the target)."""


_ENDED = {Mode.PILOT_TAKEOVER: PilotTakeover, Mode.FC_FAILSAFE: FlightControllerFailsafe, Mode.FC_LOST: LinkLost, Mode.STALE_TELEMETRY: LinkLost}


# ------------------------------------------------------------------------------ trajectories


class _PoseFunction(Trajectory):
    """A callable t -> (PositionNed, Attitude) in the mission frame, as a flat reference.

    The twist and its derivative come from central differences (step H): the callable gives
    poses only. Positions are offsets from the take-off point `home`."""

    H = 1e-3

    def __init__(self, fn: Callable, home: np.ndarray):
        self.fn, self.home = fn, np.asarray(home, dtype=float)

    def _pose(self, t):
        pos, att = self.fn(t)
        p = self.home + np.asarray(pos.as_tuple() if isinstance(pos, PositionNed) else pos, dtype=float)
        R = att.matrix() if isinstance(att, Attitude) else np.asarray(att, dtype=float)
        return p, R

    def sample_flat(self, t: float) -> tuple:
        h = self.H
        (pm2, Rm2), (pm1, Rm1), (p, R), (pp1, Rp1), (pp2, Rp2) = (self._pose(t + k * h) for k in (-2, -1, 0, 1, 2))
        dp = (pp1 - pm1) / (2.0 * h)
        ddp = (pp1 - 2.0 * p + pm1) / (h * h)
        w = log_so3(Rm1.T @ Rp1) / (2.0 * h)  # body rate at t, to O(h^2)
        dw = (log_so3(R.T @ Rp2) - log_so3(Rm2.T @ R)) / (4.0 * h * h)  # (w(t + h) - w(t - h)) / 2h
        v = R.T @ dp
        dv = R.T @ ddp - np.cross(w, v)
        vals = (*R.ravel().tolist(), *p.tolist(), *w.tolist(), *v.tolist(), *dw.tolist(), *dv.tolist())
        if not all(math.isfinite(x) for x in vals):
            raise VehicleError(f"the trajectory gave a non-finite pose near t = {t:.3f} s")
        return vals


def samples_function(samples: Sequence[PoseSample]) -> Callable:
    """Samples -> a callable of t: Catmull-Rom through the positions, and through the rotation
    vectors relative to the first attitude (so an attitude must stay within 180 deg of it)."""
    ss = sorted(samples, key=lambda s: s.time_s)
    if len(ss) < 2 or any(b.time_s <= a.time_s for a, b in zip(ss, ss[1:])):
        raise VehicleError("a sampled trajectory needs at least two samples at increasing times")
    ts = np.array([s.time_s for s in ss], dtype=float)
    P = np.array([s.position.as_tuple() for s in ss])
    R0 = ss[0].attitude.matrix()
    Q = np.array([log_so3(R0.T @ s.attitude.matrix()) for s in ss])

    def slopes(Y):
        m = np.zeros_like(Y)
        m[1:-1] = (Y[2:] - Y[:-2]) / (ts[2:] - ts[:-2])[:, None]
        return m  # at rest at both ends

    mP, mQ = slopes(P), slopes(Q)

    def hermite(Y, m, t):
        t = min(max(t, ts[0]), ts[-1])
        k = min(int(np.searchsorted(ts, t, side="right")) - 1, len(ts) - 2)
        h = ts[k + 1] - ts[k]
        u = (t - ts[k]) / h
        h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
        return h00 * Y[k] + h10 * h * m[k] + h01 * Y[k + 1] + h11 * h * m[k + 1]

    t0 = ts[0]
    return lambda t: (hermite(P, mP, t0 + t), R0 @ exp_so3(hermite(Q, mQ, t0 + t)))


# ------------------------------------------------------------------------------ the vehicle


class Motion:
    """A queued command; `await` it for its end (see the module's docstring for what it raises)."""

    def __init__(self, vehicle: "Vehicle", cmd, kind: str, tolerance_m=math.inf, tolerance_deg=math.inf, timeout_s=None):
        self.vehicle, self.cmd, self.kind = vehicle, cmd, kind
        self.tolerance_m, self.tolerance_deg, self.timeout_s = tolerance_m, tolerance_deg, timeout_s
        self.future = asyncio.get_running_loop().create_future()
        self.future.add_done_callback(lambda f: f.exception() if not f.cancelled() else None)  # never "never retrieved"

    def __await__(self):
        return self.future.__await__()

    @property
    def done(self) -> bool:
        return self.future.done()

    def _check(self, now: float) -> None:
        s = self.vehicle.service
        m = s.machine
        if self.future.done() or m is None:
            return
        if self.kind == "land":
            if m.done and m.mode == Mode.DONE:
                self.future.set_result(None)
            elif m.done:
                self.future.set_exception(_ENDED.get(m.mode, FlightEnded)(m.mode.name, m.reason))
            return
        if m.mode == Mode.FAILSAFE:
            self.future.set_exception(Failsafe(f"failsafe descent: {m.reason}"))
            return
        if m.mode not in FLYING and any(tr.new in FLYING for tr in m.transitions) or m.done:
            self.future.set_exception(_ENDED.get(m.mode, FlightEnded)(m.mode.name, m.reason))
            return
        if m.mode == Mode.LANDING:
            self.future.set_exception(FlightEnded("LANDING", m.reason))
            return
        mission = s.mission
        if mission.live is not None:
            self.future.set_exception(ControlTaken("live setpoints took over"))
            return
        plan = mission.planned.get(id(self.cmd))
        if plan is None or m.mode != Mode.ACTIVE:
            return
        _, t_end, pose = plan
        t = now - mission.t_start
        if t < t_end - 1e-9:
            return
        state = s.decoder.latest
        if state is None or self.kind == "hold":
            self.future.set_result(None)
            return
        pos_err = float(np.linalg.norm(state.p - pose[:3, 3]))
        c = 0.5 * (float(np.trace(pose[:3, :3].T @ state.R)) - 1.0)
        att_err = math.degrees(math.acos(max(-1.0, min(1.0, c))))
        if pos_err <= self.tolerance_m and att_err <= self.tolerance_deg:
            self.future.set_result(None)
        elif self.timeout_s is not None and t - t_end > self.timeout_s:
            self.future.set_exception(NotReached(f"{self.kind}: {pos_err * 100:.1f} cm and {att_err:.1f} deg from the target {self.timeout_s:g} s after the reference got there"))


class Vehicle:
    """One vehicle, one service. Make it with `await Vehicle.connect(...)`."""

    def __init__(self, service):
        self.service = service
        self.task: asyncio.Task | None = None
        self._motions: list[Motion] = []
        self._listeners: list[asyncio.Queue] = []
        service.tick_hooks.append(self._after_tick)
        from hexa_offboard.setpoints import SetpointsConfig, bounds_from_airframe

        dep = service.dep
        sp = dep.setpoints if dep.setpoints.enabled else SetpointsConfig()
        # the API's motions are timed within the same wrench-derived limits as live setpoints
        self.bounds = bounds_from_airframe(dep.airframe, float(service.gravity[2]), sp.max_speed_m_s, math.radians(sp.max_rate_deg_s), sp.reference_share, sp.torque_share)

    @classmethod
    async def connect(cls, deployment, log_dir: str | None = None, clock=None, out=None, install_signals: bool = False) -> "Vehicle":
        """Start the service for `deployment` (a YAML path or a loaded config.Deployment); its
        YAML mission is not flown: the vehicle waits for takeoff(). The handshake (OFFBOARD,
        arming) is the deployment's: with auto_offboard / auto_arm off it waits for the pilot."""
        from hexa_offboard.config import load_deployment
        from hexa_offboard.offboard import OffboardService

        dep = load_deployment(deployment) if isinstance(deployment, (str, bytes)) or hasattr(deployment, "__fspath__") else deployment
        service = OffboardService(dep, log_dir=log_dir, out=out or (lambda line: None), clock=clock, install_signals=install_signals, plan=[])
        self = cls(service)
        self.task = asyncio.create_task(service.run())
        while service.machine is None and not self.task.done():
            await asyncio.sleep(0)
        if self.task.done():
            self.task.result()  # raises the reason it could not start
        return self

    async def __aenter__(self) -> "Vehicle":
        return self

    async def __aexit__(self, exc_type, exc, tb) -> None:
        """Leaving the block lands a flying vehicle (also on an exception) and waits for the end."""
        s = self.service
        m = s.machine
        if m is not None and m.mode == Mode.ACTIVE and s.mission.flight_end == math.inf and s.mission.live is None:
            self.land()  # live setpoints land by their own timeout
        elif m is not None and m.mode not in FLYING and not m.done:
            m.signal(s.clock.now(), "API closed before take-off")  # stop streaming, disarm if we armed
        await self.wait_closed()

    async def wait_closed(self) -> int:
        """Wait for the service to end; its exit code (0 ok, 1 failsafe or verdict)."""
        return await self.task

    @property
    def summary(self) -> dict | None:
        """summary.json of the flight, once it is over."""
        return getattr(self.service, "summary_data", None)

    # -- commands ------------------------------------------------------------------------
    def _queue(self, cmd, kind, **kw) -> Motion:
        s = self.service
        if s.machine is not None and s.machine.mode in TERMINAL:
            raise FlightEnded(s.machine.mode.name, s.machine.reason)
        try:
            s.mission.queue(cmd, s.clock.now())
        except ValueError as exc:
            raise (ControlTaken if s.mission.live is not None else VehicleError)(str(exc)) from None
        motion = Motion(self, cmd, kind, **kw)
        self._motions.append(motion)
        return motion

    def takeoff(self, height_m: float | None = None, duration_s: float | None = None, tolerance_m: float = 0.1) -> Motion:
        """Climb to height_m above the take-off point (the deployment's mission.takeoff by
        default), level with the take-off heading, in duration_s (minimum jerk)."""
        c = self.service.dep.mission
        h = c.takeoff_height_m if height_m is None else float(height_m)
        if not 0.3 <= h <= 100.0 or not math.isfinite(h):
            raise VehicleError(f"height_m must be in [0.3, 100] m, got {height_m!r}")
        return self._queue(Takeoff(h, c.takeoff_duration_s if duration_s is None else float(duration_s)), "takeoff", tolerance_m=tolerance_m)

    def transit_time(self, distance_m: float, angle_rad: float) -> float:
        """The shortest minimum-jerk time within the bounds (speed, acceleration, rate, angular
        acceleration; `self.bounds`), and at least MIN_TRANSIT_S."""
        b = self.bounds
        return max(MIN_TRANSIT_S, PEAK_SPEED * distance_m / b.speed_m_s, math.sqrt(PEAK_ACCEL * distance_m / b.accel_m_s2),
                   PEAK_SPEED * angle_rad / b.rate_rad_s, math.sqrt(PEAK_ACCEL * angle_rad / b.angular_accel_rad_s2))  # fmt: skip

    def goto(self, position: PositionNed, attitude: Attitude | None = None, transit_s: float | None = None, hold_s: float = 0.0,
             tolerance_m: float = 0.05, tolerance_deg: float = 3.0, timeout_s: float | None = 5.0) -> Motion:  # fmt: skip
        """Fly to `position` with `attitude` (None: level, take-off heading) in transit_s (None:
        the shortest time within the bounds), hold hold_s; done when the reference is there and
        the vehicle within tolerance_m and tolerance_deg of it; NotReached after timeout_s more."""
        p = position.as_tuple()
        R = None if attitude is None else attitude.matrix()
        if not all(math.isfinite(x) for x in p) or (R is not None and not np.all(np.isfinite(R))):
            raise VehicleError(f"goto: not a finite pose: {position}, {attitude}")
        if -p[2] < 0.3:
            raise VehicleError(f"goto: {position} is less than 0.3 m above the take-off point")
        if transit_s is None:
            transit_s = self._auto_transit(np.array(p), R)
        return self._queue(GoTo(p, R, float(transit_s), float(hold_s)), "goto", tolerance_m=tolerance_m, tolerance_deg=tolerance_deg, timeout_s=timeout_s)

    def _auto_transit(self, p, R) -> float:
        mission = self.service.mission
        prev = mission._end_pose
        if prev is None:  # not planned yet (before take-off): judge from the take-off pose
            return MIN_TRANSIT_S if mission.home is None else self.transit_time(10.0, math.pi)
        d = float(np.linalg.norm(mission.home[:3, 3] + p - prev[:3, 3]))
        Rt = mission._frame[:3, :3] if R is None else R
        return self.transit_time(d, float(np.linalg.norm(log_so3(prev[:3, :3].T @ Rt))))

    def follow(self, trajectory, duration_s: float, ramp_s: float = 2.0, tolerance_m: float = 0.1, tolerance_deg: float = 5.0) -> Motion:
        """Fly a time-parametrised 6-DoF trajectory: a callable t -> (PositionNed, Attitude)
        (t in s from its start; positions from the take-off point), or a list of PoseSample. A
        goto takes the vehicle to its start first; it is entered and left at rest through speed
        ramps of ramp_s (its clock speeds up from 0 to 1 and back), for duration_s in all. The
        caller keeps it inside the airframe's limits (`bounds`); the verdict judges the flight."""
        fn = samples_function(trajectory) if isinstance(trajectory, (list, tuple)) else trajectory
        if not callable(fn):
            raise VehicleError("follow: expected a callable of t or a list of PoseSample")
        if not 0.0 < 2.0 * ramp_s <= duration_s:
            raise VehicleError(f"follow: two ramps of {ramp_s:g} s do not fit in {duration_s:g} s")
        p0, a0 = fn(0.0)
        p0 = p0.as_tuple() if isinstance(p0, PositionNed) else tuple(float(x) for x in p0)
        R0 = a0.matrix() if isinstance(a0, Attitude) else np.asarray(a0, dtype=float)
        if not all(math.isfinite(x) for x in p0) or not np.all(np.isfinite(R0)) or -p0[2] < 0.3:
            raise VehicleError(f"follow: its start {p0} is not a finite pose at least 0.3 m above the take-off point")
        start = GoTo(p0, R0, self._auto_transit(np.array(p0), R0))
        self._queue(start, "goto", tolerance_m=math.inf, tolerance_deg=math.inf)
        build = lambda mission, start_pose: _PoseFunction(fn, mission.home[:3, 3])  # noqa: E731
        return self._queue(Follow(build, float(duration_s), float(ramp_s)), "follow", tolerance_m=tolerance_m, tolerance_deg=tolerance_deg)

    def hold(self, duration_s: float) -> Motion:
        """Hold the pose the plan ends at for duration_s (done when that time is over)."""
        if not duration_s > 0.0:
            raise VehicleError(f"hold: duration_s must be > 0, got {duration_s!r}")
        return self._queue(Hold(float(duration_s), "hold"), "hold")

    def land(self) -> Motion:
        """Land once the plan before it is flown (stop, level, descend: mission.land keys); done
        when the service has landed (DONE), the vehicle disarmed if the deployment says so."""
        return self._queue(Land(), "land")

    # -- telemetry -----------------------------------------------------------------------
    async def telemetry(self, every_n_ticks: int = 1) -> AsyncIterator[VehicleState]:
        """The vehicle's state every `every_n_ticks` control ticks until the service ends. A slow
        reader gets the newest state, not a backlog."""
        q: asyncio.Queue = asyncio.Queue(maxsize=1)
        q.every, q.count = max(1, int(every_n_ticks)), 0
        self._listeners.append(q)
        try:
            while True:
                item = await q.get()
                if item is None:
                    return
                yield item
        finally:
            self._listeners.remove(q)

    def _state(self, now) -> VehicleState | None:
        s = self.service
        st = s.decoder.latest
        if st is None:
            return None
        m = s.machine
        mission = s.mission
        flying = m.mode in FLYING and mission.flight is not None
        q = st.q or tuple(rot_to_quat(st.R).tolist())
        pos_err, att_err = s._last_err if s._last_err is not None else (math.nan, math.nan)
        return VehicleState(
            now - s.t0, m.mode.name, mission.phase(now) if flying else "", tuple(st.p.tolist()), tuple((st.R @ st.v).tolist()), tuple(q),
            tuple(st.omega.tolist()), None if mission.home is None else tuple(mission.home[:3, 3].tolist()),
            pos_err, att_err,
        )  # fmt: skip

    def _after_tick(self, now: float) -> None:
        for motion in [x for x in self._motions if not x.done]:
            motion._check(now)
        self._motions = [x for x in self._motions if not x.done]
        ended = self.service.machine.done
        for q in self._listeners:
            q.count += 1
            if not ended and q.count % q.every:
                continue
            item = None if ended else self._state(now)
            if item is None and not ended:
                continue
            if q.full():
                q.get_nowait()
            q.put_nowait(item)


# ------------------------------------------------------------------------------ docs/api.md

DOC_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "api.md")
DOC_BEGIN = "<!-- BEGIN api reference: generated by `python -m hexa_offboard.api --write` -->"
DOC_END = "<!-- END api reference -->"
DOC_ITEMS = (PositionNed, Attitude, PoseSample, VehicleState, Vehicle, Motion, VehicleError, FlightEnded, PilotTakeover,
             FlightControllerFailsafe, LinkLost, Failsafe, ControlTaken, NotReached)  # fmt: skip


def api_reference() -> str:
    """The reference section of docs/api.md, from the signatures and docstrings here."""
    import dataclasses
    import inspect

    def doc(obj) -> str:
        return inspect.cleandoc(obj.__doc__ or "").replace("\n", " ")

    out = []
    for cls in DOC_ITEMS:
        base = "" if cls.__bases__ == (object,) else f"({', '.join(b.__name__ for b in cls.__bases__)})"
        out.append(f"### `{cls.__name__}{base}`\n\n{doc(cls)}\n")
        if dataclasses.is_dataclass(cls):
            src = inspect.getsource(cls)
            for f in dataclasses.fields(cls):
                line = next((ln for ln in src.splitlines() if ln.strip().startswith(f"{f.name}:")), "")
                note = line.split("#", 1)[1].strip() if "#" in line else ""
                default = "" if f.default is dataclasses.MISSING else f" = {f.default!r}"
                out.append(f"- `{f.name}: {f.type}{default}`" + (f": {note}" if note else ""))
        for name, member in cls.__dict__.items():
            if name.startswith("_") or not (inspect.isfunction(member) or isinstance(member, (classmethod, property))):
                continue
            fn = member.__func__ if isinstance(member, classmethod) else member.fget if isinstance(member, property) else member
            if not fn.__doc__:
                continue
            sig = "" if isinstance(member, property) else str(inspect.signature(fn)).replace("(self, ", "(").replace("(self)", "()").replace("(cls, ", "(")
            sig = sig.replace("'", "").replace('"', "")  # the annotations are strings here (__future__)
            prefix = "async " if inspect.iscoroutinefunction(fn) or inspect.isasyncgenfunction(fn) else ""
            out.append(f"- `{prefix}{name}{sig}`: {doc(fn)}")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def _doc_main(argv) -> int:
    text = open(DOC_PATH).read()
    head, rest = text.split(DOC_BEGIN, 1)
    _, tail = rest.split(DOC_END, 1)
    new = f"{head}{DOC_BEGIN}\n{api_reference()}{DOC_END}{tail}"
    if argv == ["--write"]:
        open(DOC_PATH, "w").write(new)
        print(f"wrote the API reference into {DOC_PATH}")
        return 0
    if argv == ["--check"]:
        if new != text:
            print(f"{DOC_PATH} is out of date: run python -m hexa_offboard.api --write")
            return 1
        return 0
    print("usage: python -m hexa_offboard.api --write | --check  (the reference section of docs/api.md)")
    return 2


if __name__ == "__main__":
    import sys

    sys.exit(_doc_main(sys.argv[1:]))
