"""Constant-memory percentiles for long runs (tick lateness, state age, compute time).

Log-spaced bins, 2 % wide, from 0.1 us to 100 s: a 10-minute flight at 500 Hz costs the same
few kilobytes as a 10-second one, and a percentile is exact to the bin width.
"""

from __future__ import annotations

import math

import numpy as np

_LO = 1e-7  # s
_HI = 100.0  # s
_RATIO = 1.02
_N = int(math.ceil(math.log(_HI / _LO) / math.log(_RATIO))) + 2
_LOG_LO = math.log(_LO)
_INV_LOG_RATIO = 1.0 / math.log(_RATIO)


class Histogram:
    def __init__(self):
        self.counts = [0] * _N  # a list: adding to a numpy element costs more than the rest of add()
        self.n = 0
        self.max = -math.inf
        self.total = 0.0

    def add(self, x: float) -> None:
        """x in seconds; values <= 0 fall in the first bin."""
        if not x == x:  # NaN
            return
        if x <= _LO:
            i = 0
        else:
            i = min(int((math.log(x) - _LOG_LO) * _INV_LOG_RATIO) + 1, _N - 1)
        self.counts[i] += 1
        self.n += 1
        self.total += x
        if x > self.max:
            self.max = x

    def percentile(self, q: float) -> float:
        """q in [0, 100]; seconds (the bin's geometric centre); NaN when empty."""
        if self.n == 0:
            return math.nan
        target = q / 100.0 * self.n
        cum = np.cumsum(self.counts)
        i = int(np.searchsorted(cum, max(target, 1e-12)))
        if i == 0:
            return 0.0
        return _LO * _RATIO ** (i - 0.5)

    def mean(self) -> float:
        return self.total / self.n if self.n else math.nan
