"""The simulator's own parameters, served over the MAVLink parameter protocol.

All are MAV_PARAM_TYPE_REAL32 (the simulator advertises MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT), so
integer-valued ones (COM_OBL_ACT) travel as plain floats, not PX4's byte-wise encoding.
Names are PX4's where PX4 has the same parameter; SIM_* are the simulator's fault knobs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ParamDef:
    name: str
    default: float
    minimum: float
    maximum: float
    description: str
    integer: bool = False


_DEFS = (
    ParamDef("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s without offboard setpoints before the failsafe"),
    ParamDef("COM_OBL_ACT", 0.0, 0.0, 1.0, "offboard-loss action: 0 land (AUTO.LAND), 1 hold (AUTO.LOITER)", True),
    ParamDef("COM_DISARM_LAND", 2.0, 0.0, 20.0, "s landed before the automatic disarm (0: at once)"),
    ParamDef("COM_DISARM_PRFLT", 10.0, 0.0, 120.0, "s armed on the ground outside OFFBOARD before disarming"),
    ParamDef("MPC_LAND_SPEED", 0.7, 0.1, 3.0, "m/s descent speed of AUTO.LAND"),
    ParamDef("SIM_LOSS_RX", 0.0, 0.0, 1.0, "probability an incoming datagram is dropped"),
    ParamDef("SIM_LOSS_TX", 0.0, 0.0, 1.0, "probability an outgoing datagram is dropped"),
    ParamDef("SIM_LAT_RX", 0.0, 0.0, 10.0, "s latency of incoming datagrams (simulated time)"),
    ParamDef("SIM_LAT_TX", 0.0, 0.0, 10.0, "s latency of outgoing datagrams (simulated time)"),
    ParamDef("SIM_JIT_RX", 0.0, 0.0, 10.0, "s jitter of incoming datagrams"),
    ParamDef("SIM_JIT_TX", 0.0, 0.0, 10.0, "s jitter of outgoing datagrams"),
    ParamDef("SIM_SPEED", 1.0, 0.01, 1000.0, "realtime pacing: simulated seconds per wall second"),
)
PARAM_DEFS = {d.name: d for d in _DEFS}


class ParamTable:
    """Ordered parameter values; the index is the PARAM_VALUE param_index."""

    def __init__(self, initial: dict | None = None):
        self._names = [d.name for d in _DEFS]
        self._values = {d.name: d.default for d in _DEFS}
        for name, value in (initial or {}).items():
            if self.set(name, value) is None:
                raise ValueError(f"parameter {name}: value {value} is out of range or unknown")

    def __len__(self) -> int:
        return len(self._names)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def names(self) -> list[str]:
        return list(self._names)

    def index(self, name: str) -> int:
        return self._names.index(name)

    def name_at(self, index: int) -> str | None:
        return self._names[index] if 0 <= index < len(self._names) else None

    def set(self, name: str, value: float) -> float | None:
        """Set and return the stored value, or None if the name is unknown or the value invalid."""
        d = PARAM_DEFS.get(name)
        if d is None or not isinstance(value, (int, float)) or not math.isfinite(value):
            return None
        if not d.minimum <= value <= d.maximum:
            return None
        if d.integer:
            if abs(value - round(value)) > 1e-6:
                return None
            value = float(round(value))
        self._values[name] = float(value)
        return self._values[name]
