"""The fault campaign of issue 7: the service against the loopback simulator over real UDP on
127.0.0.1 while things go wrong, each case checking the documented behaviour (docs/safety.md),
that the flight log is complete to its last tick, and that no command was computed from a state
older than telemetry.max_state_age_s.

Lockstep time (tests/sitl_helpers.py) with fixed seeds makes every flight repeatable; every time
below is simulated time.
"""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from hexa_offboard.offboard import LockstepClock
from sitl_helpers import STEP

# ---------------------------------------------------------------------------- the lockstep clock


def _stamps_in_step(k, slow_hz):
    """What the simulator stamps while it handles a datagram in step k (physics at 1 kHz, stamps in
    whole ms): a stream at the step rate at the step's start, and a slower stream (PX4's default
    30 Hz position, or any rate the FC keeps) at the first physics tick after each of its periods."""
    out = [k * STEP]
    first_ms = round(k * STEP * 1000)
    for ms in range(first_ms, first_ms + round(STEP * 1000)):
        if math.floor(ms * slow_hz / 1000 - 1e-9) != math.floor((ms - 1) * slow_hz / 1000 - 1e-9):
            out.append(ms / 1000)
    return out


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 5000), st.sampled_from([30.0, 40.0, 50.0, 70.0]), st.lists(st.booleans(), min_size=20, max_size=200))
def test_lockstep_clock_recognises_a_reply_wherever_it_falls_in_the_step(k0, slow_hz, fast_lost):
    """Lost telemetry must not make the clock wait out its timeout on every later tick: a reply
    stamped at the start of its step counts as much as one stamped 3 ms into it."""
    clock = LockstepClock(STEP)
    for n, lost in enumerate(fast_lost, start=1):
        clock.on_send()  # our n-th datagram: the simulator handles it in step k0 + n - 1
        assert not clock._caught_up()
        stamps = _stamps_in_step(k0 + n - 1, slow_hz)
        for s in stamps[1:] if lost else stamps:
            clock.observe(s)
            assert clock._caught_up()
