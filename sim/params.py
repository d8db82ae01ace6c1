"""The simulator's parameters, served over the MAVLink parameter protocol.

The table is the simulator's own SIM_* fault knobs plus the parameters of the autopilot profile
(sim/autopilots/*.py declare theirs with PX4's names and defaults). All travel as
MAV_PARAM_TYPE_REAL32 (the simulator advertises MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT), so
integer-valued ones travel as plain floats, not PX4's byte-wise encoding.

`read_params_file(path)` reads the files a ground station loads: QGroundControl's
tab-separated "vehicle-id component-id NAME VALUE TYPE" lines, MAVProxy's "NAME VALUE" lines and
Mission Planner's "NAME,VALUE" lines, `#` starting a comment line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hexa_offboard.errors import ConfigError
from hexa_offboard.yamlcheck import read_config_bytes, short


@dataclass(frozen=True)
class ParamDef:
    name: str
    default: float
    minimum: float
    maximum: float
    description: str
    integer: bool = False


SIM_DEFS = (
    ParamDef("SIM_LOSS_RX", 0.0, 0.0, 1.0, "probability an incoming datagram is dropped"),
    ParamDef("SIM_LOSS_TX", 0.0, 0.0, 1.0, "probability an outgoing datagram is dropped"),
    ParamDef("SIM_LAT_RX", 0.0, 0.0, 10.0, "s latency of incoming datagrams (simulated time)"),
    ParamDef("SIM_LAT_TX", 0.0, 0.0, 10.0, "s latency of outgoing datagrams (simulated time)"),
    ParamDef("SIM_JIT_RX", 0.0, 0.0, 10.0, "s jitter of incoming datagrams"),
    ParamDef("SIM_JIT_TX", 0.0, 0.0, 10.0, "s jitter of outgoing datagrams"),
    ParamDef("SIM_SPEED", 1.0, 0.01, 1000.0, "realtime pacing: simulated seconds per wall second"),
)


class ParamTable:
    """Ordered parameter values; the index is the PARAM_VALUE param_index."""

    def __init__(self, defs=SIM_DEFS, initial: dict | None = None):
        self.defs = {d.name: d for d in defs}
        self._names = [d.name for d in defs]
        self._values = {d.name: d.default for d in defs}
        self.version = 0  # +1 per change, so a user can recompute what depends on the values
        for name, value in (initial or {}).items():
            if self.set(name, value) is None:
                raise ValueError(f"parameter {name}: value {value} is out of range or unknown")

    def __len__(self) -> int:
        return len(self._names)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def names(self) -> list[str]:
        return list(self._names)

    def index(self, name: str) -> int:
        return self._names.index(name)

    def name_at(self, index: int) -> str | None:
        return self._names[index] if 0 <= index < len(self._names) else None

    def set(self, name: str, value: float) -> float | None:
        """Set and return the stored value, or None if the name is unknown or the value invalid."""
        d = self.defs.get(name)
        if d is None or isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return None
        if not d.minimum <= value <= d.maximum:
            return None
        if d.integer:
            if abs(value - round(value)) > 1e-6:
                return None
            value = float(round(value))
        self._values[name] = float(value)
        self.version += 1
        return self._values[name]


def read_params_file(path: str) -> dict:
    """{NAME: value} from a QGroundControl .params or a MAVProxy parameter file."""
    out: dict = {}
    try:
        lines = read_config_bytes(path, "a parameter file").decode("utf-8").splitlines()
    except UnicodeDecodeError:
        raise ConfigError("file is not UTF-8 text", source=path) from None
    for number, raw in enumerate(lines, 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if "\t" in line:
            fields = line.split("\t")
        elif "," in line:  # Mission Planner / ArduPilot's NAME,VALUE (what fc-setup --fc ardupilot writes)
            fields = line.split(",")
        else:
            fields = line.split()
        fields = [f.strip() for f in fields if f.strip()]
        if len(fields) == 5:  # QGC: vehicle-id, component-id, name, value, MAV_PARAM_TYPE
            name, text = fields[2], fields[3]
        elif len(fields) == 2:  # MAVProxy
            name, text = fields
        else:
            raise ConfigError(f"line {number}: expected 'NAME VALUE' or QGC's 5 tab-separated fields, got {short(raw)}", source=path)
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"line {number}: {short(name)}: {short(text)} is not a number", source=path) from None
        out[name] = value
    return out
