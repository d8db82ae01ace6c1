"""Where the bundled configuration lives, so defaults work from any working directory."""

from __future__ import annotations

import os
import time

# The repository's config/ folder (beside the package in a source checkout or editable install).
BUNDLED_CONFIG_DIR = os.path.normpath(os.path.join(os.path.dirname(__file__), "..", "config"))


def default_config(relative: str) -> str:
    """`relative` (e.g. "sitl.yaml") under ./config if that exists, else the bundled copy.

    The ./config form is kept when it exists so messages show the short path users typed.
    """
    local = os.path.join("config", relative)
    if os.path.exists(local):
        return local
    return os.path.join(BUNDLED_CONFIG_DIR, relative)


def new_run_folder(base: str, prefix: str) -> str:
    """Create and return base/<prefix>-YYYYmmdd-HHMMSS, with -2, -3, ... if that exists already
    (two runs in one second); HexaError with the OS's reason if it cannot be created."""
    from hexa_offboard.errors import HexaError

    stamp = os.path.join(base, f"{prefix}-{time.strftime('%Y%m%d-%H%M%S')}")
    path, k = stamp, 1
    while True:
        try:
            os.makedirs(path)
            return path
        except FileExistsError:
            k += 1
            path = f"{stamp}-{k}"
        except OSError as exc:
            raise HexaError(f"cannot create the log directory {path}: {exc.strerror}") from None


# The bundled SITL deployment per simulator profile when the user gives no --config: a profile
# whose parameters and service settings differ from config/sitl.yaml's (PX4) has its own file.
FC_SITL_CONFIGS = {"ardupilot": "ardupilot_sitl.yaml"}


def sitl_config_for(fc: str | None, config: str) -> str:
    """`config`, or the profile's own bundled file if `config` is the default config/sitl.yaml."""
    if fc in FC_SITL_CONFIGS and config == default_config("sitl.yaml"):
        return default_config(FC_SITL_CONFIGS[fc])
    return config
