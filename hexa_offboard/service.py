"""The offboard service's state machine: pure, every input carries `now` (seconds, any clock).

    WAIT_FC --heartbeat + usable telemetry--> READY --(auto_offboard: after streaming idle
    setpoints stream_before_offboard_s) ask OFFBOARD--> OFFBOARD --confirmed, (auto_arm) ask
    ARM--> ARMING --armed--> ACTIVE --mission flown--> LANDING --on the ground--> DONE

That is PX4's handshake. What differs per autopilot is its HandshakePlan
(hexa_offboard/autopilots): whether idle setpoints stream first (`stream_first`), the mode's
name ("OFFBOARD" below is the plan's `in_charge`: ArduPilot's GUIDED), and whether the
autopilot takes off itself first (`takeoff_first`, ArduPilot):

    ... ARMING --armed--> TAKEOFF --(ask NAV_TAKEOFF to mission.takeoff.height_m) the autopilot
    says it flies and the vehicle hovers at that height--> ACTIVE ...

where nothing is streamed until ACTIVE, and the mission starts from that hover.

Without auto_offboard / auto_arm the pilot (or a GCS) switches to OFFBOARD and arms; the machine
streams idle setpoints in READY so the flight controller allows the switch, and goes ACTIVE as
soon as the heartbeat says armed and OFFBOARD. Exits, each ending the run:

    PILOT_TAKEOVER    the flight controller left OFFBOARD or disarmed while we were in charge:
                      stop commanding at once, never fight the pilot
    FC_FAILSAFE       the same, with the heartbeat's system_status CRITICAL/EMERGENCY: the flight
                      controller's own failsafe took over (exit 1: the flight did not go to plan)
    STALE_TELEMETRY   no telemetry sample for failsafe.telemetry_timeout_s (action `stop`), or for
                      failsafe.telemetry_lost_s during a controlled descent (action `descend`)
    FC_LOST           no heartbeat: never (link.fc_timeout_s) or no longer
                      (link.heartbeat_timeout_s) while flying
    HANDSHAKE_FAILED  OFFBOARD or arming not confirmed within handshake.timeout_s
    INTERRUPTED       SIGINT/SIGTERM with failsafe.on_signal `stop` (or a second signal)
    FAULT             an internal error in the shell: stop streaming

FAILSAFE is the controlled descent of the `descend` actions. Every transition is recorded with
its reason in `transitions` and in the log lines `drain_log()` returns.

A terminal mode stops the commands at once, but the run ends (`done`) only after the exit
actions: stopping while flying and still in OFFBOARD, the machine hands the vehicle over
(failsafe.handover: AUTO.LAND or Hold) and asks until the heartbeat shows it; a vehicle the
machine armed on the ground is disarmed, confirmed by heartbeat; each for at most
failsafe.handover_timeout_s. After a landing the disarm is asked for, and if it is refused or the
vehicle is still armed after failsafe.landed_disarm_wait_s (our landing test is a position, the
autopilot's land detector may not agree yet), LAND is asked for as well. Going silent instead would leave the vehicle on its last command
until the flight controller's own COM_OF_LOSS_T.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

# The machine's settings (MachineConfig) are made from the deployment's key declaration in
# config.py: one field per key marked `machine=`, with that key's default, plus `intervals`.
from hexa_offboard.config import MachineConfig


class Mode(IntEnum):  # the values are the `mode` column of the flight log
    WAIT_FC = 0
    READY = 1
    OFFBOARD = 2
    ARMING = 3
    ACTIVE = 4
    LANDING = 5
    FAILSAFE = 6
    DONE = 7
    PILOT_TAKEOVER = 8
    STALE_TELEMETRY = 9
    FC_LOST = 10
    HANDSHAKE_FAILED = 11
    INTERRUPTED = 12
    FAULT = 13
    FC_FAILSAFE = 14
    TAKEOFF = 15  # the autopilot takes off itself (HandshakePlan.takeoff_first); nothing streamed


TERMINAL = frozenset(
    {Mode.DONE, Mode.PILOT_TAKEOVER, Mode.STALE_TELEMETRY, Mode.FC_LOST, Mode.HANDSHAKE_FAILED, Mode.INTERRUPTED, Mode.FAULT, Mode.FC_FAILSAFE}
)
FLYING = frozenset({Mode.ACTIVE, Mode.LANDING, Mode.FAILSAFE})
HANDSHAKE = frozenset({Mode.READY, Mode.OFFBOARD, Mode.ARMING})
AIRBORNE = FLYING | {Mode.TAKEOFF}  # may be in the air: stopping means handing over, not disarming

# MAVLink command ids the machine asks for (kept here so the core needs no pymavlink).
CMD_SET_MESSAGE_INTERVAL = 511
CMD_DO_SET_MODE = 176
CMD_ARM_DISARM = 400
CMD_NAV_TAKEOFF = 22
RESULT_ACCEPTED = 0
RESULT_IN_PROGRESS = 5
INTERVAL_TRIES = 3
ARM_HEARTBEAT_FRESH_S = 1.5  # ARM only on an OFFBOARD confirmation at most this old (PX4 sends 1 Hz)


@dataclass(frozen=True)
class Transition:
    time: float
    old: Mode
    new: Mode
    reason: str


@dataclass
class Decision:
    """What to do this tick. `command`: None (send nothing), 'idle' (zero commands, the handshake's
    setpoint stream) or 'track' (controller output; only ever from a fresh state)."""

    command: str | None = None
    requests: list = field(default_factory=list)  # ('interval', id, hz) | ('version',) | ('offboard',) | ('arm',) | ('disarm'[, 'force']) | ('mode', 'land'|'hold') | ('takeoff', height_m)
    mark_ground: bool = False  # TAKEOFF was entered this tick: the state now is the ground (take-off point)
    begin_mission: bool = False  # ACTIVE was entered this tick: plan the mission from the state
    begin_landing: bool = False  # stop the mission smoothly and land (LANDING or FAILSAFE)
    done: bool = False


class ServiceMachine:
    def __init__(self, cfg: MachineConfig, now: float):
        self.cfg = cfg
        self.mode = Mode.WAIT_FC
        self.mode_since = now
        self.reason = "waiting for the flight controller's heartbeat"
        self.exit_code = 0
        self.transitions: list[Transition] = []
        self._log: list[tuple[float, str, str]] = [(now, "info", f"WAIT_FC: {self.reason}")]
        self._started = now
        self._fc_seen_at: float | None = None
        self._last_heartbeat: float | None = None
        self._armed = False
        self._offboard = False
        self._fc_mode = ""
        self._last_sample: float | None = None
        self._signals = 0
        self._pending_begin_mission = False
        self._pending_begin_landing = False
        self._next_retry = -math.inf
        self._intervals = list(cfg.intervals)
        self._interval_tries = 0
        self._interval_sent_at: float | None = None
        self._failsafe_happened = False
        self._streaming_since: float | None = None  # idle setpoints streamed without a break since
        self._noted_fc_armed = False
        self._autopilot: int | None = None  # MAV_AUTOPILOT of the heartbeat
        self._version: tuple | None = None  # (major, minor, patch) from AUTOPILOT_VERSION
        self._version_tries = 0
        self._version_asked_at = -math.inf
        self._autopilot_checked = False  # the output was checked against the autopilot (or waited out)
        self._fc_failsafe = False  # the heartbeat's system_status says a failsafe is active
        self._arm_requested = False  # we asked the flight controller to arm, in this run
        self._exit_actions: list[dict] = []  # what to ask for, and confirm, after a terminal mode
        self._heartbeat_gap_noted = False
        self._landed = False
        from hexa_offboard.autopilots import handshake_plan

        self.plan = handshake_plan(None)  # PX4's until the flight controller says which it is
        self._fc_active = False  # its heartbeat says it believes it flies (system_status ACTIVE)
        self._takeoff_acked = False
        self._pending_mark_ground = False

    # -- bookkeeping ----------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """The run is over: a terminal mode, and its exit actions confirmed or timed out."""
        return self.mode in TERMINAL and not self._exit_actions

    def drain_log(self) -> list[tuple[float, str, str]]:
        out, self._log = self._log, []
        return out

    def _note(self, now, level, text):
        self._log.append((now, level, text))

    def _go(self, now: float, new: Mode, reason: str, exit_code: int | None = None) -> None:
        if self.mode in TERMINAL:
            return
        old = self.mode
        self.transitions.append(Transition(now, self.mode, new, reason))
        self._note(now, "warning" if new in TERMINAL - {Mode.DONE} or new == Mode.FAILSAFE else "info", f"{self.mode.name} -> {new.name}: {reason}")
        self.mode, self.mode_since, self.reason = new, now, reason
        self._next_retry = -math.inf
        if new == Mode.ACTIVE:
            self._pending_begin_mission = True
        if new in (Mode.LANDING, Mode.FAILSAFE):
            self._pending_begin_landing = True
        if new == Mode.FAILSAFE:
            self._failsafe_happened = True
        if new in TERMINAL:
            if exit_code is None:
                exit_code = 1 if new in (Mode.STALE_TELEMETRY, Mode.FC_LOST, Mode.HANDSHAKE_FAILED, Mode.FAULT, Mode.FC_FAILSAFE) else 0
                if new == Mode.DONE and self._failsafe_happened:
                    exit_code = 1
            self.exit_code = exit_code
            self._plan_exit(now, old)

    # -- inputs ---------------------------------------------------------------------------
    def heartbeat(self, now: float, armed: bool, offboard: bool, mode_name: str = "", autopilot: int | None = None, failsafe: bool = False, active: bool = False) -> None:
        """A HEARTBEAT from the configured flight controller (`failsafe`: its system_status is
        CRITICAL or EMERGENCY, which PX4 and ArduPilot set while a failsafe is active; `active`:
        ACTIVE, which ArduPilot sends only while it does not believe it has landed)."""
        first = self._fc_seen_at is None
        if first:
            self._fc_seen_at = now
            self._note(now, "info", f"flight controller heard (mode {mode_name or '?'}, {'armed' if armed else 'disarmed'})")
        if autopilot is not None:
            self._autopilot = autopilot
        self._last_heartbeat = now
        was_offboard, was_armed = self._offboard, self._armed
        self._armed, self._offboard, self._fc_mode, self._fc_failsafe = armed, offboard, mode_name, failsafe
        self._fc_active = active
        if self.mode in AIRBORNE:
            if not offboard and failsafe:
                self._go(now, Mode.FC_FAILSAFE, f"the flight controller's failsafe took over (now {mode_name or 'another mode'}, status critical): stopped commanding")
            elif not offboard:
                self._go(now, Mode.PILOT_TAKEOVER, f"flight controller left {self.plan.in_charge} (now {mode_name or 'another mode'}): stopped commanding")
            elif not armed:
                self._go(now, Mode.PILOT_TAKEOVER, "flight controller disarmed: stopped commanding")
        elif self.mode in (Mode.OFFBOARD, Mode.ARMING) and was_offboard and not offboard:
            self._go(now, Mode.PILOT_TAKEOVER, f"flight controller left {self.plan.in_charge} during the handshake (now {mode_name or 'another mode'})")
        elif self.mode == Mode.ARMING and was_armed and not armed:
            self._go(now, Mode.PILOT_TAKEOVER, "flight controller disarmed during the handshake")

    def ack(self, now: float, command: int, result: int, result_name: str = "") -> None:
        name = result_name or f"result {result}"
        if command == CMD_SET_MESSAGE_INTERVAL and self._interval_sent_at is not None and self._intervals:
            msg_id, hz = self._intervals[0]
            if result != RESULT_ACCEPTED:
                self._note(now, "warning", f"flight controller refused {hz:g} Hz for message {msg_id} ({name}); relying on its own rate")
            self._intervals.pop(0)
            self._interval_sent_at, self._interval_tries = None, 0
        elif command == CMD_DO_SET_MODE and self.mode == Mode.OFFBOARD and result not in (RESULT_ACCEPTED, RESULT_IN_PROGRESS):
            self._note(now, "warning", f"{self.plan.in_charge} request answered {name}; retrying")
        elif command == CMD_ARM_DISARM and self.mode == Mode.ARMING and result not in (RESULT_ACCEPTED, RESULT_IN_PROGRESS):
            self._note(now, "warning", f"arm request answered {name}; retrying")
        elif command == CMD_ARM_DISARM and self.mode in TERMINAL and result not in (RESULT_ACCEPTED, RESULT_IN_PROGRESS):
            for a in self._exit_actions:
                if a["kind"] == "disarm" and a.get("fallback"):
                    self._note(now, "warning", f"disarm answered {name} (the flight controller does not think it has landed)")
                    self._fall_back(now, a)
        elif command == CMD_NAV_TAKEOFF and self.mode == Mode.TAKEOFF:
            if result in (RESULT_ACCEPTED, RESULT_IN_PROGRESS):
                self._takeoff_acked = True
            else:
                self._note(now, "warning", f"take-off request answered {name}; retrying")

    def autopilot_version(self, now: float, autopilot: int | None, flight_sw_version: int) -> None:
        """AUTOPILOT_VERSION from the flight controller: which firmware the output is checked against."""
        from hexa_offboard.autopilots import decode_version

        if autopilot is not None:
            self._autopilot = autopilot
        if self._version is None:
            self._version = decode_version(flight_sw_version)
            self._check_autopilot(now)

    def _check_autopilot(self, now: float) -> None:
        """Before the first setpoint: refuse an output that cannot fly this autopilot."""
        from hexa_offboard.autopilots import describe, output_verdict

        if self._autopilot_checked:
            return
        self._autopilot_checked = True
        from hexa_offboard.autopilots import handshake_plan

        self.plan = handshake_plan(self._autopilot)
        refusal, warnings = output_verdict(self._autopilot, self._version, self.cfg.output)
        for w in warnings:
            self._note(now, "warning", w)
        if refusal is not None:
            self._go(now, Mode.HANDSHAKE_FAILED, f"control.output {self.cfg.output} cannot fly this flight controller: {refusal}")
        else:
            self._note(now, "info", f"flight controller is {describe(self._autopilot, self._version)}; commanding it with {self.cfg.output}")

    def signal(self, now: float, name: str = "SIGTERM") -> None:
        self._signals += 1
        if self.mode in TERMINAL:
            return
        if self.mode == Mode.ACTIVE and self.cfg.on_signal == "land" and self._signals == 1:
            self._go(now, Mode.LANDING, f"{name}: landing before shutting down")
        elif self.mode in (Mode.LANDING, Mode.FAILSAFE) and self.cfg.on_signal == "land" and self._signals == 1:
            self._note(now, "info", f"{name}: already descending; a second signal stops streaming")
        else:
            self._go(now, Mode.INTERRUPTED, f"{name}: stopped streaming")

    def fc_reboot(self, now: float) -> None:
        """The flight controller's clock went back: it rebooted, and whatever we knew of it (armed,
        mode, estimator origin) belongs to the old one. Flying: stop streaming at once (do not
        wait for its heartbeat to say disarmed); before take-off: start over."""
        # what we knew (armed, OFFBOARD) was the old one's: nothing to hand over to the new one
        self._armed = self._offboard = False
        if self.mode in AIRBORNE:
            self._go(now, Mode.FC_LOST, "flight controller rebooted (its clock went back): stopped streaming")
        elif self.mode in HANDSHAKE:
            self._go(now, Mode.WAIT_FC, "flight controller rebooted before take-off: waiting again")

    def fault(self, now: float, reason: str) -> None:
        """The shell hit an internal error: stop streaming and end the run."""
        self._go(now, Mode.FAULT, reason)

    # -- the tick -------------------------------------------------------------------------
    def tick(self, now: float, state_age: float | None, flight_complete: bool = False, landing_complete: bool = False,
             takeoff_complete: bool = False, land_request: str | None = None) -> Decision:
        """`state_age`: age of the latest usable state (None: none yet). `flight_complete`: the
        mission's flight part is over; `landing_complete`: on the ground after a landing;
        `takeoff_complete`: the autopilot's own take-off has reached the mission's height
        (HandshakePlan.takeoff_reached); `land_request`: land for this reason (the live
        setpoints' stream timed out)."""
        cfg = self.cfg
        d = Decision()
        fresh = state_age is not None and state_age <= cfg.max_state_age_s
        if state_age is not None:
            self._last_sample = now - state_age
        # time since the last telemetry sample (a reboot drops the state: the clock keeps running)
        stale_for = math.inf if self._last_sample is None else now - self._last_sample
        self._request_intervals(now, d)
        self._request_version(now, d)
        self._watch_heartbeat(now, stale_for)
        mode = self.mode
        if mode in TERMINAL:
            self._exit_step(now, d)
            d.done = self.done
            return d

        if mode == Mode.WAIT_FC:
            since = self.mode_since
            if self._fc_seen_at is None or self._last_heartbeat is None or now - self._last_heartbeat > cfg.heartbeat_timeout_s:
                if now - since > cfg.fc_timeout_s:
                    self._go(now, Mode.FC_LOST, f"no heartbeat from the flight controller within {cfg.fc_timeout_s:g} s")
            elif not self._autopilot_checked:
                pass  # asking which firmware it runs (_request_version) before streaming anything
            elif fresh:
                self._go(now, Mode.READY, "flight controller and telemetry present" + ("; streaming idle setpoints" if self.plan.stream_first else ""))
            elif now - max(since, self._fc_seen_at) > cfg.fc_timeout_s:
                self._go(now, Mode.STALE_TELEMETRY, f"no usable telemetry within {cfg.fc_timeout_s:g} s of the flight controller's heartbeat")
        elif mode in HANDSHAKE:
            self._handshake(now, d, stale_for, fresh)
        elif mode == Mode.TAKEOFF:
            self._takeoff(now, d, stale_for, fresh, takeoff_complete)
        elif mode == Mode.ACTIVE:
            if stale_for > cfg.telemetry_timeout_s:
                self._lost_telemetry(now, stale_for)
            elif flight_complete:
                self._go(now, Mode.LANDING, "mission flown; landing")
            elif land_request:
                self._go(now, Mode.LANDING, land_request)
        elif mode in (Mode.LANDING, Mode.FAILSAFE):
            limit = cfg.telemetry_lost_s if cfg.on_telemetry_loss == "descend" else cfg.telemetry_timeout_s
            if stale_for > limit:
                self._go(now, Mode.STALE_TELEMETRY, f"no telemetry for {stale_for:.2f} s while descending: stopped streaming")
            elif landing_complete:
                self._landed = True
                self._go(now, Mode.DONE, "landed" + ("; disarming" if cfg.disarm_when_done else ""))
            elif now - self.mode_since > cfg.land_timeout_s:
                self._go(now, Mode.DONE, f"landing not complete after {cfg.land_timeout_s:g} s: stopped streaming", exit_code=1)

        mode = self.mode
        if mode in HANDSHAKE and not self._armed and self.plan.stream_first:
            d.command = "idle"
            self._noted_fc_armed = False
            if self._streaming_since is None:
                self._streaming_since = now
        else:
            self._streaming_since = None
            if mode in HANDSHAKE and self._armed and not self._offboard and not self._noted_fc_armed:
                # Zero setpoints to an armed flight controller cut its motors the moment anything
                # switches it to OFFBOARD: the idle stream is for a disarmed one only.
                self._note(now, "warning", f"flight controller armed in {self._fc_mode or 'another mode'}: no setpoints and no {self.plan.in_charge} request until it disarms")
                self._noted_fc_armed = True
            elif mode in FLYING and fresh:
                d.command = "track"
        d.mark_ground, self._pending_mark_ground = self._pending_mark_ground, False
        d.begin_mission, self._pending_begin_mission = self._pending_begin_mission, False
        d.begin_landing, self._pending_begin_landing = self._pending_begin_landing, False
        if d.begin_landing and self.mode not in FLYING:
            d.begin_landing = False
        if d.begin_mission and self.mode not in FLYING:
            d.begin_mission = False
        d.done = self.done
        return d

    # -- exit actions ---------------------------------------------------------------------
    def _plan_exit(self, now: float, old: Mode) -> None:
        """What the vehicle needs from us after `old` ended in a terminal mode."""
        cfg = self.cfg
        if self.mode in (Mode.PILOT_TAKEOVER, Mode.FC_FAILSAFE) and old in AIRBORNE:
            return  # someone else flies it now: never fight them
        if old in FLYING and self.mode == Mode.DONE and self._landed:
            if cfg.disarm_when_done:
                # Our landing test is a position: the vehicle may still be a few centimetres up,
                # and PX4 refuses a disarm until its land detector agrees. If it refuses, or
                # stays armed, hand it over to LAND: its own descent ends in its automatic
                # disarm, stabilised all the way (silence would be its offboard-loss failsafe).
                self._exit_actions.append({"kind": "disarm", "why": "landed", "force": self.plan.force_disarm_landed, "fallback": "land"})
        elif old in AIRBORNE and self._armed:
            # stopping in the air (or not sure it is on the ground): hand over explicitly
            self._exit_actions.append({"kind": "mode", "name": cfg.handover, "why": self.mode.name})
        elif old not in AIRBORNE and self._armed and self._arm_requested:
            # armed by us and never flown: never leave it armed on the ground
            self._exit_actions.append({"kind": "disarm", "why": f"{self.mode.name} before take-off"})
        for a in self._exit_actions:
            a["since"], a["next"] = now, now
            what = f"hand-over to {a['name'].upper()}" if a["kind"] == "mode" else "disarm"
            self._note(now, "info", f"{what}: asking the flight controller ({a['why']})")

    def _exit_step(self, now: float, d: Decision) -> None:
        cfg = self.cfg
        for a in list(self._exit_actions):
            heard_since = self._last_heartbeat is not None and self._last_heartbeat > a["since"]
            if a["kind"] == "mode":
                confirmed = heard_since and (not self._offboard or not self._armed)
                what = f"hand-over to {a['name'].upper()}"
            else:
                confirmed = heard_since and not self._armed
                what = "disarm"
            if confirmed:
                self._note(now, "info", f"{what} confirmed by the flight controller (now {self._fc_mode or 'another mode'}, {'armed' if self._armed else 'disarmed'})")
                self._exit_actions.remove(a)
                if a["kind"] == "disarm":  # disarmed: a LAND asked for meanwhile has nothing left to do
                    self._exit_actions = [b for b in self._exit_actions if not b.get("after_disarm")]
                continue
            if a.get("fallback") and now - a["since"] > cfg.landed_disarm_wait_s:
                self._note(now, "warning", f"still armed {cfg.landed_disarm_wait_s:g} s after the disarm request")
                self._fall_back(now, a)
            elif now - a["since"] > cfg.handover_timeout_s:
                self._note(now, "warning", f"{what} not confirmed within {cfg.handover_timeout_s:g} s: its own failsafe (COM_OF_LOSS_T) is what remains")
                self._exit_actions.remove(a)
            elif now >= a["next"]:
                if a["kind"] == "mode":
                    d.requests.append(("mode", a["name"]))
                else:
                    d.requests.append(("disarm", "force") if a.get("force") else ("disarm",))
                a["next"] = now + cfg.handshake_retry_s

    def _fall_back(self, now: float, disarm: dict) -> None:
        """The landed disarm did not take: ask for the fallback mode (once), keep asking to disarm."""
        name = disarm.pop("fallback")
        self._note(now, "info", f"hand-over to {name.upper()}: asking the flight controller (landed, but still armed)")
        self._exit_actions.append({"kind": "mode", "name": name, "why": "landed, still armed", "since": now, "next": now, "after_disarm": True})

    def _watch_heartbeat(self, now, stale_for=math.inf):
        cfg = self.cfg
        if self._last_heartbeat is None or now - self._last_heartbeat <= cfg.heartbeat_timeout_s:
            self._heartbeat_gap_noted = False
            return
        silent = now - self._last_heartbeat
        if self.mode in FLYING and stale_for <= cfg.telemetry_timeout_s and silent <= 2.0 * cfg.heartbeat_timeout_s:
            # Its telemetry still comes: the flight controller is alive, only heartbeats are being
            # lost (at 1 Hz, three in a row on a lossy link). Ride it out for as long again; a
            # mode change by the pilot cannot be seen meanwhile, so not for ever.
            if not self._heartbeat_gap_noted:
                self._note(now, "warning", f"no heartbeat for {silent:.1f} s but telemetry flows: going on for up to {2 * cfg.heartbeat_timeout_s:g} s without one")
                self._heartbeat_gap_noted = True
            return
        if self.mode == Mode.TAKEOFF:
            self._go(now, Mode.FC_LOST, f"no heartbeat for {silent:.1f} s during the autopilot's take-off: stopped")
        elif self.mode in FLYING:
            if cfg.on_fc_lost == "descend" and self.mode == Mode.ACTIVE:
                self._go(now, Mode.FAILSAFE, f"no heartbeat for {silent:.1f} s: controlled descent")
            elif cfg.on_fc_lost != "descend":
                self._go(now, Mode.FC_LOST, f"no heartbeat for {silent:.1f} s: stopped streaming")
        elif self.mode in HANDSHAKE:
            self._go(now, Mode.WAIT_FC, f"no heartbeat for {silent:.1f} s before take-off: waiting again")

    def _lost_telemetry(self, now, stale_for):
        if self.cfg.on_telemetry_loss == "descend":
            self._go(now, Mode.FAILSAFE, f"no telemetry for {stale_for:.2f} s: controlled descent while telemetry allows")
        else:
            self._go(now, Mode.STALE_TELEMETRY, f"no telemetry for {stale_for:.2f} s: stopped streaming (the flight controller's failsafe takes over)")

    def _handshake(self, now, d, stale_for, fresh):
        cfg = self.cfg
        if stale_for > cfg.telemetry_timeout_s:
            self._go(now, Mode.WAIT_FC, f"no telemetry for {stale_for:.2f} s before take-off: waiting again")
            return
        plan = self.plan
        name = plan.in_charge
        if self._armed and self._offboard and fresh:  # the mission is planned from this state
            if plan.takeoff_first:
                self._pending_mark_ground = True
                self._takeoff_acked = False
                self._go(now, Mode.TAKEOFF, f"armed in {name}: asking {plan.name} to take off to {cfg.takeoff_height_m:g} m")
            else:
                self._go(now, Mode.ACTIVE, f"armed and in {name}: flying the mission")
            return
        mode = self.mode
        if mode == Mode.READY:
            if self._offboard:
                if cfg.auto_arm:
                    self._go(now, Mode.ARMING, f"in {name}; asking to arm")
                elif now - self._next_retry > 5.0:
                    self._note(now, "info", f"in {name}, waiting for the pilot to arm")
                    self._next_retry = now
            elif cfg.auto_offboard:
                streamed = -math.inf if self._streaming_since is None else now - self._streaming_since
                if not plan.stream_first:
                    self._go(now, Mode.OFFBOARD, f"asking for {name}")
                elif streamed >= cfg.stream_before_offboard_s:
                    self._go(now, Mode.OFFBOARD, f"setpoints streamed for {streamed:.2f} s; asking for {name}")
            elif now - self._next_retry > 10.0:
                what = "streaming idle setpoints; " if plan.stream_first else ""
                self._note(now, "info", f"{what}waiting for the pilot to switch to {name} and arm")
                self._next_retry = now
        elif mode == Mode.OFFBOARD:
            if self._offboard:
                if cfg.auto_arm:
                    self._go(now, Mode.ARMING, f"{name} confirmed; asking to arm")
                elif now - self._next_retry > 5.0:
                    self._note(now, "info", f"{name} confirmed; waiting for the pilot to arm")
                    self._next_retry = now
            elif now - self.mode_since > cfg.handshake_timeout_s:
                self._go(now, Mode.HANDSHAKE_FAILED, f"{name} not confirmed within {cfg.handshake_timeout_s:g} s")
            elif now - self._next_retry >= cfg.handshake_retry_s and not self._armed:
                d.requests.append(("offboard",))
                self._next_retry = now
        if self.mode == Mode.ARMING:
            offboard_fresh = self._offboard and self._last_heartbeat is not None and now - self._last_heartbeat <= ARM_HEARTBEAT_FRESH_S
            if now - self.mode_since > cfg.handshake_timeout_s:
                self._go(now, Mode.HANDSHAKE_FAILED, f"arming not confirmed within {cfg.handshake_timeout_s:g} s")
            elif now - self._next_retry >= cfg.handshake_retry_s and offboard_fresh:
                # only on a fresh OFFBOARD confirmation: arming on a stale one after a heartbeat
                # gap armed a flight controller that had meanwhile left OFFBOARD, on the ground
                d.requests.append(("arm",))
                self._arm_requested = True
                self._next_retry = now

    def _takeoff(self, now, d, stale_for, fresh, takeoff_complete):
        """The autopilot takes off itself (its heartbeat already watched for the pilot): ask for the
        take-off until it is accepted; ACTIVE once it says it flies and the vehicle hovers at the
        height. Nothing is streamed meanwhile."""
        cfg = self.cfg
        if stale_for > cfg.telemetry_timeout_s:
            self._go(now, Mode.STALE_TELEMETRY, f"no telemetry for {stale_for:.2f} s during the autopilot's take-off")
        elif takeoff_complete and fresh and self._fc_active:
            self._go(now, Mode.ACTIVE, f"{self.plan.name} took off and says it flies: flying the mission from this hover")
        elif now - self.mode_since > cfg.handshake_timeout_s:
            self._go(now, Mode.HANDSHAKE_FAILED, f"take-off to {cfg.takeoff_height_m:g} m not done within {cfg.handshake_timeout_s:g} s")
        elif not self._takeoff_acked and now - self._next_retry >= cfg.handshake_retry_s:
            d.requests.append(("takeoff", cfg.takeoff_height_m))
            self._next_retry = now

    def _request_version(self, now, d):
        """AUTOPILOT_VERSION, asked for once a second up to three times; then go on without it."""
        if self._autopilot_checked or self._fc_seen_at is None or self.mode in TERMINAL:
            return
        if now - self._fc_seen_at >= self.cfg.version_wait_s:
            self._note(now, "warning", f"no AUTOPILOT_VERSION within {self.cfg.version_wait_s:g} s; judging the flight controller by its heartbeat alone")
            self._check_autopilot(now)
        elif now - self._version_asked_at >= 1.0 and self._version_tries < INTERVAL_TRIES:
            d.requests.append(("version",))
            self._version_asked_at = now
            self._version_tries += 1

    def _request_intervals(self, now, d):
        """One SET_MESSAGE_INTERVAL in flight at a time (COMMAND_ACK does not say which one)."""
        if not self._intervals or self._fc_seen_at is None or self.mode in TERMINAL:
            return
        if self._interval_sent_at is not None and now - self._interval_sent_at < 1.0:
            return
        msg_id, hz = self._intervals[0]
        if self._interval_tries >= INTERVAL_TRIES:
            self._note(now, "warning", f"no answer to the {hz:g} Hz request for message {msg_id}; relying on the flight controller's rate")
            self._intervals.pop(0)
            self._interval_tries = 0
            self._interval_sent_at = None
            if not self._intervals:
                return
            msg_id, hz = self._intervals[0]
        d.requests.append(("interval", msg_id, hz))
        self._interval_sent_at = now
        self._interval_tries += 1
