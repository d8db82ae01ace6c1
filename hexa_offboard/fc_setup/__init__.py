"""Flight-controller setup generated from an airframe: parameter files and scripts, one module
per autopilot (`ardupilot`: the 6-DoF frame script, the per-motor bridge, the parameter file;
`px4`: the CA_* geometry and the offboard hand-over parameters). Each module is pure (deployment
or airframe -> {filename: text}) plus a small writer (`write_files(dep, out_dir) -> paths`).

`GENERATORS` maps `hexa-offboard fc-setup --fc NAME` to its module."""

GENERATORS = {"px4": "hexa_offboard.fc_setup.px4", "ardupilot": "hexa_offboard.fc_setup.ardupilot"}
