"""The offboard service's asyncio shell: link, fixed-rate loop, logs. All decisions are made by
the pure parts (ServiceMachine, TelemetryDecoder, Mission, controller, allocator, motor map);
this module moves bytes and time between them.

The loop runs on absolute deadlines t_k = t_0 + k / rate. Between two ticks the thread sleeps
(time.sleep: asyncio's selector would round the timeout up to whole milliseconds, and every
datagram would wake it) until a learnt margin before the deadline, reads what arrived, gives the
event loop its turn and spins the rest (RealClock): one wake-up a tick, however much telemetry
came; a tick starts late by what reading took beyond the margin (tens to a couple of hundred
microseconds), never early.
A deadline missed by more than a period is skipped, not caught up in a burst (counted in
`missed`). Each tick: the latest state and its age (never a command from a stale one), the
reference, the controller's wrench, the allocation, the motor map, one actuator message; the
heartbeat (1 Hz) goes out from the same loop, so a stalled loop also stops the heartbeat.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import time
from dataclasses import asdict

import numpy as np

from hexa_offboard.config import Deployment, gravity_vector, link_warnings, machine_config
from hexa_offboard.flightlog import FlightLog, TickRow, columns, phase_code
from hexa_offboard.interaction import STATE_NAMES, ContactController, ContactStats, WrenchObserver
from hexa_offboard.logfile import RecordFile, write_atomically
from hexa_offboard.mavlink.codec import HANDLED_MESSAGES, Encoder, TelemetryDecoder, ack_name, message_ids
from hexa_offboard.mavlink.connection import open_link
from hexa_offboard.mavlink.fastpath import make_receiver
from hexa_offboard.mavlink.receiver import new_mavlink
from hexa_offboard.mavlink.tlog import TlogWriter
from hexa_offboard.mission import Mission
from hexa_offboard.outputs import make_output
from hexa_offboard.paths import new_run_folder
from hexa_offboard.se3 import quat_from_rot_flat
from hexa_offboard.autopilots import mode_command
from hexa_offboard.service import CMD_DO_SET_MODE, FLYING, Mode, ServiceMachine
from hexa_offboard.signing import SigningConfig, apply_signing
from hexa_offboard.spin import SpinMargin
from hexa_offboard.stats import Histogram
from hexa_offboard.step import ControlStep
from hexa_offboard.verdict import FlightJudge, Limits

MSG_ID_SYSTEM_TIME = 2  # the lockstep simulator's step marker (sim/server.py)
SPIN_MARGIN_S = 0.00008  # the most the wait spins (RealClock.spin learns less when it can)
DRAIN_PER_WAIT = 256  # the wait reads at most this many datagrams a tick,
READ_SHARE = 0.25  # and for at most this share of the control period (each read checks the time),
READ_BUDGET_S = 0.001  # or this long when RealClock is not told the period
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
_SIGNALS = (signal.SIGINT, signal.SIGTERM)
STATUSTEXT_PER_S = 20
# who ended the flight, by final mode (summary.json `ended_by`): the mission, the pilot, the
# flight controller's own failsafe; every other terminal mode is the service stopping
ENDED_BY = {"DONE": "mission", "PILOT_TAKEOVER": "pilot", "FC_FAILSAFE": "flight_controller"}


def _set_timer_slack(ns: int = 1000) -> None:
    """Linux adds up to 50 us of 'timer slack' to every sleep; ask for less (harmless elsewhere)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(29, ns, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


class RealClock:
    """time.monotonic, and a wait that wakes once a tick and never returns before its deadline.

    The wait sleeps the thread (not the event loop) until a margin before the deadline, so
    datagrams that arrive meanwhile wait in the socket instead of waking the process once
    each (a wake-up costs 40-50 us of CPU here, more than parsing the datagram). It then reads them all
    (UdpLink.drain: the kernel's arrival stamps keep the state's age true), gives the loop two
    turns (other links, live setpoints, signals and timers run there, once a tick), and spins
    the rest of the margin. The margin is learnt (hexa_offboard.spin) from how late that work
    finishes after the planned wake-up: the sleep's overshoot plus the reading.
    """

    now = staticmethod(time.monotonic)
    link_time = True  # the links' rx_time is in this clock's seconds: the state's age uses it
    _link = None

    def __init__(self, period: float | None = None):
        self.spin = SpinMargin(hi=SPIN_MARGIN_S)
        # reading stops after this long: a flood cannot hold the tick for more than a quarter
        # period (at 250 Hz, 2-5 datagrams a tick take 0.1-0.2 ms on this VM's cold caches)
        self.read_budget = READ_SHARE * period if period else READ_BUDGET_S

    def attach(self, link) -> None:
        self._link = link
        if hasattr(link, "unlisten"):  # a UDP link: this wait reads it, the event loop no longer wakes for it
            link.unlisten()

    async def wait_until(self, deadline: float) -> None:
        wake = deadline - self.spin.value
        remaining = wake - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)  # the tick's one wake-up
        drain = getattr(self._link, "drain", None)
        if drain is not None:  # what came since the last tick, oldest first
            drain(DRAIN_PER_WAIT, time.monotonic() + self.read_budget)
        # asyncio's selector loop resumes this task before the read callbacks it has just
        # queued, so yield twice
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        if remaining > 0:
            self.spin.observe(time.monotonic() - wake)
        while time.monotonic() < deadline:
            pass


class LockstepClock:
    """Simulated time for `sim --lockstep`, where every datagram the service sends advances the
    simulator by exactly one step (`sim --lockstep-step`, which must equal 1 / control.rate_hz).

    now() = step x (datagrams sent + ticks that sent nothing): the simulator's time since our
    first datagram, once the first one has gone (a tick that sends nothing, before there is a peer,
    still counts a step so that timeouts run without a simulator; so does the wait before the
    first tick, which puts the first tick on its deadline). The simulator
    runs on a grid of whole steps, and the telemetry it sends while handling our n-th datagram
    is stamped inside step k0 + n - 1 (at its start for a stream as fast as the steps, up to a
    physics period before its end for a slower one, such as PX4's default 30 Hz position). So
    after sending, wait_until() waits until telemetry stamped inside the step of our latest
    datagram has arrived (and every datagram already in the socket has been read): each tick
    then sees the state that the previous command led to, on any machine at any load. k0 is
    estimated as the largest stamp's step - (n_at_receipt - 1) seen (exact once a reply arrives
    with nothing in flight). A step with no telemetry due answers nothing: the wait gives up after
    REPLY_TIMEOUT_S of wall time. `pulse`: the service sends a heartbeat on a tick that sent
    nothing else, because a silent service would stop the simulator's clock; a tick that could
    send nothing at all (no peer yet) still counts one step, so timeouts run without a simulator.
    """

    REPLY_TIMEOUT_S = 0.01
    MARKER_TIMEOUT_S = 2.0  # a simulator that sends step markers but stops: give it this once
    pulse = True
    one_datagram_per_tick = True  # the service coalesces a tick's packets: one tick, one step

    def __init__(self, step: float, step_markers: bool = True):
        """`step_markers`: the simulator sends them (ours does); False: telemetry stamps only."""
        self.step = step
        self._n = 0  # datagrams sent: the simulator's steps, what its telemetry is matched against
        self._idle = 0  # ticks that sent nothing: time passes for the service's timeouts only
        self._n_at_wait = 0
        self._k0 = -math.inf  # the simulator's step index at our first datagram (lower bound)
        self._stamp = -math.inf  # step index of the latest telemetry stamp
        self._event = None
        # Step markers (sim/server.py): the simulator's time at the end of each step it took on one
        # of our datagrams. The first one anchors the mapping: it answers our first datagram (the
        # simulator answers every one, in order), so the step of our n-th datagram ends at
        # t_a + (n - n_a) step with n_a = 1, and a lost or late marker can never be taken for the
        # one we wait for. (Anchoring on the datagrams sent by the time the first marker arrives
        # is wrong by one whenever that marker took longer than REPLY_TIMEOUT_S: every later tick
        # then ran a step early, on the previous step's telemetry.) If our first datagrams were
        # lost (no simulator yet) the anchor is late: a wait then times out although a marker came
        # after our latest datagram, and the mapping is re-anchored on it (exact: nothing in flight).
        self._marker_anchor = None  # (t_a, n_a)
        self._marker_t = -math.inf  # the latest marker's time
        self._marker_n = 0  # datagrams sent when the latest marker arrived
        self._marker_silent = False  # a marker wait timed out: short waits until one comes again
        # Until the first marker, the first datagram's wait is for that marker (its step's
        # telemetry arrives before it, and ticking on that would set the anchor a datagram late);
        # a simulator that sends none is known after MARKER_TIMEOUT_S, then telemetry stamps rule.
        self._markers_absent = not step_markers

    def now(self) -> float:
        return (self._n + self._idle) * self.step

    def on_send(self) -> None:
        self._n += 1

    def on_receive(self) -> None:
        pass

    def observe(self, fc_time: float) -> None:
        # Only the step a stamp falls in says which datagram it answers: an estimate from the
        # raw stamp would keep the latest phase inside a step and wait out the timeout on
        # every tick whose telemetry came earlier in its step.
        k = math.floor(fc_time / self.step + 1e-6)
        self._stamp = max(self._stamp, k)
        self._k0 = max(self._k0, k - (self._n - 1))
        if self._event is not None and self._caught_up():
            self._event.set()

    def on_step_marker(self, t: float) -> None:
        """The simulator finished a step (ending at simulated time t) and sent all it produced."""
        anchor = self._marker_anchor
        if anchor is None:
            self._marker_anchor = (t, 1)  # the simulator answers every datagram, in order
        elif t > anchor[0] + (self._n - anchor[1] + 0.5) * self.step:
            # A marker can never answer a datagram not sent yet: one later than our latest
            # datagram's step means the simulator stepped for someone else too; re-anchor on it.
            self._marker_anchor = (t, self._n)
        if t >= self._marker_t:
            self._marker_t = t
            self._marker_n = self._n
        if self._event is not None and self._caught_up():
            self._event.set()

    def _caught_up(self) -> bool:
        if self._marker_anchor is not None:  # step markers: exact, whatever the machine's load
            t_a, n_a = self._marker_anchor
            caught = self._marker_t >= t_a + (self._n - n_a - 0.5) * self.step
            if caught:
                self._marker_silent = False
            return caught
        if not self._markers_absent and self._n > 0:  # the first marker decides
            return False
        if self._k0 == -math.inf:  # no telemetry yet: wait for the first answer
            return False
        return self._stamp >= self._k0 + self._n - 1

    async def wait_until(self, deadline: float) -> None:
        """Returns once the step's telemetry is in. The event loop reads the UDP link
        (UdpLink.listen) a burst at a time (up to DRAIN_PER_CALLBACK datagrams in one callback),
        so the datagrams the simulator sent before the awaited one have been read by then."""
        if self._event is None:
            self._event = asyncio.Event()
        if self._n == self._n_at_wait:  # nothing sent last tick (no peer yet): time still passes
            self._idle += 1
        self._n_at_wait = self._n
        if not self._caught_up():
            self._event.clear()
            # With markers the wait is for the step's end, not for a guess at it: long, unless
            # the markers have stopped (then ticks go on at the short timeout until one returns).
            markers = self._marker_anchor is not None
            first = not markers and not self._markers_absent and self._n > 0
            timeout = self.MARKER_TIMEOUT_S if first or (markers and not self._marker_silent) else self.REPLY_TIMEOUT_S
            try:
                await asyncio.wait_for(self._event.wait(), timeout)
            except asyncio.TimeoutError:
                if markers and self._marker_n == self._n:
                    # a marker came after our latest datagram, yet not the awaited one: the
                    # anchor is late (early datagrams lost); the latest marker answers the latest
                    self._marker_anchor = (self._marker_t, self._n)
                else:
                    self._marker_silent = markers  # a cut, or the simulator is gone
                self._markers_absent = self._markers_absent or (first and self._marker_anchor is None)


class OffboardService:
    """`await OffboardService(deployment).run()` -> exit code. `out` receives status lines."""

    def __init__(self, dep: Deployment, log_dir: str | None = None, out=None, clock=None, install_signals: bool = True, plan=None):
        """`plan`: the mission's commands (hexa_offboard.mission records); None flies the YAML
        mission (mission.commands_from_config), [] waits for the API's (hexa_offboard/api.py)."""
        self.dep = dep
        self.out = out if out is not None else (lambda line: print(line, flush=True))
        self.clock = clock or RealClock(period=1.0 / dep.control.rate_hz)
        self.install_signals = install_signals
        self._observe = getattr(self.clock, "observe", None)
        self._pulse = getattr(self.clock, "pulse", False)
        self._link_time = getattr(self.clock, "link_time", False)
        self._on_send = getattr(self.clock, "on_send", None)
        self._on_receive = getattr(self.clock, "on_receive", None)
        self._on_step_marker = getattr(self.clock, "on_step_marker", None)  # lockstep only
        # Lockstep: every datagram is a simulator step, so a tick's packets (command, heartbeat,
        # requests) go out as one datagram; otherwise a heartbeat tick would cost two steps and
        # the service would fall a step behind its own schedule once a second.
        self._outbox = [] if getattr(self.clock, "one_datagram_per_tick", False) else None
        af = dep.airframe
        self.n = af.n_rotors
        self.gravity = gravity_vector(dep)
        self.output = make_output(dep.control.output, af, dep.control.attitude_thrust)
        self.step = ControlStep(af, dep.control.gains, self.gravity, self.output)
        self.controller = self.step.controller
        ic = dep.control.interaction
        self.mission = Mission(dep.mission, plan, ic)
        self.live = None  # live setpoints (hexa_offboard/setpoints.py), if enabled
        self.setpoint_endpoint = None
        self.cpu_latency = None  # the PM QoS request (control.cpu_wake_latency_us), if asked for
        if dep.setpoints.enabled:
            from hexa_offboard.errors import ConfigError
            from hexa_offboard.setpoints import LiveSetpoints, bounds_from_airframe

            sp = dep.setpoints
            try:
                bounds = bounds_from_airframe(af, float(self.gravity[2]), sp.max_speed_m_s, math.radians(sp.max_rate_deg_s), sp.reference_share, sp.torque_share)
            except ValueError as exc:
                raise ConfigError(str(exc), source=dep.source, key="setpoints") from None
            self.live = LiveSetpoints(sp, bounds, dep.link.system_id, dep.link.component_id)
        self.tick_hooks = []  # f(now) after every tick (the API's waiters and telemetry)
        # The external wrench observer runs on every flight (its estimate is logged); the force
        # layer only on a contact mission (hexa_offboard.interaction, docs/interaction.md).
        self.observer = WrenchObserver(af.mass, af.inertia, self.gravity, af.effectiveness, ic.observer_bandwidth_rad_s, ic.motor_time_constant_s)
        tr = dep.mission.trajectory
        self.contact = ContactController(ic, tr.surface_normal, tr.force_n, tr.hold_s) if tr.type == "contact" else None
        self._contact_stats = ContactStats()
        self._last_track_t = None
        mm = getattr(self.output, "motors", None)  # per-motor output: its MotorMap
        self._sent_thrusts = None if mm is None else mm.command_to_thrust_list
        v = dep.verdict
        self.judge = FlightJudge(Limits(v.max_position_error_m, v.max_attitude_error_deg, v.max_saturated_fraction, v.max_touchdown_speed_m_s))
        link = dep.link
        self.mav = new_mavlink(link.system_id, link.component_id)
        self.signing = apply_signing(self.mav, link.signing or SigningConfig(), time.time())
        self.decoder = TelemetryDecoder(dep.telemetry.source, link.fc_system_id, link.fc_component_id, dep.telemetry.max_skew_s)
        a = dep.control.actuator
        self.encoder = Encoder(self.mav, a.target_system or link.fc_system_id or 0, a.target_component or link.fc_component_id, a.group)
        self.log_dir = log_dir if log_dir is not None else dep.logging.dir
        self.run_dir = None
        self.tlog = None
        self.flight_log = None
        self.events = None
        self.receiver = None
        self.link = None
        self.machine = None
        # measurements
        self._log_failures = {}  # log file name -> why it stopped
        self._fc_pinned = False
        self._text_window = [-math.inf, 0]  # start of the current second, STATUSTEXTs in it
        self.statustext_suppressed = 0
        self.ticks = 0
        self._first_tick_at = self._last_tick_at = None
        self.commands_sent = 0
        self.skipped_stale = 0
        self.missed = 0
        self.lateness = Histogram()
        self.state_age = Histogram()
        self.compute = Histogram()
        self.saturated_ticks = 0
        self.tracked_ticks = 0
        self._last_err = None  # (position m, attitude deg) of the latest tracked tick: status line, API state
        self._ref_att = ((), ())  # the logged reference attitude and its quaternion
        self._ground = None  # NED position where the autopilot's own take-off began (HandshakePlan.takeoff_first)
        self.log_columns = columns(self.n, self.output.columns)
        self.row = TickRow(self.log_columns, self.n)

    # ------------------------------------------------------------------ set-up, tear-down
    def _open_logs(self) -> None:
        lc = self.dep.logging
        path = new_run_folder(self.log_dir, "flight")
        self.run_dir = path
        self.events = RecordFile(os.path.join(path, "events.log"))
        header = [
            f"deployment {os.path.abspath(self.dep.source)}; airframe {self.dep.airframe.name}; link {self.dep.link.endpoint.text}",
            f"control {self.dep.control.rate_hz:g} Hz; telemetry {self.dep.telemetry.source}; started {time.strftime('%Y-%m-%d %H:%M:%S')}",
            "world NED, body FRD; t_s is the service's clock since start",
            "thrust_min_N: " + ",".join(f"{x:g}" for x in self.dep.airframe.thrust_min),
            "thrust_max_N: " + ",".join(f"{x:g}" for x in self.dep.airframe.thrust_max),
        ]
        if self.contact is not None:
            header.append("contact_normal: " + ",".join(f"{x:.9g}" for x in self.contact.n))
        if lc.flight_log:
            self.flight_log = FlightLog(os.path.join(path, "flight.csv"), self.n, header, cols=self.log_columns)
        if lc.tlog:
            self.tlog = TlogWriter(os.path.join(path, "flight.tlog"))

    def _event(self, now: float, level: str, text: str) -> None:
        line = f"{now - self.t0:9.3f} {level:7s} {text}"
        if self.events is not None:
            self.events.append((line + "\n").encode("utf-8", "replace"))
            self.events.flush()  # events are few, and the ones before a crash matter most
        if level != "debug":
            self.out(f"hexa-offboard run: {text}")

    def _drain_machine_log(self) -> None:
        for t, level, text in self.machine.drain_log():
            self._event(t, level, text)

    # ------------------------------------------------------------------ receive side
    def _on_data(self, data: bytes, addr, rx_time: float) -> None:
        try:
            self.receiver.feed(data, addr, rx_time if self._link_time else self.clock.now(), self.link_datagram)
        except Exception as exc:  # a bug in the receive path drops the datagram, never the loop
            c = self.receiver.counters
            c.parser_errors += 1
            if c.parser_errors <= 3:  # then only counted (summary.json rx.parser_errors)
                self._event(self.clock.now(), "error", f"internal error receiving a datagram: {exc!r}; dropped")
        if self._on_receive is not None:
            self._on_receive()

    def _on_message(self, msg, addr, rx_time: float) -> None:
        if self._on_step_marker is not None and msg.get_msgId() == MSG_ID_SYSTEM_TIME and msg.time_unix_usec == 0:
            if msg.get_srcSystem() == self.decoder.fc_system_id and msg.get_srcComponent() == self.decoder.fc_component_id:
                self._on_step_marker(msg.time_boot_ms * 1e-3)
                return
        ev = self.decoder.handle(msg, rx_time)
        if ev is None:
            return
        kind = ev.kind
        if kind in ("state", "estimator_reset", "fc_reboot") and ev.data is not None and self._observe is not None:
            self._observe(ev.data.fc_time)
        if kind == "state":
            return
        if kind == "heartbeat" and not self._fc_pinned:
            # The destination is the address of the flight controller's first heartbeat, for good:
            # no later packet, genuine or forged, moves it (the link drops other sources).
            self._fc_pinned = True
            how = self.link.pin(addr)
            if getattr(self.receiver, "kernel_filter", False) and hasattr(self.link, "filter_ids"):  # UDP: the kernel drops other systems' datagrams
                how += "; " + self.link.filter_ids(self.decoder.fc_system_id, self.decoder.fc_component_id)
            link_id = self.decoder.fc_link_id
            ids = f"{self.decoder.fc_system_id}/{self.decoder.fc_component_id}" + (f", signing link {link_id}" if link_id is not None else "")
            self._event(rx_time, "info", f"flight controller {ids} pinned: {how}")
        if kind == "heartbeat":
            hb = ev.data
            if self.encoder.target_system == 0:
                self.encoder.target_system = self.decoder.fc_system_id
            self.machine.heartbeat(rx_time, hb.armed, hb.offboard, hb.mode_name(), hb.autopilot, hb.failsafe, hb.active)
        elif kind == "ack":
            command, result = ev.data
            self.machine.ack(rx_time, command, result, ack_name(result))
        elif kind == "version":
            self.machine.autopilot_version(rx_time, *ev.data)
        elif kind == "statustext":
            severity, text = ev.data
            # at most STATUSTEXT_PER_S a second reach the terminal and events.log: a flood of them
            # (a garbled or hostile link) must not bury the service's own lines or fill the disk
            if rx_time - self._text_window[0] >= 1.0:
                self._text_window = [rx_time, 0]
            self._text_window[1] += 1
            if self._text_window[1] <= STATUSTEXT_PER_S:
                self._event(rx_time, "info" if severity > 4 else "warning", f"flight controller says: {text}")
            else:
                self.statustext_suppressed += 1
        elif kind == "fc_reboot":
            self._event(rx_time, "warning", "flight controller clock went back: it rebooted; held telemetry dropped")
            self.machine.fc_reboot(rx_time)
        elif kind == "estimator_reset":
            self._event(rx_time, "warning", f"estimator reset (ODOMETRY reset_counter {ev.data.reset_counter})")

    def _handler_error(self, msg, exc) -> None:
        self._event(self.clock.now(), "error", f"internal error handling {msg.get_type()}: {exc!r}")

    # ------------------------------------------------------------------ send side
    def _send(self, buf: bytes) -> bool:
        if self._outbox is not None:
            self._outbox.append(buf)
            return True  # the tick's _flush_outbox() tells whether it went
        return self._transmit([buf])

    def _flush_outbox(self) -> bool:
        """Send what the tick queued as one datagram (lockstep); True if it went (or nothing was queued)."""
        if not self._outbox:
            return True
        bufs, self._outbox = self._outbox, []
        return self._transmit(bufs)

    def _transmit(self, bufs) -> bool:
        ok = self.link.send(bufs[0] if len(bufs) == 1 else b"".join(bufs))
        if ok:
            if self.tlog is not None:
                for buf in bufs:
                    self.tlog.write(None, buf)
            if self._on_send is not None:
                self._on_send()
        return ok

    def _request(self, now: float, req: tuple) -> None:
        kind = req[0]
        enc = self.encoder
        if kind == "interval":
            self._send(enc.set_message_interval(req[1], req[2]))
            self._event(now, "debug", f"requested message {req[1]} at {req[2]:g} Hz")
        elif kind == "version":
            self._send(enc.request_autopilot_version())
        elif kind == "offboard":
            hb = self.decoder.heartbeat
            self._send(enc.command_long(CMD_DO_SET_MODE, *mode_command(hb.autopilot if hb else None, "offboard")))
        elif kind == "arm":
            self._send(enc.arm(True))
        elif kind == "disarm":
            self._send(enc.arm(False, force=req[1:] == ("force",)))
        elif kind == "takeoff":
            self._send(enc.takeoff(req[1]))
        elif kind == "mode":
            hb = self.decoder.heartbeat
            self._send(enc.command_long(CMD_DO_SET_MODE, *mode_command(hb.autopilot if hb else None, req[1])))

    # ------------------------------------------------------------------ the loop
    async def run(self) -> int:
        _set_timer_slack()
        clock = self.clock
        self.t0 = clock.now()
        self._open_logs()
        self.machine = ServiceMachine(machine_config(self.dep), self.t0)
        # what _on_message passes to the decoder, and the lockstep simulator's step markers:
        # the fast path skips every other message of the FC unparsed (still checked and tlogged)
        reads = message_ids(HANDLED_MESSAGES | {"SYSTEM_TIME"})
        self.receiver = make_receiver(self.mav, self._on_message, self.tlog, self._handler_error, self.decoder, self.signing, reads=reads)
        ep = self.dep.link.endpoint
        self.link_datagram = ep.datagram
        loop = asyncio.get_running_loop()
        try:
            self.link = await open_link(ep, self._on_data)
        except Exception:
            self._close_logs()
            raise
        if self.live is not None:
            from hexa_offboard.setpoints import SetpointEndpoint

            try:
                self.setpoint_endpoint = await SetpointEndpoint.open(self.dep.setpoints, self.live, self.clock.now, self.dep.link.system_id, self.dep.link.component_id)
            except Exception:
                self.link.close()
                self._close_logs()
                raise
        if hasattr(clock, "attach"):
            clock.attach(self.link)
        where = ep.describe()
        local = getattr(self.link, "local_address", None)
        if ep.kind == "udpin" and local:
            where = f"listening on UDP {local[0]}:{local[1]}"
        self._event(self.t0, "info", f"link open: {where}; control at {self.dep.control.rate_hz:g} Hz; logs in {self.run_dir}")
        if self.signing.enabled:
            self._event(self.t0, "info", self.signing.cfg.describe())
        if self.setpoint_endpoint is not None:
            host, port = self.setpoint_endpoint.local_address[:2]
            self._event(self.t0, "info", f"live setpoints on UDP {host}:{port}; reference bounds: {self.live.bounds.how}")
        for warning in link_warnings(self.dep):
            self._event(self.t0, "warning", warning)
        if self.install_signals:
            for sig in _SIGNALS:
                loop.add_signal_handler(sig, self._on_signal, sig.name)
        try:
            if self.dep.control.cpu_wake_latency_us is not None and isinstance(clock, RealClock):  # simulated time has no idle cores to keep
                from hexa_offboard.cpulatency import CpuLatencyRequest

                self.cpu_latency = CpuLatencyRequest(self.dep.control.cpu_wake_latency_us)
                said = self.cpu_latency.open()
                self._event(self.t0, "info" if self.cpu_latency.held else "warning", said)
            await self._loop()
        finally:
            if self.cpu_latency is not None:  # first: it holds every CPU of the machine out of its idle states
                self.cpu_latency.close()
            if self.install_signals:
                for sig in _SIGNALS:
                    loop.remove_signal_handler(sig)
            self._drain_machine_log()
            self.link.close()
            if self.setpoint_endpoint is not None:
                self.setpoint_endpoint.close()
            self._finish()
        return self.exit_code()

    def _on_signal(self, name: str) -> None:
        self.machine.signal(self.clock.now(), name)

    async def _loop(self) -> None:
        clock = self.clock
        period = 1.0 / self.dep.control.rate_hz
        status_every = self.dep.logging.status_interval_s
        flush_every = self.dep.logging.flush_interval_s
        deadline = clock.now() + period
        next_hb = next_status = next_flush = clock.now()
        machine = self.machine
        while True:
            await clock.wait_until(deadline)
            now = clock.now()
            late = now - deadline
            self.lateness.add(late)
            self.ticks += 1
            if self._first_tick_at is None:
                self._first_tick_at = now
            self._last_tick_at = now
            self._tx_at_tick = self.link.counters.tx_packets
            try:
                self._tick(now, late)
            except Exception as exc:  # a bug must not leave motors running on a stale command
                import traceback

                if self.events is not None:
                    self.events.append(traceback.format_exc().encode("utf-8", "replace"))
                machine.fault(now, f"internal error: {exc!r}; stopped streaming")
                self._log_fault_row()
            if now >= next_hb:
                self.signing.advance_clock(time.time())
                status = MAV_STATE_ACTIVE if machine.mode in FLYING else MAV_STATE_STANDBY
                self._send(self.encoder.heartbeat(status))
                next_hb += 1.0
                if next_hb < now:
                    next_hb = now + 1.0
            if self._pulse and self.link.counters.tx_packets == self._tx_at_tick:
                if not self._outbox:  # a silent tick would stop the simulator's clock
                    self._send(self.encoder.heartbeat(MAV_STATE_ACTIVE if machine.mode in FLYING else MAV_STATE_STANDBY))
                self._flush_outbox()
            self._drain_machine_log()
            if now >= next_status:
                self.out(self.status_line(now))
                next_status = now + status_every
            if now >= next_flush:
                self._flush()
                next_flush = now + flush_every
            for hook in list(self.tick_hooks):  # the API's: a bug there stops streaming like one in a tick
                try:
                    hook(now)
                except Exception as exc:
                    import traceback

                    if self.events is not None:
                        self.events.append(traceback.format_exc().encode("utf-8", "replace"))
                    machine.fault(now, f"internal error in a tick hook: {exc!r}; stopped streaming")
                    self.tick_hooks.remove(hook)
            if machine.done:
                break
            deadline += period
            after = clock.now()
            if after > deadline + period:  # descheduled: skip the missed deadlines
                skipped = int((after - deadline) / period)
                self.missed += skipped
                deadline += skipped * period

    def _tick(self, now: float, late: float) -> None:
        m = self.machine
        mission = self.mission
        state = self.decoder.latest
        age = None if state is None else now - state.rx_time
        flight_complete = mission.flight is not None and mission.flight_complete(now)
        landing_complete = mission.landing is not None and state is not None and age <= self.dep.telemetry.max_state_age_s and mission.landing_complete(now, state.p)
        takeoff_complete = self._ground is not None and state is not None and age <= self.dep.telemetry.max_state_age_s and m.plan.takeoff_reached(
            self._ground[2] - float(state.p[2]), -float(state.R[2] @ state.v), self.dep.mission.takeoff_height_m)
        live = self.live
        land_request = live.land_request(now) if live is not None else None
        d = m.tick(now, age, flight_complete, landing_complete, takeoff_complete, land_request)
        for req in d.requests:
            self._request(now, req)
        if d.mark_ground:  # the autopilot takes off itself from here: the mission's take-off point
            self._ground = state.p.copy()
        if d.begin_mission:
            mission.start(now, _pose(state), ground=self._ground)
            self.judge.start(float(state.p[2] if self._ground is None else self._ground[2]))
            self._event(now, "info", f"mission planned from {np.round(state.p, 3).tolist()} m (NED)")
            if live is not None:
                live.start_flight(state.p)
        if d.begin_landing:
            mission.begin_landing(now)
        if live is not None:
            self._live_tick(now, state, m.mode)
        row = self.row
        v = row.values
        row.clear()
        v[row.i_t], v[row.i_mode] = now - self.t0, int(m.mode)
        v[row.i_phase] = phase_code(mission.phase(now)) if mission.flight is not None and m.mode in FLYING else 0
        v[row.i_late] = late * 1e6
        if state is not None:
            x = state.flat  # R row-major 9, p 3, omega 3, v 3 (floats: no numpy per tick)
            row.state(state, age, state.q or quat_from_rot_flat(x[:9]))
            if age <= self.dep.telemetry.max_state_age_s:
                self.judge.telemetry(x[11], x[6] * x[15] + x[7] * x[16] + x[8] * x[17])  # p_d and the NED down speed (R row 3 . v)
        sent = 0
        if d.command == "idle":
            x = None if state is None else state.flat[:9]
            setpoint = self.step.idle(x)
            v[row.s_setpoint] = setpoint
            sent = self._send(self.output.pack(self.encoder, now, setpoint))
        elif d.command == "track":
            t_c = time.perf_counter()
            sent = self._track(now, state)
            spent = time.perf_counter() - t_c
            self.compute.add(spent)
            v[row.i_compute] = spent * 1e6
            self.state_age.add(age)
        elif m.mode in FLYING:
            self.skipped_stale += 1
        if self._outbox is not None:  # lockstep: the tick's datagram goes now (the heartbeat may follow in the next)
            sent = self._flush_outbox() and sent
        if sent:
            self.commands_sent += 1
        v[row.i_sent] = 1.0 if sent else 0.0
        if self.flight_log is not None:
            self.flight_log.write(v)

    def _live_tick(self, now, state, mode) -> None:
        """Live setpoints: take over, advance the smoothed reference, land from its rest."""
        live, mission = self.live, self.mission
        if mode not in FLYING:
            live.stop_flight()  # setpoints are refused (`not_flying`) unless the service flies
        elif mode == Mode.ACTIVE and live.wants_control(now):
            mission.engage_live(now, live.engage(now, mission.reference_flat(now)))
            self._event(now, "info", "live setpoints took over from the mission (priority: pilot, live setpoints, mission)")
        if live.smoother is not None and mode in FLYING and mission.landing is None:
            for level, text in live.step(now, 1.0 / self.dep.control.rate_hz, landing=mission.live_landing_due()):
                self._event(now, level, text)
            if mission.live_landing_due() and live.smoother.at_rest:
                mission.land_from_live(now)
        if self.setpoint_endpoint is not None and state is not None:
            self.setpoint_endpoint.send_state(now, state, mission.home if mode in FLYING else None)

    def _log_fault_row(self) -> None:
        """The faulting tick's row, as far as the tick got: the flight log still ends at the last
        tick (the row is written last in _tick, so it is missing exactly when the tick raised)."""
        if self.flight_log is None:
            return
        row = self.row
        row.values[row.i_mode], row.values[row.i_sent] = int(self.machine.mode), 0.0
        try:
            self.flight_log.write(row.values)
        except (OSError, ValueError, TypeError):  # the log itself is what failed
            pass

    def _track(self, now, state) -> bool:
        r = self.mission.reference_flat(now)
        obs = self.observer
        x = state.flat
        obs.update(state.fc_time, x)
        extra = None
        cc = self.contact
        if cc is not None:
            dt = 0.0 if self._last_track_t is None else now - self._last_track_t
            phase = self.mission.phase(now)
            if phase == "contact" and not cc.engaged and cc.state == 0 and not self._contact_stats.begun:
                cc.begin(now)
                self._contact_stats.begun = True
            elif phase == "stopping" and cc.engaged:
                cc.abort(now)  # an interrupted mission (landing, failsafe): let go at once
            elif phase != "contact" and cc.engaged:
                cc.end(now)
            r, extra = cc.shape(now, dt, x, r, obs.force_world, obs.r_body[:3])
        self._last_track_t = now
        res = self.step.run(x, r, extra)
        # what the rotors get: the thrusts of the commands sent, through the motor map's dead
        # band and limits (the A2807's linear table makes its 0.05 dead band a thrust step of
        # up to 0.8 N a rotor, which the observer would read as external); attitude_thrust
        # (PX4 allocates): the allocation's
        obs.command(self._sent_thrusts(res.setpoint) if self._sent_thrusts is not None else res.allocation.thrust_list)
        ok = self._send(self.output.pack(self.encoder, now, res.setpoint))
        # logging only from here on
        self.tracked_ticks += 1
        saturated = res.saturated_rotors > 0
        if saturated:
            self.saturated_ticks += 1
        self.judge.tracked_tick(res.pos_err_m, res.att_err_deg, saturated)
        att = r[:9]
        if att != self._ref_att[0]:  # converted again only when the reference attitude changes
            self._ref_att = (att, quat_from_rot_flat(att))
        self.row.step(r, self._ref_att[1], res)
        self.row.interaction(obs.r_body, cc)
        if cc is not None:
            self._contact_stats.add(cc, res.att_err_deg)
        self._last_err = (res.pos_err_m, res.att_err_deg)
        return ok

    # ------------------------------------------------------------------ reporting
    def status_line(self, now: float) -> str:
        m = self.machine
        phase = ""
        if m.mode in FLYING and self.mission.flight is not None:
            phase = "/" + self.mission.phase(now)
        parts = [f"t {now - self.t0:6.1f} s", f"{m.mode.name}{phase}"]
        if self._last_err is not None and m.mode in FLYING:
            parts.append(f"err {self._last_err[0] * 100:5.1f} cm {self._last_err[1]:5.1f} deg")
        cc = self.contact
        if cc is not None and m.mode in FLYING and cc.state != 0:
            parts.append(f"{STATE_NAMES[cc.state]} F {cc.f_normal:4.2f}/{cc.force_ref:4.2f} N")
        rate = self.measured_rate(now)
        parts.append(("  --- Hz" if rate is None else f"{rate:5.0f} Hz") + f" late p50 {self.lateness.percentile(50) * 1e6:5.0f} us")
        age = self.state_age.percentile(50)
        if age == age:
            parts.append(f"age p50 {age * 1e3:5.2f} ms")
        if self.tracked_ticks:
            parts.append(f"sat {100.0 * self.saturated_ticks / self.tracked_ticks:4.1f} %")
        rc = self.receiver.counters
        parts.append(f"rx {rc.frames} rej {rc.rejected() + sum(self.decoder.rejected.values()) - self.decoder.rejected['foreign']}")
        return "hexa-offboard run: " + " | ".join(parts)

    def measured_rate(self, now: float) -> float | None:
        """Ticks per second since the first tick; None until a tick period has passed (the first
        status line comes at the first tick, where ticks / elapsed time means nothing)."""
        if self._first_tick_at is None or self.ticks < 2 or now - self._first_tick_at <= 0.0:
            return None
        return (self.ticks - 1) / (min(now, self._last_tick_at) - self._first_tick_at)

    def summary(self) -> dict:
        now = self.clock.now()
        m = self.machine
        elapsed = max(now - self.t0, 1e-9)
        rejected = dict(self.decoder.rejected)
        verdict = self.judge.verdict()
        return {
            "ok": self.exit_code() == 0,
            "exit_code": self.exit_code(),
            "final_mode": m.mode.name,
            "ended_by": ENDED_BY.get(m.mode.name, "service"),
            "reason": m.reason,
            "verdict": verdict,
            "transitions": [
                {"t_s": round(tr.time - self.t0, 6), "from": tr.old.name, "to": tr.new.name, "reason": tr.reason} for tr in m.transitions
            ],
            "duration_s": elapsed,
            "ticks": self.ticks,
            "control_rate_hz": self.measured_rate(now) or math.nan,
            "missed_deadlines": self.missed,
            "commands_sent": self.commands_sent,
            "skipped_stale": self.skipped_stale,
            "tick_lateness_p50_us": self.lateness.percentile(50) * 1e6,
            "tick_lateness_p99_us": self.lateness.percentile(99) * 1e6,
            "tick_lateness_max_us": self.lateness.max * 1e6 if self.lateness.n else math.nan,
            "state_age_p50_us": self.state_age.percentile(50) * 1e6,
            "state_age_p99_us": self.state_age.percentile(99) * 1e6,
            "compute_p50_us": self.compute.percentile(50) * 1e6,
            "saturated_fraction": self.saturated_ticks / self.tracked_ticks if self.tracked_ticks else 0.0,
            "rx": self.receiver.counters.as_dict(),
            "telemetry_rejected": rejected,
            "telemetry_accepted": self.decoder.accepted,
            "fc_heartbeats": self.decoder.heartbeats,
            "fc_reboots": self.decoder.reboots,
            "estimator_resets": self.decoder.estimator_resets,
            "link": asdict(self.link.counters) if self.link is not None else {},
            "signing": {"enabled": self.signing.enabled, **self.signing.counters.as_dict()},
            "statustext_suppressed": self.statustext_suppressed,
            "output": self.output.name,
            "output_nonfinite": self.output.nonfinite_count,
            "observer": {"bandwidth_rad_s": self.observer.K, "rejected": self.observer.rejected,
                         "last_estimate_body": [float(c) for c in self.observer.r_body]},
            "interaction": self._contact_stats.summary(self.contact),
            "setpoints": self.live.summary() if self.live is not None else None,
            "cpu_wake_latency": self.cpu_latency.summary() if self.cpu_latency is not None else None,
            "run_dir": self.run_dir,
        }

    def _log_files(self):
        return [f for f in (self.flight_log, self.tlog) if f is not None] + ([self.events] if self.events is not None else [])

    def _flush(self) -> None:
        for f in self._log_files():
            f.flush()
        self._report_log_failures()

    def _report_log_failures(self) -> None:
        """A log that failed (a full disk) is one event; the flight goes on without it."""
        for f in self._log_files():
            rf = getattr(f, "file", f)
            if rf.failed and rf.name not in self._log_failures:
                self._log_failures[rf.name] = rf.failed
                self._event(self.clock.now(), "warning", f"logging stopped: {rf.failed}; flight control goes on")

    def _close_logs(self) -> None:
        for f in (self.flight_log, self.tlog, self.events):
            if f is not None:
                f.close()

    def _finish(self) -> None:
        s = self.summary()
        self.summary_data = s
        self._flush()
        s["log_failures"] = dict(self._log_failures)
        if self.run_dir is not None:
            try:
                write_atomically(os.path.join(self.run_dir, "summary.json"), json.dumps(_jsonable(s), indent=2))
            except OSError as exc:
                self._event(self.clock.now(), "warning", f"cannot write summary.json: {exc.strerror or exc}")
        m = self.machine
        for why in s["verdict"]["reasons"]:
            self._event(self.clock.now(), "warning", f"flight not ok: {why}")
        self._event(self.clock.now(), "info", f"finished in {m.mode.name} (exit code {self.exit_code()}): {m.reason}")
        self._close_logs()

    def exit_code(self) -> int:
        """The machine's, or 1 when a flight that ended normally broke a verdict limit."""
        code = self.machine.exit_code
        return 1 if code == 0 and not self.judge.verdict()["ok"] else code


def _pose(state) -> np.ndarray:
    H = np.eye(4)
    H[:3, :3] = state.R
    H[:3, 3] = state.p
    return H


def _jsonable(obj):
    if isinstance(obj, float):
        return None if not math.isfinite(obj) else obj
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj
