"""Simulated autopilot profiles: one module per firmware, chosen by `simulator.autopilot` or
`hexa-offboard sim --fc NAME` (sim/autopilots/base.py describes what a profile provides).

    px4-1.14   PX4 v1.14 and later: SET_ATTITUDE_TARGET with thrust_body, its attitude/rate loops
               and control allocator, the failsafe framework (the default)
    px4-1.13   PX4 v1.13 with a group-0 pass-through mixer for SET_ACTUATOR_CONTROL_TARGET (#139)
    ardupilot  ArduCopter 4.5 with the 6-DoF scripting frame, running fc-setup's Lua frame script and
               per-motor bridge (#139 through the bridge's SRV_Channels overrides)
"""

from __future__ import annotations

import importlib

PROFILES = {
    "px4-1.14": ("sim.autopilots.px4_1_14", "PX4v114"),
    "px4-1.13": ("sim.autopilots.px4_1_13", "PX4v113"),
    "ardupilot": ("sim.autopilots.ardupilot", "ArduCopter"),
}
DEFAULT_PROFILE = "px4-1.14"


def profile_class(name: str):
    """The profile class for a name; ValueError naming the known ones otherwise."""
    if name not in PROFILES:
        raise ValueError(f"unknown autopilot profile {name!r} (known: {', '.join(PROFILES)})")
    module, cls = PROFILES[name]
    return getattr(importlib.import_module(module), cls)
