"""`hexa-offboard fc-setup`: the parameter files a flight controller needs for a deployment."""

from __future__ import annotations

import importlib

from hexa_offboard.paths import default_config

HELP = "write the flight controller's parameter files for a deployment's airframe"
DESCRIPTION = """\
Write what a ground station loads into the flight controller so that it flies the deployment's
airframe and hands over safely when the companion stops:

  --fc px4   px4.params (QGroundControl: tab-separated vehicle-id, component-id, name, value,
             type, one '#' comment line above each value), px4-mavproxy.parm (MAVProxy
             'NAME VALUE'), README.md (every value with its reason, and the warnings):
             CA_AIRFRAME, CA_ROTOR_COUNT, CA_ROTORn_PX/PY/PZ/AX/AY/AZ/CT/KM, CA_R_REV,
             CA_METHOD 0, THR_MDL_FAC, MPC_THR_HOVER, MC_YAWRATE_K (PX4's yaw-rate tune scaled to
             the geometry's yaw authority), MAV_TYPE, COM_OF_LOSS_T, COM_OBL_RC_ACT,
             NAV_RCL_ACT, MAV_FWDEXTSP and the companion's MAVLink instance.

Warnings (printed, and written into the files) say where the airframe cannot be expressed
exactly. The simulator's px4-1.14 profile reads the same file:
`hexa-offboard sim --fc px4-1.14 --params DIR/px4.params`.

Exit codes: 0 written, 2 bad configuration or unknown --fc, 1 the files could not be written.

examples:
  hexa-offboard fc-setup --fc px4
  hexa-offboard fc-setup --fc px4 --config config/px4_serial_example.yaml --out fc/
"""


def add_arguments(p) -> None:
    from hexa_offboard.fc_setup import GENERATORS

    p.add_argument("--fc", required=True, metavar="NAME", help=f"flight controller: {', '.join(GENERATORS)}")
    p.add_argument("--config", default=default_config("sitl.yaml"), help="deployment YAML (default: %(default)s)")
    p.add_argument("--out", default=".", metavar="DIR", help="folder for the files (default: the current one)")


def run(args) -> int:
    from hexa_offboard.config import load_deployment
    from hexa_offboard.errors import ConfigError, HexaError
    from hexa_offboard.fc_setup import GENERATORS

    if args.fc not in GENERATORS:
        raise ConfigError(f"unknown flight controller {args.fc!r} (known: {', '.join(GENERATORS)})", source="command line", key="--fc")
    dep = load_deployment(args.config)
    generator = importlib.import_module(GENERATORS[args.fc])
    try:
        written = generator.write_files(dep, args.out)
    except OSError as exc:
        raise HexaError(f"cannot write to {args.out}: {exc.strerror or exc}") from None
    for w in getattr(generator, "warnings", lambda dep: [])(dep):
        print(f"hexa-offboard fc-setup: warning: {w}")
    print(f"hexa-offboard fc-setup: wrote {', '.join(written)}")
    return 0
