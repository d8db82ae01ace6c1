"""How long before a deadline the service's wait stops sleeping and spins.

Every sleep wakes late by the scheduler's latency: a few microseconds on an idle core, tens on
a busy or virtual one; and after waking the wait still reads what arrived (offboard.RealClock).
The wait sleeps until `margin` before the deadline, then spins; a fixed margin large enough for
a busy machine burns it on every tick of a quiet one (80 us a tick is 2 % of a core at 250 Hz,
8 % at 1 kHz). SpinMargin learns it instead: the 90th percentile of the recent overshoots (from
the planned wake-up to ready-to-spin), plus a little, within [lo, hi]. Nine ticks in ten then
still land on the spin (lateness about a microsecond); the tenth is late by what its overshoot
exceeded the margin. Pure: the caller measures and feeds it.

    margin = SpinMargin()
    wake = deadline - margin.value
    ...sleep until `wake`, read what came...
    margin.observe(time.monotonic() - wake)
"""

from __future__ import annotations


class SpinMargin:
    def __init__(self, lo: float = 10e-6, hi: float = 80e-6, window: int = 50, quantile: float = 0.9, headroom: float = 5e-6):
        if not 0.0 < lo <= hi:
            raise ValueError("SpinMargin needs 0 < lo <= hi")
        self.lo, self.hi, self.window, self.quantile, self.headroom = lo, hi, window, quantile, headroom
        self.value = hi  # start safe: the fixed margin of before
        self._samples: list[float] = []

    def observe(self, overshoot: float) -> None:
        """One wake-up's lateness past the time it was asked for (seconds, may be < 0)."""
        s = self._samples
        s.append(overshoot)
        if len(s) >= self.window:
            s.sort()
            q = s[min(len(s) - 1, int(self.quantile * len(s)))]
            self.value = min(self.hi, max(self.lo, q + self.headroom))
            s.clear()
