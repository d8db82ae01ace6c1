"""The service's state machine, driven with explicit times (no clock, no sockets)."""

import pytest

from hexa_offboard.service import (
    CMD_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_SET_MESSAGE_INTERVAL,
    MachineConfig,
    Mode,
    ServiceMachine,
)

DT = 0.004  # 250 Hz ticks


class Vehicle:
    """The machine's world: a heartbeat at 1 Hz, telemetry that can stop, a pilot who can act."""

    def __init__(self, **cfg):
        cfg.setdefault("intervals", ((31, 250.0), (32, 250.0)))
        self.cfg = MachineConfig(**cfg)
        self.t = 0.0
        self.m = ServiceMachine(self.cfg, self.t)
        self.armed = False
        self.offboard = False
        self.mode_name = "AUTO.LOITER"
        self.heartbeats = False
        self.telemetry = False
        self.last_state = None  # time of the last telemetry sample
        self.next_hb = 0.0
        self.decisions = []  # (t, mode, decision)
        self.flight_complete = False
        self.landing_complete = False

    def step(self, seconds):
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = round(self.t + DT, 9)
            if self.heartbeats and self.t >= self.next_hb:
                self.m.heartbeat(self.t, self.armed, self.offboard, self.mode_name, self.autopilot)
                self.next_hb = self.t + 1.0
            if self.telemetry:
                self.last_state = self.t - 0.001  # received 1 ms before the tick
            age = None if self.last_state is None else self.t - self.last_state
            d = self.m.tick(self.t, age, self.flight_complete, self.landing_complete)
            self.decisions.append((self.t, self.m.mode, d))
            for req in d.requests:
                if req == ("version",):  # every flight controller here says which firmware it runs
                    if self.flight_sw_version is not None:
                        self.m.autopilot_version(self.t, self.autopilot, self.flight_sw_version)
                else:
                    self.fc_answers(req)
            if self.m.done:
                break
        return self

    # what AUTOPILOT_VERSION says (PX4 v1.13.3, where per-motor commands exist); None: no answer
    autopilot, flight_sw_version = 12, (1 << 24) | (13 << 16) | (3 << 8)

    def fc_answers(self, req):
        """A cooperative flight controller (override per test)."""

    def requests(self, kind):
        return [(t, r) for t, _, d in self.decisions for r in d.requests if r[0] == kind]

    def first(self, mode):
        return next(t for t, m, _ in self.decisions if m == mode)

    def commands_in(self, mode):
        return {d.command for _, m, d in self.decisions if m == mode}


class CooperativeFC(Vehicle):
    """Accepts OFFBOARD and arming; the heartbeat after a request shows it."""

    def fc_answers(self, req):
        if req[0] == "offboard":
            self.offboard, self.mode_name = True, "OFFBOARD"
            self.m.ack(self.t, CMD_DO_SET_MODE, 0)
            self.next_hb = self.t + 0.1
        elif req[0] == "arm":
            self.armed = True
            self.m.ack(self.t, CMD_ARM_DISARM, 0)
            self.next_hb = self.t + 0.1
        elif req[0] == "interval":
            self.m.ack(self.t, CMD_SET_MESSAGE_INTERVAL, 0)
        elif req[0] == "mode":  # the hand-over: PX4 switches at once, the next heartbeat shows it
            self.offboard, self.mode_name = False, {"land": "AUTO.LAND", "hold": "AUTO.LOITER"}[req[1]]
            self.next_hb = self.t + 0.1
        elif req[0] == "disarm":
            self.armed = False
            self.next_hb = self.t + 0.1


def flying(**cfg) -> CooperativeFC:
    cfg.setdefault("auto_offboard", True)
    cfg.setdefault("auto_arm", True)
    v = CooperativeFC(**cfg)
    v.heartbeats = v.telemetry = True
    v.step(3.0)
    assert v.m.mode == Mode.ACTIVE
    return v


def test_handshake_streams_setpoints_first_then_asks_offboard_then_arms():
    v = flying(stream_before_offboard_s=1.0)
    t_ready, t_offboard, t_arming, t_active = (v.first(m) for m in (Mode.READY, Mode.OFFBOARD, Mode.ARMING, Mode.ACTIVE))
    assert t_ready < t_offboard < t_arming < t_active
    idle_ticks = [t for t, m, d in v.decisions if d.command == "idle" and t < t_offboard]
    assert len(idle_ticks) >= 1.0 / DT - 1  # a full second of setpoints before the OFFBOARD request
    (t_off_req, _), *_ = v.requests("offboard")
    (t_arm_req, _), *_ = v.requests("arm")
    assert t_off_req - t_ready >= 1.0 and t_off_req < t_arm_req
    begin = [t for t, m, d in v.decisions if d.begin_mission]
    assert begin == [t_active]
    assert all(d.command == "track" for t, m, d in v.decisions if m == Mode.ACTIVE)


def test_message_intervals_are_requested_one_at_a_time_and_retried():
    v = Vehicle(intervals=((31, 250.0), (32, 250.0)))
    v.heartbeats = True
    v.step(0.5)
    assert [r for _, r in v.requests("interval")] == [("interval", 31, 250.0)]  # waiting for the ack
    v.step(0.6)
    assert [r for _, r in v.requests("interval")] == [("interval", 31, 250.0)] * 2  # retried after 1 s
    v.m.ack(v.t, CMD_SET_MESSAGE_INTERVAL, 3)  # refused: a warning, then the next one
    v.step(0.01)
    assert v.requests("interval")[-1][1] == ("interval", 32, 250.0)
    assert any("refused" in text for _, _, text in v.m.drain_log())


def test_without_auto_switches_it_waits_for_the_pilot():
    v = CooperativeFC()  # auto_offboard and auto_arm off: the default for real vehicles
    v.heartbeats = v.telemetry = True
    v.step(20.0)
    assert v.m.mode == Mode.READY and not v.requests("offboard") and not v.requests("arm")
    assert v.commands_in(Mode.READY) == {"idle"}  # the stream the FC needs before OFFBOARD
    v.offboard, v.armed, v.mode_name = True, True, "OFFBOARD"  # the pilot's switch
    v.next_hb = v.t
    v.step(0.1)
    assert v.m.mode == Mode.ACTIVE


def test_pilot_takeover_stops_commanding_at_once():
    v = flying()
    v.offboard, v.mode_name = False, "POSCTL"
    v.m.heartbeat(v.t, True, False, "POSCTL")  # arrives between two ticks
    assert v.m.mode == Mode.PILOT_TAKEOVER and "POSCTL" in v.m.reason
    v.step(0.1)
    assert v.decisions[-1][2].command is None and v.decisions[-1][2].done and v.m.exit_code == 0


def test_pilot_disarm_is_a_takeover():
    v = flying()
    v.m.heartbeat(v.t, False, True, "OFFBOARD")
    assert v.m.mode == Mode.PILOT_TAKEOVER and "disarmed" in v.m.reason


def test_short_telemetry_dropout_pauses_commands_and_flight_goes_on():
    v = flying(max_state_age_s=0.05, telemetry_timeout_s=0.5)
    v.telemetry = False
    t_drop = v.t
    v.step(0.3)
    cmds = [(t - t_drop, d.command) for t, m, d in v.decisions if t > t_drop]
    assert all(c is None for dt, c in cmds if dt > 0.05 + 1e-9)  # never from a stale state
    assert v.m.mode == Mode.ACTIVE
    v.telemetry = True
    v.step(0.1)
    assert v.m.mode == Mode.ACTIVE and v.decisions[-1][2].command == "track"


def test_long_telemetry_loss_stops_streaming():
    v = flying(telemetry_timeout_s=0.5, on_telemetry_loss="stop")
    v.telemetry = False
    t_drop = v.t
    v.step(2.0)
    assert v.m.mode == Mode.STALE_TELEMETRY and v.m.exit_code == 1
    t_exit = v.first(Mode.STALE_TELEMETRY)
    assert 0.5 < t_exit - (t_drop - 0.001) <= 0.5 + DT  # from the last sample


def test_telemetry_loss_with_descend_lands_while_it_can():
    v = flying(telemetry_timeout_s=0.5, telemetry_lost_s=1.5, on_telemetry_loss="descend")
    v.telemetry = False
    v.step(0.6)
    assert v.m.mode == Mode.FAILSAFE and any(d.begin_landing for _, _, d in v.decisions)
    v.telemetry = True  # intermittent: usable again, the descent is flown
    v.step(0.2)
    assert v.m.mode == Mode.FAILSAFE and v.decisions[-1][2].command == "track"
    v.telemetry = False
    v.step(3.0)
    assert v.m.mode == Mode.STALE_TELEMETRY and v.m.exit_code == 1


def test_failsafe_descent_that_lands_exits_nonzero():
    v = flying(telemetry_timeout_s=0.5, on_telemetry_loss="descend")
    v.telemetry = False
    v.step(0.6)
    v.telemetry = True
    v.landing_complete = True
    v.step(0.1)
    assert v.m.mode == Mode.DONE and v.m.exit_code == 1


def test_flight_controller_that_never_answers():
    v = Vehicle(fc_timeout_s=2.0)
    v.telemetry = True  # even a telemetry stream does not count without the FC's heartbeat
    v.step(5.0)
    assert v.m.mode == Mode.FC_LOST and v.m.exit_code == 1
    assert 2.0 < v.first(Mode.FC_LOST) <= 2.0 + 2 * DT
    assert all(d.command is None and not d.requests for _, _, d in v.decisions)


def test_heartbeat_without_telemetry():
    v = Vehicle(fc_timeout_s=2.0)
    v.heartbeats = True
    v.step(5.0)
    assert v.m.mode == Mode.STALE_TELEMETRY and "no usable telemetry" in v.m.reason


@pytest.mark.parametrize("policy, expect", [("stop", Mode.FC_LOST), ("descend", Mode.FAILSAFE)])
def test_flight_controller_lost_in_flight(policy, expect):
    """Heartbeats stop but telemetry flows: the flight controller is alive and only heartbeats are
    lost (three in a row at 1 Hz on a lossy link used to end the flight), so the machine rides it
    out for twice heartbeat_timeout_s, saying so, then gives up."""
    v = flying(heartbeat_timeout_s=3.0, on_fc_lost=policy)
    v.heartbeats = False
    t_last = v.next_hb - 1.0
    v.step(7.0)
    assert expect in [m for _, m, _ in v.decisions]
    assert v.first(expect) - t_last == pytest.approx(6.0, abs=2 * DT)
    assert any("but telemetry flows" in text for _, _, text in v.m.drain_log())


def test_a_lost_heartbeat_and_lost_telemetry_end_the_flight_on_the_telemetry_timeout():
    v = flying(heartbeat_timeout_s=3.0, telemetry_timeout_s=0.5)
    v.heartbeats = v.telemetry = False
    t_last = v.last_state
    v.step(1.0)
    assert v.m.mode == Mode.STALE_TELEMETRY and v.first(Mode.STALE_TELEMETRY) - t_last == pytest.approx(0.5, abs=2 * DT)


def test_sigterm_lands_then_done_with_disarm():
    v = flying(on_signal="land", disarm_when_done=True)
    v.m.signal(v.t, "SIGTERM")
    assert v.m.mode == Mode.LANDING
    v.step(1.0)
    assert sum(d.begin_landing for _, _, d in v.decisions) == 1
    assert v.commands_in(Mode.LANDING) == {"track"}
    v.landing_complete = True
    v.step(0.1)
    assert v.m.mode == Mode.DONE and v.m.exit_code == 0
    assert v.requests("disarm")


def test_second_signal_or_stop_policy_stops_streaming():
    v = flying(on_signal="land")
    v.m.signal(v.t, "SIGINT")
    v.m.signal(v.t, "SIGINT")
    assert v.m.mode == Mode.INTERRUPTED
    w = flying(on_signal="stop")
    w.m.signal(w.t, "SIGTERM")
    assert w.m.mode == Mode.INTERRUPTED and w.m.exit_code == 0
    w.step(0.1)
    assert w.decisions[-1][2].command is None


def test_signal_before_take_off_stops():
    v = CooperativeFC()
    v.heartbeats = v.telemetry = True
    v.step(0.5)
    assert v.m.mode == Mode.READY
    v.m.signal(v.t, "SIGTERM")
    assert v.m.mode == Mode.INTERRUPTED


def test_mission_flown_lands_and_finishes():
    v = flying()
    v.flight_complete = True
    v.step(0.1)
    assert v.m.mode == Mode.LANDING
    v.landing_complete = True
    v.step(0.1)
    assert v.m.mode == Mode.DONE and v.m.exit_code == 0 and not v.requests("disarm")


def test_landing_that_never_completes_times_out():
    v = flying(land_timeout_s=2.0)
    v.flight_complete = True
    v.step(3.0)
    assert v.m.mode == Mode.DONE and v.m.exit_code == 1 and "not complete" in v.m.reason


def test_offboard_refused_until_the_handshake_times_out():
    class Refusing(Vehicle):
        def fc_answers(self, req):
            if req[0] == "offboard":
                self.m.ack(self.t, CMD_DO_SET_MODE, 1)  # TEMPORARILY_REJECTED

    v = Refusing(auto_offboard=True, auto_arm=True, handshake_timeout_s=3.0, handshake_retry_s=0.5)
    v.heartbeats = v.telemetry = True
    v.step(10.0)
    assert v.m.mode == Mode.HANDSHAKE_FAILED and v.m.exit_code == 1
    times = [t for t, _ in v.requests("offboard")]
    assert len(times) == pytest.approx(3.0 / 0.5, abs=1)
    assert all(b - a >= 0.5 - 1e-9 for a, b in zip(times, times[1:]))


def test_leaving_offboard_during_the_handshake_is_the_pilot_saying_no():
    class Fickle(CooperativeFC):
        def fc_answers(self, req):
            if req[0] == "arm":
                self.offboard, self.mode_name = False, "POSCTL"
                self.next_hb = self.t
            else:
                super().fc_answers(req)

    v = Fickle(auto_offboard=True, auto_arm=True)
    v.heartbeats = v.telemetry = True
    v.step(5.0)
    assert v.m.mode == Mode.PILOT_TAKEOVER and not v.requests("arm")[1:]


def test_every_transition_has_a_reason_and_a_log_line():
    v = flying()
    v.flight_complete = True
    v.step(0.1)
    log = [text for _, _, text in v.m.drain_log()]
    assert [tr.new for tr in v.m.transitions] == [Mode.READY, Mode.OFFBOARD, Mode.ARMING, Mode.ACTIVE, Mode.LANDING]
    for tr in v.m.transitions:
        assert tr.reason and any(f"{tr.old.name} -> {tr.new.name}: {tr.reason}" == line for line in log)


# ---------------------------------------------------------------------------- which autopilot


def _version(major, minor, patch=0):
    return (major << 24) | (minor << 16) | (patch << 8)


@pytest.mark.parametrize(
    "autopilot, version, output, refused",
    [
        (12, _version(1, 14, 0), "motors", "has no per-motor MAVLink stream"),  # #139 removed
        (12, _version(1, 15, 4), "motors", "has no per-motor MAVLink stream"),
        (12, _version(1, 14, 0), "attitude_thrust", None),
        (12, _version(1, 13, 3), "motors", None),  # allowed, with the no-fallback warning
        (3, _version(4, 5, 7), "attitude_thrust", "no side force"),
        (3, _version(4, 5, 7), "motors", None),
    ],
)
def test_the_output_is_checked_against_the_autopilot_before_any_setpoint(autopilot, version, output, refused):
    v = CooperativeFC(auto_offboard=True, auto_arm=True, output=output)
    v.autopilot, v.flight_sw_version = autopilot, version
    v.heartbeats = v.telemetry = True
    v.step(4.0)
    if refused:
        assert v.m.mode == Mode.HANDSHAKE_FAILED and v.m.exit_code == 1 and refused in v.m.reason
        assert not [d for _, _, d in v.decisions if d.command is not None]  # not one setpoint
        assert not v.requests("offboard") and not v.requests("arm")
    else:  # ArduPilot takes off itself first, which this flight controller never does
        assert v.m.mode == (Mode.TAKEOFF if autopilot == 3 else Mode.ACTIVE)
    log = " ".join(text for _, _, text in v.m.drain_log())
    assert ("no safe fallback" in log) == (autopilot == 12 and output == "motors" and not refused)


def test_a_flight_controller_that_never_says_its_version_is_judged_by_its_heartbeat_after_a_wait():
    v = CooperativeFC(auto_offboard=True, auto_arm=True, version_wait_s=3.0)
    v.flight_sw_version = None  # REQUEST_MESSAGE unanswered
    v.heartbeats = v.telemetry = True
    v.step(2.9)
    assert v.m.mode == Mode.WAIT_FC and len(v.requests("version")) == 3  # asked once a second
    assert not [d for _, _, d in v.decisions if d.command is not None]
    v.step(3.0)
    assert v.first(Mode.READY) >= 3.0 and v.m.mode in (Mode.READY, Mode.OFFBOARD, Mode.ARMING, Mode.ACTIVE)
    log = " ".join(text for _, _, text in v.m.drain_log())
    assert "no AUTOPILOT_VERSION within 3 s" in log and "cannot be ruled out" in log


# ---------------------------------------------------------------------------- exit actions


def test_stopping_in_flight_hands_over_to_land_and_ends_only_when_the_heartbeat_shows_it():
    """Before: every stop while flying went silent, leaving the vehicle on its last command for
    COM_OF_LOSS_T (killed mid-trajectory it hit the ground at about 8 m/s). Now the machine asks
    for AUTO.LAND until the heartbeat confirms it, sending no setpoint meanwhile."""
    v = flying(telemetry_timeout_s=0.5, handover="land")
    v.telemetry = False
    v.step(0.7)
    assert v.m.mode == Mode.STALE_TELEMETRY and v.m.exit_code == 1
    t_stop = v.first(Mode.STALE_TELEMETRY)
    asked = v.requests("mode")
    assert asked and asked[0][1] == ("mode", "land") and asked[0][0] == pytest.approx(t_stop, abs=2 * DT)
    assert v.m.done and v.mode_name == "AUTO.LAND"
    assert all(d.command is None for t, _, d in v.decisions if t >= t_stop)
    log = " ".join(text for _, _, text in v.m.drain_log())
    assert "hand-over to LAND confirmed" in log


def test_a_hand_over_nobody_confirms_is_retried_then_given_up():
    class Deaf(CooperativeFC):
        def fc_answers(self, req):
            if req[0] != "mode":
                super().fc_answers(req)

    v = Deaf(auto_offboard=True, auto_arm=True, handover_timeout_s=2.0, handshake_retry_s=0.5)
    v.heartbeats = v.telemetry = True
    v.step(3.0)
    assert v.m.mode == Mode.ACTIVE
    v.m.signal(v.t, "SIGINT")
    v.m.signal(v.t, "SIGINT")  # a second signal: stop streaming now
    assert v.m.mode == Mode.INTERRUPTED and not v.m.done
    v.step(3.0)
    times = [t for t, _ in v.requests("mode")]
    assert v.m.done and len(times) == pytest.approx(2.0 / 0.5, abs=1)
    assert "not confirmed within 2 s" in " ".join(text for _, _, text in v.m.drain_log())


def test_the_flight_controllers_failsafe_is_told_apart_from_the_pilot():
    v = flying()
    v.offboard, v.mode_name = False, "AUTO.LAND"
    v.m.heartbeat(v.t, True, False, "AUTO.LAND", 12, failsafe=True)  # status CRITICAL
    assert v.m.mode == Mode.FC_FAILSAFE and v.m.exit_code == 1 and v.m.done  # nothing to hand over
    w = flying()
    w.m.heartbeat(w.t, True, False, "POSCTL", 12, failsafe=False)
    assert w.m.mode == Mode.PILOT_TAKEOVER and w.m.exit_code == 0 and w.m.done


def test_a_heartbeat_gap_never_arms_on_a_stale_offboard_confirmation():
    """The heartbeat confirming OFFBOARD, then a gap: the machine must not arm on that old news
    (it armed a flight controller that had left OFFBOARD meanwhile, and left it armed on the
    ground in AUTO.LOITER)."""
    class Gappy(CooperativeFC):
        gap_until = -1.0

        def fc_answers(self, req):
            if req[0] == "offboard" and self.gap_until < 0:
                self.offboard, self.mode_name = True, "OFFBOARD"
                self.m.heartbeat(self.t, self.armed, True, "OFFBOARD", 12)  # the confirmation ...
                self.gap_until = self.next_hb = self.t + 3.0  # ... then 3 s without a heartbeat
            elif req[0] == "arm" and self.t < self.gap_until:
                pass  # lost, like the heartbeats
            else:
                super().fc_answers(req)

    v = Gappy(auto_offboard=True, auto_arm=True)
    v.heartbeats = v.telemetry = True
    v.step(5.0)
    arms = [t for t, _ in v.requests("arm")]
    t_conf = v.gap_until - 3.0
    assert v.m.mode == Mode.ACTIVE  # armed once heartbeats (still OFFBOARD) came back
    assert [t for t in arms if t_conf + 1.5 + 2 * DT < t < v.gap_until] == []  # nothing on the stale news
    assert any(t <= t_conf + 1.5 for t in arms) and any(t >= v.gap_until for t in arms)


def test_armed_by_us_on_the_ground_and_then_failed_is_disarmed_before_the_run_ends():
    class PilotSaysNo(CooperativeFC):
        def fc_answers(self, req):
            if req[0] == "arm":  # it arms, but in the same moment the mode goes to AUTO.LOITER
                self.armed, self.offboard, self.mode_name = True, False, "AUTO.LOITER"
                self.next_hb = self.t
            else:
                super().fc_answers(req)

    v = PilotSaysNo(auto_offboard=True, auto_arm=True)
    v.heartbeats = v.telemetry = True
    v.step(5.0)
    assert v.m.mode == Mode.PILOT_TAKEOVER and v.m.done
    assert v.requests("disarm") and not v.armed  # never left armed on the ground


def test_landed_and_done_disarms_until_the_heartbeat_says_disarmed():
    v = flying(disarm_when_done=True)
    v.flight_complete = True
    v.step(0.1)
    v.landing_complete = True
    v.step(1.0)
    assert v.m.mode == Mode.DONE and v.m.done and not v.armed
    assert not v.requests("mode")  # on the ground: nothing to hand over


@pytest.mark.parametrize("refuses", ["with a denied answer", "silently"])
def test_landed_but_the_disarm_does_not_take_hands_over_to_land(refuses):
    """The campaign's 'done while armed' runs: our landing test (a position) said landed while
    PX4's land detector did not, so its 'Disarming denied: not landed' left the vehicle armed in
    OFFBOARD with no setpoints until its offboard-loss failsafe. Now a refused or unconfirmed
    disarm is followed by a hand-over to LAND, whose own landing disarms."""
    class NotLandedYet(CooperativeFC):
        def fc_answers(self, req):
            if req[0] == "disarm":
                if refuses == "with a denied answer":
                    self.m.ack(self.t, CMD_ARM_DISARM, 4)  # MAV_RESULT_FAILED
            else:
                super().fc_answers(req)

    v = NotLandedYet(auto_offboard=True, auto_arm=True, disarm_when_done=True, landed_disarm_wait_s=1.0, handover_timeout_s=3.0)
    v.heartbeats = v.telemetry = True
    v.step(3.0)
    v.flight_complete = True
    v.step(0.1)
    v.landing_complete = True
    v.step(5.0)
    t_done = v.first(Mode.DONE)
    modes = v.requests("mode")
    assert modes and modes[0][1] == ("mode", "land")
    wait = 0.0 if refuses == "with a denied answer" else 1.0
    assert modes[0][0] == pytest.approx(t_done + wait, abs=3 * DT)  # asked on the tick after, answered, then asked
    assert v.mode_name == "AUTO.LAND" and v.m.done
    assert "hand-over to LAND confirmed" in " ".join(text for _, _, text in v.m.drain_log())


def test_a_landed_disarm_that_takes_asks_for_no_land():
    v = flying(disarm_when_done=True, landed_disarm_wait_s=0.5)
    v.flight_complete = True
    v.step(0.1)
    v.landing_complete = True
    v.step(3.0)
    assert v.m.done and not v.armed and not v.requests("mode")


# ---------------------------------------------------------------------------- ArduPilot's handshake


class ArduPilotFC(Vehicle):
    """GUIDED on DO_SET_MODE, arming, and NAV_TAKEOFF: its heartbeat says ACTIVE (flying) from the
    take-off on, and `takeoff_done` is the shell's "hovering at the height" (HandshakePlan)."""

    autopilot, flight_sw_version = 3, (4 << 24) | (5 << 16) | (7 << 8) | 255

    def __init__(self, **cfg):
        cfg.setdefault("auto_offboard", True)
        cfg.setdefault("auto_arm", True)
        super().__init__(**cfg)
        self.mode_name = "STABILIZE"
        self.active = False
        self.takeoffs = 0
        self.forced = None

    def step(self, seconds):  # heartbeats with `active`, ticks with takeoff_complete
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = round(self.t + DT, 9)
            if self.heartbeats and self.t >= self.next_hb:
                self.m.heartbeat(self.t, self.armed, self.offboard, self.mode_name, self.autopilot, False, self.active)
                self.next_hb = self.t + 1.0
            self.last_state = self.t - 0.001
            d = self.m.tick(self.t, self.t - self.last_state, self.flight_complete, self.landing_complete, self.takeoff_done)
            self.decisions.append((self.t, self.m.mode, d))
            for req in d.requests:
                if req == ("version",):
                    self.m.autopilot_version(self.t, self.autopilot, self.flight_sw_version)
                else:
                    self.fc_answers(req)
            if self.m.done:
                break
        return self

    takeoff_done = False

    def fc_answers(self, req):
        if req[0] == "offboard":
            self.offboard, self.mode_name = True, "GUIDED"
            self.m.ack(self.t, CMD_DO_SET_MODE, 0)
            self.next_hb = self.t + 0.1
        elif req[0] == "arm":
            self.armed = True
            self.m.ack(self.t, CMD_ARM_DISARM, 0)
            self.next_hb = self.t + 0.1
        elif req[0] == "interval":
            self.m.ack(self.t, CMD_SET_MESSAGE_INTERVAL, 0)
        elif req[0] == "takeoff":
            self.takeoffs += 1
            self.m.ack(self.t, 22, 0)
            self.active = True
        elif req[0] == "mode":
            self.offboard, self.mode_name = False, {"land": "LAND", "hold": "LOITER"}[req[1]]
            self.next_hb = self.t + 0.1
        elif req[0] == "disarm":
            self.forced = req[1:] == ("force",)
            self.armed = False
            self.next_hb = self.t + 0.1


def _ardupilot_airborne(**cfg):
    v = ArduPilotFC(**cfg)
    v.heartbeats = True
    v.step(3.0)
    assert v.m.mode == Mode.TAKEOFF and v.takeoffs == 1
    return v


def test_ardupilot_handshake_streams_nothing_takes_off_under_ardupilot_then_flies_from_the_hover():
    v = _ardupilot_airborne(takeoff_height_m=1.5, disarm_when_done=True)
    assert [tr.new for tr in v.m.transitions] == [Mode.READY, Mode.OFFBOARD, Mode.ARMING, Mode.TAKEOFF]
    assert [r for _, r in v.requests("takeoff")] == [("takeoff", 1.5)]  # acked: asked once
    assert not [d for _, _, d in v.decisions if d.command is not None]  # nothing the bridge would take
    assert [t for t, _, d in v.decisions if d.mark_ground] == [v.first(Mode.TAKEOFF)]
    (t_mode, _), *_ = v.requests("offboard")
    assert t_mode - v.first(Mode.READY) <= 3 * DT + 1e-9  # no setpoint stream before GUIDED
    v.step(2.0)
    assert v.m.mode == Mode.TAKEOFF  # flying, but not at the height yet
    v.takeoff_done = True
    v.step(0.1)
    assert v.m.mode == Mode.ACTIVE and "took off" in v.m.reason
    assert [t for t, _, d in v.decisions if d.begin_mission] == [v.first(Mode.ACTIVE)]
    assert v.commands_in(Mode.ACTIVE) == {"track"}
    v.flight_complete = True
    v.step(0.1)
    v.landing_complete = True
    v.step(0.5)
    assert v.m.mode == Mode.DONE and v.requests("disarm") and v.forced is True  # ArduPilot never saw that landing


def test_ardupilot_takeover_or_stop_during_its_own_takeoff():
    v = _ardupilot_airborne()
    v.mode_name, v.offboard = "LOITER", False  # the pilot
    v.next_hb = v.t
    v.step(0.1)
    assert v.m.mode == Mode.PILOT_TAKEOVER and v.m.done and not v.requests("mode")  # never fight the pilot
    w = _ardupilot_airborne(on_signal="land")
    w.m.signal(w.t, "SIGTERM")
    assert w.m.mode == Mode.INTERRUPTED
    w.step(0.5)
    assert [r for _, r in w.requests("mode")] == [("mode", "land")] and w.mode_name == "LAND" and w.m.done
    x = _ardupilot_airborne(handshake_timeout_s=4.0)
    x.step(5.0)  # never reached the height
    assert x.m.mode == Mode.HANDSHAKE_FAILED and x.requests("mode")  # handed to LAND, not disarmed in the air
    assert not x.requests("disarm")
