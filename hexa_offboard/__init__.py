"""hexa-offboard: offboard geometric SE(3) control for fully-actuated multirotors."""

__version__ = "0.1.0"
