"""`hexa-offboard sim`: the MAVLink loopback simulator (implemented in the top-level `sim` package)."""

from __future__ import annotations

from sim.cli import DESCRIPTION, HELP, add_arguments, run

__all__ = ["HELP", "DESCRIPTION", "add_arguments", "run"]
