"""Seeded, reproducible link faults and sensor noise (pure: the caller passes simulated time).

Each direction has its own random stream derived from the seed, so changing the receive-side
settings does not change which outgoing datagrams are lost. A datagram is either dropped (with
probability `loss`) or delivered at `now + latency + U(0, jitter)`, but never before the datagram
queued ahead of it: jitter delays, it does not reorder (loopback UDP keeps order too).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from hexa_offboard.se3 import exp_so3
from sim.config import DirectionFaults, SensorNoise


class DelayLine:
    """One direction of a link: lossy, delaying, order-preserving queue of items."""

    def __init__(self, faults: DirectionFaults, rng: np.random.Generator):
        self.faults = faults
        self._rng = rng
        self._queue: deque = deque()
        self._last_due = -math.inf
        self.dropped = 0
        self.passed = 0

    def set_faults(self, faults: DirectionFaults) -> None:
        self.faults = faults

    def push(self, now: float, item) -> bool:
        """Queue `item`; False if the loss model dropped it."""
        f = self.faults
        if f.loss > 0.0 and self._rng.random() < f.loss:
            self.dropped += 1
            return False
        delay = f.latency + (self._rng.random() * f.jitter if f.jitter > 0.0 else 0.0)
        due = max(now + delay, self._last_due)
        self._last_due = due
        self._queue.append((due, item))
        self.passed += 1
        return True

    def pop_due(self, now: float) -> list:
        out = []
        q = self._queue
        while q and q[0][0] <= now:
            out.append(q.popleft()[1])
        return out

    def next_due(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def __len__(self) -> int:
        return len(self._queue)


class SensorNoiseModel:
    """Adds seeded white noise to the measurements the telemetry reports."""

    def __init__(self, noise: SensorNoise, rng: np.random.Generator):
        self.noise = noise
        self._rng = rng

    def vec(self, value, sigma: float) -> np.ndarray:
        value = np.asarray(value, dtype=float)
        if sigma <= 0.0:
            return value
        return value + self._rng.normal(0.0, sigma, size=value.shape)

    def rotation(self, R: np.ndarray) -> np.ndarray:
        sigma = self.noise.attitude
        if sigma <= 0.0:
            return R
        return R @ exp_so3(self._rng.normal(0.0, sigma, size=3))


def make_rngs(seed: int) -> dict:
    """Independent generators per purpose, all derived from one seed."""
    names = ("rx", "tx", "noise")
    children = np.random.SeedSequence(seed).spawn(len(names))
    return {n: np.random.default_rng(c) for n, c in zip(names, children)}
