"""The MAVLink loopback simulator: a PX4-like flight-controller stand-in for the airframe.

    import sim
    cfg = sim.load_config("config/sitl.yaml")           # or sim.config_from_data(dict, ...)
    with sim.SimulatorThread(cfg) as handle:             # background thread, own event loop
        handle.addresses["companion"]                    # bound (host, port)
        handle.snapshot().position                       # simulated truth (NED)
    await sim.Simulator(cfg).run()                        # inside an asyncio program
    proc = sim.SimProcess.start("config/sitl.yaml", "--speed", "2")   # child process

The pure core (sim.core.SimCore: vehicle, autopilot, protocol) takes explicit simulated time;
sim.server is the asyncio shell. See docs/simulator.md.
"""

from sim.config import Event, SimConfig, config_from_data, load_config, parse_event_spec
from sim.core import SimCore
from sim.runner import SimProcess, SimulatorThread
from sim.server import Simulator, Snapshot

__all__ = [
    "Event",
    "SimConfig",
    "SimCore",
    "SimProcess",
    "Simulator",
    "SimulatorThread",
    "Snapshot",
    "config_from_data",
    "load_config",
    "parse_event_spec",
]
