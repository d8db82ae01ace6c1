"""What every simulated autopilot profile provides (sim/autopilots/<profile>.py), so SimCore,
the protocol layer, the telemetry and the shell never ask which autopilot they simulate.

A profile is a class with

* identity: `name`, `FLIGHT_SW_VERSION` (AUTOPILOT_VERSION.flight_sw_version), `MAV_AUTOPILOT`,
  `MAV_TYPE`; `base_mode()`, `custom_mode`, `system_status()`, `mode_name`, `armed`, `failsafe`,
  `landed_state()` (EXTENDED_SYS_STATE);
* its parameters: `PARAM_DEFS` (ParamDefs added to the simulator's own) and
  `initial_params(airframe)` (values that describe the airframe, as a configured vehicle has them);
* its telemetry: `stream_set(kind)` the default rates (Hz) of every stream the simulator can send,
  for an `onboard` link (a companion's) and a `normal` one (a ground station's), as that firmware
  configures its links by default (a configuration's `streams` still wins). The base class
  gives the simulator's own set with `STREAMS_HZ` over the onboard one; `prearm_ok(now)` is
  SYS_STATUS's PREARM_CHECK health bit (could the vehicle be armed in its current mode);
  `CAPABILITIES` (AUTOPILOT_VERSION.capabilities, optional: sim.telemetry's by default);
* protocol: `MESSAGE_HANDLERS` {message type: method(core, link, msg)} and `COMMANDS`
  {MAV_CMD: method(core, params) -> MAV_RESULT}; `set_mode_message(base_mode, custom_mode)`;
* time: `step(now)` once per physics step before the vehicle moves (timers, failsafe, its own
  flight controller, the motor commands it puts on the vehicle); `take_notices()` (STATUSTEXTs).

Another autopilot (ArduPilot running the generated Lua) is one more module beside the PX4 ones
and one more line in sim/autopilots/__init__.py.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Notice:
    """A STATUSTEXT the autopilot wants sent."""

    severity: int
    text: str


class AutopilotProfile:
    name = "?"
    FLIGHT_SW_VERSION = 0
    MAV_AUTOPILOT = 0  # MAV_AUTOPILOT_GENERIC
    MAV_TYPE = 0  # MAV_TYPE_GENERIC
    PARAM_DEFS: tuple = ()
    STREAMS_HZ: dict = {}
    MESSAGE_HANDLERS: dict = {}
    COMMANDS: dict = {}

    @classmethod
    def initial_params(cls, airframe) -> dict:
        return {}

    @classmethod
    def stream_set(cls, kind: str) -> dict:
        """{stream: Hz} for a link of `kind` ('onboard' or 'normal'); 0 = off."""
        from sim.config import generic_streams

        rates = generic_streams(kind)
        if kind == "onboard":
            rates.update(cls.STREAMS_HZ)
        return rates

    def stream_sample_steps(self) -> dict:
        """{stream: physics steps between new samples of the data it carries}. A stream listed
        here sends only when its data has a new sample since its last send (a flight stack's
        estimator publishes at its own rate, whatever rate the stream is asked for); an
        unlisted stream sends the simulator's truth at every due time."""
        return {}

    def message_interval(self, interval_us: float) -> float | None:
        """The send interval (s) that SET_MESSAGE_INTERVAL with param2 = interval_us > 0 sets,
        or None to refuse it (DENIED). Here: as asked."""
        return interval_us * 1e-6

    def prearm_ok(self, now: float) -> bool:
        return False

    def param_refused(self, name: str, value: float) -> str | None:
        """Why a PARAM_SET of a valid value is refused all the same (None: it is not)."""
        return None

    def take_notices(self) -> list:
        out, self.notices = self.notices, []
        return out
