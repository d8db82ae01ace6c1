"""PX4 parameters for a deployment's airframe (pure): the values, one reason per line, and the
files a ground station loads.

Formats (see docs/simulator.md, "fc-setup"):
* `px4.params`: QGroundControl's parameter file: tab-separated `vehicle-id component-id NAME
  VALUE TYPE` (TYPE 6 = MAV_PARAM_TYPE_INT32, 9 = REAL32), `#` lines are comments (each value
  has one above it). QGC: Vehicle Setup > Parameters > Tools > Load from file.
* `px4-mavproxy.parm`: MAVProxy's `NAME VALUE` lines (`param load px4-mavproxy.parm`), the same
  comments.
* `README.md`: the same table with the reasons and every warning.

The simulator's px4-1.14 profile reads either file (`simulator.params_file`, `sim --params`).
"""

from __future__ import annotations

import math
import os

import numpy as np

from hexa_offboard.autopilots.px4 import effectiveness, rotor_parameters, thrust_scale

MAX_ROTORS = 12  # CA_ROTOR_COUNT's maximum from about v1.14 (8 in v1.13)
INT_PARAMS = {"CA_AIRFRAME", "CA_ROTOR_COUNT", "CA_R_REV", "CA_METHOD", "COM_OBL_RC_ACT", "NAV_RCL_ACT",
              "MAV_TYPE", "MAV_1_CONFIG", "MAV_1_MODE", "MAV_1_RATE", "SER_TEL2_BAUD", "MAV_FWDEXTSP"}
MAV_TYPES = {3: 15, 4: 2, 6: 13, 8: 14}  # rotor count -> MAV_TYPE tricopter, quadrotor, hexarotor, octorotor
GRAVITY = 9.81

# Offboard-loss choice and its timeout (docs/simulator.md explains them).
OFFBOARD_LOSS_TIMEOUT_S = 0.5
OFFBOARD_LOSS_ACTION_LAND = 4


def airframe_parameters(airframe, warnings=None) -> dict:
    """The parameters that describe the airframe itself: CA_*, THR_MDL_FAC, MPC_THR_HOVER, MC_YAWRATE_K, MAV_TYPE."""
    return {name: value for name, (value, _) in _airframe_lines(airframe, warnings if warnings is not None else []).items()}


def _thr_mdl_fac(airframe, warnings) -> tuple:
    model = (airframe.motor_config or {}).get("model", "signed_square")
    if model == "signed_square":
        return 1.0, "the ESCs follow thrust = CT x|x| (the airframe's signed_square model): factor 1 linearises it exactly"
    table = np.asarray(airframe.motor_config["table"], dtype=float)
    pos = table[table[:, 0] > 0.0]
    tmax = float(np.max(airframe.thrust_max))
    x, rel = pos[:, 0], pos[:, 1] / tmax
    # least squares of rel - x = f (x^2 - x)
    a = x * x - x
    f = float(np.clip((a @ (rel - x)) / max(float(a @ a), 1e-12), 0.0, 1.0))
    warnings.append(f"THR_MDL_FAC {f:.2f} is a least-squares fit of the measured thrust table (positive half); PX4's curve is one parameter")
    return f, "fitted to the airframe's measured thrust table"


# PX4's rate-loop defaults (src/modules/mc_rate_control/mc_rate_control_params.c): MC_ROLLRATE_P,
# MC_YAWRATE_P; fc-setup leaves them and scales the yaw loop with MC_YAWRATE_K.
PX4_ROLLRATE_P = 0.15
PX4_YAWRATE_P = 0.2


def torque_per_unit(rotors) -> tuple:
    """(roll, yaw) N m of one unit of PX4's normalised torque: ControlAllocationPseudoInverse's
    normalisation (roll/pitch: the pinv column's norm over half its non-zero entries, the larger of
    the two; yaw: the column's largest entry), as sim/autopilots/px4_allocation.py follows it."""
    mix = np.linalg.pinv(effectiveness(rotors))
    rp = []
    for axis in (0, 1):
        col = mix[:, axis]
        nz = int(np.count_nonzero(np.abs(col) > 1e-3))
        rp.append(math.sqrt(float(col @ col) / (nz / 2.0)) if nz else 0.0)
    roll, yaw = max(rp), float(np.max(mix[:, 2]))
    return (1.0 / roll if roll > 0.0 else 0.0), (1.0 / yaw if yaw > 0.0 else 0.0)


def yaw_rate_gain_scale(rotors, inertia) -> tuple:
    """MC_YAWRATE_K: PX4's yaw-rate defaults are tuned for a planar multirotor, whose yaw comes
    from the rotors' drag torque alone and is weak; its normalised torque is a physical one that
    depends on the geometry. On a tilted-rotor frame r x u adds to it (15.7 N m a unit on the
    45 deg hexarotor against 1.5 flat), and the default gains make a yaw-rate loop faster than
    PX4's own roll loop on the same vehicle, which the 50 ms rotors and their spin-up reaction
    torque (about the rotor axis: the drag torque's sense, against the tilt's yaw) drive unstable:
    a growing ~5 Hz yaw oscillation that in AUTO.LAND ended with the motors saturated on yaw and a
    1.9 m/s touch-down (docs/safety.md "Stop paths"). K caps the yaw loop gain, K P tau_yaw / Izz
    (1/s), at the roll loop's, P tau_roll / Ixx, with PX4's default P of each: a multiplier of
    P, I and D (RateControl), so the tune's shape stays PX4's. 1 (PX4's default) where the yaw
    loop is the slower, as on a planar frame."""
    roll_nm, yaw_nm = torque_per_unit(rotors)
    ixx, izz = float(inertia[0][0]), float(inertia[2][2])
    if not (roll_nm > 0.0 and yaw_nm > 0.0 and ixx > 0.0 and izz > 0.0):
        return 1.0, "PX4's default: this geometry's roll and yaw authority could not be compared"
    roll_loop = PX4_ROLLRATE_P * roll_nm / ixx
    yaw_loop = PX4_YAWRATE_P * yaw_nm / izz
    k = min(1.0, roll_loop / yaw_loop)
    return k, (f"yaw rate gain multiplier: a unit of PX4's yaw torque is {yaw_nm:.3g} N m here, so its default "
               f"MC_YAWRATE_P makes a {yaw_loop:.3g} 1/s yaw-rate loop; K brings it to the roll loop's {roll_loop:.3g} 1/s")


def _airframe_lines(airframe, warnings) -> dict:
    rotors = rotor_parameters(airframe)
    n = len(rotors)
    lines: dict = {}
    if n > MAX_ROTORS:
        warnings.append(f"{n} rotors: PX4 v1.14 configures at most {MAX_ROTORS} (v1.13: 8); rotors {MAX_ROTORS + 1}.. are left out")
        rotors = rotors[:MAX_ROTORS]
    elif n > 8:
        warnings.append(f"{n} rotors: PX4 v1.13 configures at most 8; v1.14 and later take up to {MAX_ROTORS}")
    lines["CA_AIRFRAME"] = (0, "Multirotor: tilted rotor axes are expressed by CA_ROTORn_AX/AY/AZ (PX4 has no omnidirectional airframe)")
    lines["CA_ROTOR_COUNT"] = (len(rotors), "rotors of the airframe, in its order: rotor 0 is Motor 1")
    lines["CA_METHOD"] = (0, "pseudo-inverse with clipping: sequential desaturation (the multirotor default) never desaturates x/y thrust and would trade lift for side force")
    rev = 0
    for i, (r, rot) in enumerate(zip(rotors, airframe.rotors)):
        for key, what in (("PX", "m, position x (FRD)"), ("PY", "m, position y"), ("PZ", "m, position z"),
                          ("AX", "thrust axis x (FRD)"), ("AY", "thrust axis y"), ("AZ", "thrust axis z")):
            lines[f"CA_ROTOR{i}_{key}"] = (r[key], what)
        lines[f"CA_ROTOR{i}_CT"] = (r["CT"], "N at full output: the airframe's thrust_max")
        spin = "CCW" if r["KM"] > 0 else "CW" if r["KM"] < 0 else "no drag torque"
        lines[f"CA_ROTOR{i}_KM"] = (r["KM"], f"moment ratio, positive for CCW (= -km of the airframe): {spin}")
        if rot.thrust_min < 0.0:
            rev |= 1 << i
            if abs(abs(rot.thrust_min) - rot.thrust_max) > 1e-9 * max(1.0, rot.thrust_max):
                warnings.append(
                    f"rotor {i + 1}: reverse thrust {-rot.thrust_min:g} N differs from forward {rot.thrust_max:g} N; "
                    "PX4 uses one CT both ways, so its negative thrust is off by that ratio"
                )
    lines["CA_R_REV"] = (rev, "bitmask of reversible (3-D) motors: bit i = Motor i+1")
    f, why = _thr_mdl_fac(airframe, warnings)
    lines["THR_MDL_FAC"] = (f, why)
    scale_z = thrust_scale(rotors)[2]
    hover = airframe.mass * GRAVITY * scale_z
    if not 0.1 <= hover <= 0.8:
        warnings.append(f"hover thrust {hover:.3f} is outside PX4's MPC_THR_HOVER range 0.1..0.8; clamped")
    lines["MPC_THR_HOVER"] = (round(min(0.8, max(0.1, hover)), 4),
                              "normalised z thrust that holds m g with PX4's per-axis thrust scale (its failsafe starts from it)")
    k, why = yaw_rate_gain_scale(rotors, airframe.inertia)
    lines["MC_YAWRATE_K"] = (round(k, 4), why)
    mav_type = MAV_TYPES.get(len(rotors), 13)
    if len(rotors) not in MAV_TYPES:
        warnings.append(f"{len(rotors)} rotors has no MAV_TYPE of its own; hexarotor (13) is written")
    lines["MAV_TYPE"] = (mav_type, "multirotor type: the scalar thrust of SET_ATTITUDE_TARGET is filled only for multirotor types")
    if (airframe.motor_config or {}).get("dead_band", 0.0):
        warnings.append("the ESC dead band of the airframe's motor model is unknown to PX4: small thrusts near zero are lost")
    return lines


def _behaviour_lines(dep, warnings) -> dict:
    lines: dict = {}
    lines["COM_OF_LOSS_T"] = (
        OFFBOARD_LOSS_TIMEOUT_S,
        "s without setpoints before PX4 takes over: the companion streams at "
        f"{dep.control.rate_hz:g} Hz and stops streaming once its telemetry is {dep.failsafe.telemetry_timeout_s:g} s old; "
        "0.5 s is over 100 missed setpoints yet a short hand-over (PX4 default 1.0)",
    )
    lines["COM_OBL_RC_ACT"] = (
        OFFBOARD_LOSS_ACTION_LAND,
        "Land on offboard loss: without RC the default Position mode hovers until the battery is empty, Hold needs GPS "
        "and hovers too, Return needs GPS and climbs to RTL_RETURN_ALT; Land descends where it is with z-only thrust and disarms",
    )
    lines["NAV_RCL_ACT"] = (3, "Land on RC loss, should an RC be connected and then lost (no RC at arming: PX4 ignores RC loss)")
    at = dep.control.attitude_thrust
    for name, value, axis in zip(("MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P"), at.attitude_p, ("roll", "pitch", "yaw")):
        lines[name] = (value, f"{axis} attitude gain, rad/s per rad: control.attitude_thrust.attitude_p, which the companion's attitude lead divides by")
    for name, value, axis in zip(("MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX"), at.rate_max_deg_s, ("roll", "pitch", "yaw")):
        lines[name] = (value, f"deg/s, the {axis} rate PX4 may command: control.attitude_thrust.rate_max_deg_s (the mission's peak rate must fit: hexa-offboard check)")
    lines["MAV_FWDEXTSP"] = (1, "forward external setpoints (PX4 default): SET_ATTITUDE_TARGET reaches the controllers")
    ep = dep.link.endpoint
    if ep.datagram:
        lines["MAV_1_CONFIG"] = (102, "MAVLink instance 1 on TELEM 2 for the companion (a UDP link needs a MAVLink router or "
                                      "PX4's Ethernet instance on the companion's side: check your wiring)")
    else:
        lines["MAV_1_CONFIG"] = (102, f"MAVLink instance 1 on TELEM 2, wired to the companion's {ep.device}")
    lines["MAV_1_MODE"] = (2, "Onboard mode (instance 1's default): the companion's streams (ATTITUDE_QUATERNION 50 Hz, LOCAL_POSITION_NED 30 Hz, ...)")
    lines["MAV_1_RATE"] = (0, "bytes/s; 0 = half the link's maximum")
    baud = ep.baud if not ep.datagram and ep.baud else 921600
    lines["SER_TEL2_BAUD"] = (baud, "baud of TELEM 2, the companion's serial link")
    warnings.append("MAV_1_CONFIG 102 (TELEM 2), MAV_1_MODE 2 (Onboard), SER_TEL2_BAUD are read from copies of PX4's "
                    "module.yaml / serial config, not from a firmware: review them in QGroundControl against your wiring")
    return lines


def warnings(dep) -> list[str]:
    """Where the deployment's airframe cannot be expressed exactly in PX4's parameters."""
    out: list = []
    _airframe_lines(dep.airframe, out)
    _behaviour_lines(dep, out)
    return out


def generate(dep) -> dict[str, str]:
    """{file name: text}: px4.params, px4-mavproxy.parm, README.md."""
    warnings: list = []
    lines = _airframe_lines(dep.airframe, warnings)
    lines.update(_behaviour_lines(dep, warnings))
    sysid = dep.link.fc_system_id or 1
    compid = dep.link.fc_component_id or 1
    head = [f"# PX4 parameters for {dep.airframe.name} (deployment {dep.source}), written by hexa-offboard fc-setup --fc px4",
            "# for PX4 v1.14 and later (attitude + 3-D thrust offboard). Nothing here was run on real firmware.",
            *(f"# WARNING: {w}" for w in warnings)]
    qgc = [f"# Onboard parameters for Vehicle {sysid}", "#", *head, "#", "# Vehicle-Id Component-Id Name Value Type"]
    proxy = list(head)
    rows = ["| parameter | value | why |", "| --- | --- | --- |"]
    for name, (value, why) in lines.items():
        kind = 6 if name in INT_PARAMS else 9
        text = str(int(value)) if kind == 6 else _float(value)
        qgc += [f"# {name}: {why}", f"{sysid}\t{compid}\t{name}\t{text}\t{kind}"]
        proxy += [f"# {why}", f"{name} {text}"]
        rows.append(f"| {name} | {text} | {why} |")
    readme = [f"# PX4 set-up for {dep.airframe.name}", "",
              "Load `px4.params` in QGroundControl (Vehicle Setup > Parameters > Tools > Load from file) or "
              "`param load px4-mavproxy.parm` in MAVProxy, reboot, then check the values in QGroundControl. "
              "The simulator reads the same file: `hexa-offboard sim --fc px4-1.14 --params px4.params`.", "",
              "## Warnings", "", *([f"- {w}" for w in warnings] or ["- none"]), "", "## Parameters", "", *rows, ""]
    return {"px4.params": "\n".join(qgc) + "\n", "px4-mavproxy.parm": "\n".join(proxy) + "\n", "README.md": "\n".join(readme)}


def write_files(dep, out_dir) -> list[str]:
    """Write generate(dep) into out_dir (made if missing); returns the paths written."""
    os.makedirs(os.fspath(out_dir), exist_ok=True)
    written = []
    for name, text in generate(dep).items():
        path = os.path.join(os.fspath(out_dir), name)
        with open(path, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        written.append(path)
    return written


def _float(value: float) -> str:
    if not math.isfinite(value):
        raise ValueError(f"non-finite parameter value {value}")
    text = f"{value:.9g}"
    return text if any(c in text for c in ".e") else text + ".0"
