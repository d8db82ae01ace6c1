"""`hexa-offboard check`: validate a deployment without connecting, and print the pre-flight figures."""

from __future__ import annotations

import json
import math

import numpy as np

from hexa_offboard.paths import default_config

HELP = "validate a deployment YAML without connecting and print the pre-flight figures"
DESCRIPTION = """\
Read and validate a deployment (every key, every value, the airframe file), without touching the
network, and print what an engineer checks before a flight:

  the airframe's effectiveness matrix M (rows tau_x tau_y tau_z in N m per N, f_x f_y f_z) and
  its rank; F_min and T_min (N, N m: the force and torque the rotors guarantee in every
  direction); the force available in every direction at exactly zero torque and the
  worst-orientation hover margin = that force / (m g) (above 1 it hovers at any attitude);
  the gains and the loop frequencies they give; the link, ids and actuator message; the
  handshake switches (with a warning if auto_offboard/auto_arm are on off loopback); the
  mission, sampled end to end at zero tracking error: the largest thrust it needs per rotor and
  the share of samples the allocator can meet exactly; the failsafes.

A `simulator:` section, if there is one, is validated with the simulator's own reader (the one
`hexa-offboard sim` and `demo` use), so a typo there fails here too.

Exit codes: 0 valid (warnings allowed), 2 invalid (the message names the file, the key and the
reason).

examples:
  hexa-offboard check --config config/sitl.yaml
  hexa-offboard check --config config/px4_serial_example.yaml --json
"""

MISSION_SAMPLE_HZ = 50.0


def add_arguments(p) -> None:
    p.add_argument("--config", default=default_config("sitl.yaml"), help="deployment YAML (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def mission_feasibility(dep) -> dict:
    """Fly the mission's reference on paper: at zero error the controller's wrench is the model
    inversion; allocate it at MISSION_SAMPLE_HZ and report what the rotors would have to do."""
    from hexa_offboard.config import gravity_vector
    from hexa_offboard.mission import Mission
    from hexa_offboard.outputs import make_output
    from hexa_offboard.step import ControlStep

    af = dep.airframe
    step = ControlStep(af, dep.control.gains, gravity_vector(dep), make_output(dep.control.output, af, dep.control.attitude_thrust))
    mission = Mission(dep.mission, interaction=dep.control.interaction)
    mission.start(0.0, np.eye(4))
    tr = dep.mission.trajectory
    push = None
    if tr.type == "contact":  # in its contact phase the rotors also push the commanded force along -n
        n = np.array(tr.surface_normal) / np.linalg.norm(tr.surface_normal)
        push = -min(tr.force_n, dep.control.interaction.force_limit_n) * n
    t_end = mission.flight_end
    mission.begin_landing(t_end)
    t_end = mission.descent_end
    peak = np.zeros(af.n_rotors)
    peak_rate = np.zeros(3)  # rad/s, body axes of the reference
    exact = 0
    n = 0
    worst_t = None
    worst_unalloc = 0.0
    for t in np.arange(0.0, t_end, 1.0 / MISSION_SAMPLE_HZ):
        r = mission.reference_flat(float(t))
        x = (*r[:12], *r[12:18])  # the vehicle exactly on the reference: T_B = T_D
        extra = None
        if push is not None and mission.phase(float(t)) == "contact":
            R = np.array(r[:9]).reshape(3, 3)
            extra = (0.0, 0.0, 0.0, *(R.T @ push).tolist())
        res = step.run(x, r, extra).allocation
        peak_rate = np.maximum(peak_rate, np.abs(r[12:15]))
        n += 1
        exact += bool(res.exact)
        peak = np.maximum(peak, np.abs(res.thrusts))
        u = float(np.linalg.norm(res.unallocated))
        if u > worst_unalloc:
            worst_unalloc, worst_t = u, float(t)
    limit = np.maximum(np.abs(af.thrust_min), np.abs(af.thrust_max))
    return {
        "duration_s": float(t_end),
        "samples": n,
        "exact_fraction": exact / n if n else 1.0,
        "peak_thrust_N": peak.tolist(),
        "peak_thrust_fraction": float(np.max(peak / limit)),
        "worst_unallocated": worst_unalloc,
        "worst_unallocated_t_s": worst_t,
        "peak_rate_deg_s": np.degrees(peak_rate).tolist(),
    }


def gather(dep) -> tuple[dict, list[str]]:
    from hexa_offboard import design

    af = dep.airframe
    rep = design.airframe_report(af, dep.control.gravity)
    gains = dep.control.gains
    J = np.diag(af.inertia)
    K = gains.kp1
    # small-angle stiffness of as(K R_e)^v about body axis i is (tr K - K_ii) / 2
    k_rot = 0.5 * (np.trace(K) - np.diag(K))
    warnings = []
    link = dep.link
    ep = link.endpoint
    from hexa_offboard.config import link_warnings
    from hexa_offboard.gaincheck import check_gains

    warnings += link_warnings(dep)
    gain_report = check_gains(dep.airframe, dep.control.gains, dep.control.rate_hz, dep.control.gravity)
    warnings += gain_report.warnings
    if rep.hover_margin <= 1.0:
        warnings.append(f"hover margin {rep.hover_margin:.2f} <= 1: the airframe cannot hover at every orientation; keep the mission's attitudes moderate")
    feas = mission_feasibility(dep)
    if dep.control.output == "attitude_thrust":
        peak, limit = feas["peak_rate_deg_s"], dep.control.attitude_thrust.rate_max_deg_s
        over = [f"{axis} {p:.0f} > {lim:g} deg/s" for axis, p, lim in zip(("roll", "pitch", "yaw"), peak, limit) if p > lim]
        if over:
            warnings.append("the mission turns faster than PX4 may command (control.attitude_thrust.rate_max_deg_s, MC_*RATE_MAX): " + ", ".join(over) + "; raise them (fc-setup writes them) or slow the mission")
    if feas["exact_fraction"] < 1.0:
        warnings.append(
            f"the mission's reference needs more than the rotors can give on {100 * (1 - feas['exact_fraction']):.1f} % of samples "
            f"(worst at t = {feas['worst_unallocated_t_s']:.2f} s): slow it down or scale it"
        )
    wake = dep.control.cpu_wake_latency_us
    if wake is not None:
        from hexa_offboard.cpulatency import DEVICE, can_request

        if not can_request():
            warnings.append(f"control.cpu_wake_latency_us: {DEVICE} cannot be written by this user on this machine, so the service would fly without "
                            "the request (run it as root, or grant write access with a udev rule)")  # fmt: skip
    a = dep.control.actuator
    info = {
        "deployment": dep.source,
        "airframe": {
            "name": af.name,
            "source": af.source,
            "rotors": af.n_rotors,
            "mass_kg": af.mass,
            "effectiveness": np.round(rep.effectiveness, 6).tolist(),
            "rank": rep.rank,
            "F_min_N": rep.F_min,
            "T_min_Nm": rep.T_min,
            "zero_torque_force_N": rep.zero_torque_force_radius,
            "weight_N": rep.weight,
            "hover_margin": rep.hover_margin,
            "max_up_force_N": rep.max_up_force,
            "max_yaw_torque_Nm": rep.max_yaw_torque,
        },
        "gains": {
            "kp1": np.diag(K).tolist() if np.count_nonzero(K - np.diag(np.diag(K))) == 0 else K.tolist(),
            "kp2": gains.kp2,
            "kd": np.diag(gains.kd).tolist() if np.count_nonzero(gains.kd - np.diag(np.diag(gains.kd))) == 0 else gains.kd.tolist(),
            "attitude_natural_hz": (np.sqrt(k_rot / J) / (2 * math.pi)).tolist(),
            "position_natural_hz": math.sqrt(gains.kp2 / af.mass) / (2 * math.pi),
            "sampled_loop_radius": gain_report.radius,  # < 1: stable at control.rate_hz with one period of delay
            "saturates_at": gain_report.saturates_at,  # the error at which each term alone asks for all the rotors give
        },
        "link": {
            "connection": ep.text,
            "meaning": ep.describe(),
            "ours": f"{link.system_id}/{link.component_id}",
            "flight_controller": f"{link.fc_system_id if link.fc_system_id is not None else 'first autopilot heard'}/{link.fc_component_id}",
            "output": dep.control.output,
            "output_message": "SET_ATTITUDE_TARGET (attitude + thrust_body)" if dep.control.output == "attitude_thrust" else f"{a.message.upper()} group {a.group}",
            "signing": (link.signing.describe() if link.signing is not None else "signing off"),
            "telemetry": f"{dep.telemetry.source} at {dep.telemetry.rate_hz:g} Hz (max state age {dep.telemetry.max_state_age_s * 1e3:g} ms)",
        },
        "control_rate_hz": dep.control.rate_hz,
        "cpu_wake_latency_us": wake,
        "handshake": {"auto_offboard": dep.handshake.auto_offboard, "auto_arm": dep.handshake.auto_arm, "disarm_when_done": dep.handshake.disarm_when_done},
        "mission": {"trajectory": dep.mission.trajectory.type, "takeoff_height_m": dep.mission.takeoff_height_m, **feas},
        "failsafe": {
            "telemetry_timeout_s": dep.failsafe.telemetry_timeout_s,
            "on_telemetry_loss": dep.failsafe.on_telemetry_loss,
            "on_fc_lost": dep.failsafe.on_fc_lost,
            "heartbeat_timeout_s": link.heartbeat_timeout_s,
            "on_signal": dep.failsafe.on_signal,
        },
        "setpoints": _setpoints_info(dep),
        "logging_dir": dep.logging.dir,
        "warnings": warnings,
    }
    return info, warnings


def _setpoints_info(dep) -> dict | None:
    """Live setpoints (docs/api.md): the endpoint, the timeouts, the wrench-derived bounds."""
    sp = dep.setpoints
    if not sp.enabled:
        return None
    import math

    from hexa_offboard.setpoints import bounds_from_airframe

    b = bounds_from_airframe(dep.airframe, dep.control.gravity, sp.max_speed_m_s, math.radians(sp.max_rate_deg_s), sp.reference_share, sp.torque_share)
    return {"listen": sp.listen, "timeout_s": sp.timeout_s, "land_after_s": sp.land_after_s, "speed_m_s": b.speed_m_s, "accel_m_s2": b.accel_m_s2,
            "rate_rad_s": b.rate_rad_s, "angular_accel_rad_s2": b.angular_accel_rad_s2, "derivation": b.how}  # fmt: skip


def _matrix_text(m) -> str:
    a = np.round(np.array(m), 4)
    return f"diag {a.tolist()}" if a.ndim == 1 else str(a.tolist())


def _print(info: dict) -> None:
    af = info["airframe"]
    print(f"deployment {info['deployment']}: valid")
    print(f"airframe {af['name']} ({af['source']}): {af['rotors']} rotors, {af['mass_kg']:g} kg")
    print("effectiveness matrix M (rows tau_x tau_y tau_z [N m per N], f_x f_y f_z [per N]; body FRD):")
    for name, row in zip(("tau_x", "tau_y", "tau_z", "f_x", "f_y", "f_z"), af["effectiveness"]):
        print(f"  {name:5s} " + " ".join(f"{v:8.4f}" for v in row))
    actuated = "fully actuated" if af["rank"] == 6 else "NOT fully actuated"
    print(f"  rank {af['rank']} ({actuated})")
    print(f"F_min {af['F_min_N']:.2f} N (every force direction, torque free)   T_min {af['T_min_Nm']:.3f} N m (every torque direction, force free)")
    print(
        f"force at zero torque in every direction {af['zero_torque_force_N']:.2f} N; weight {af['weight_N']:.2f} N; "
        f"worst-orientation hover margin {af['hover_margin']:.2f}" + (" (hovers at every orientation)" if af["hover_margin"] > 1 else "")
    )
    print(f"most upward force {af['max_up_force_N']:.2f} N; most yaw torque {af['max_yaw_torque_Nm']:.3f} N m")
    g = info["gains"]
    print(
        f"gains: Kp1 {_matrix_text(g['kp1'])} N m, kp2 {g['kp2']:g} N/m, Kd {_matrix_text(g['kd'])}; "
        f"loop frequencies ~ attitude {', '.join(f'{f:.2f}' for f in g['attitude_natural_hz'])} Hz, position {g['position_natural_hz']:.2f} Hz"
    )
    radius, sat = g["sampled_loop_radius"], g["saturates_at"]
    print(
        f"  sampled at {info['control_rate_hz']:g} Hz with one period of delay: spectral radius {max(v for k, v in radius.items() if k.startswith('rotation')):.4f} (rotation), "
        f"{max(v for k, v in radius.items() if k.startswith('translation')):.4f} (translation), stable below 1; the rotors saturate at "
        f"{sat['position_m']:.2f} m / {sat['velocity_m_s']:.2f} m/s / {math.degrees(sat['attitude_rad']):.0f} deg / {math.degrees(sat['rate_rad_s']):.0f} deg/s of error"
    )
    ln = info["link"]
    print(f"link {ln['connection']} ({ln['meaning']}); us {ln['ours']}, flight controller {ln['flight_controller']}; {ln['signing']}")
    wake = "" if info["cpu_wake_latency_us"] is None else f"; CPU wake-up latency request {info['cpu_wake_latency_us']} us while running"
    print(f"output: {ln['output']}, {ln['output_message']} at {info['control_rate_hz']:g} Hz; telemetry {ln['telemetry']}{wake}")
    h = info["handshake"]
    print(f"handshake: auto_offboard {'on' if h['auto_offboard'] else 'off'}, auto_arm {'on' if h['auto_arm'] else 'off'}, disarm when done {'on' if h['disarm_when_done'] else 'off'}")
    m = info["mission"]
    print(
        f"mission: take off {m['takeoff_height_m']:g} m, {m['trajectory']}, {m['duration_s']:.1f} s to touch-down; at zero error the rotors need "
        f"at most {100 * m['peak_thrust_fraction']:.0f} % of their thrust, {100 * m['exact_fraction']:.1f} % of samples met exactly"
    )
    f = info["failsafe"]
    print(
        f"failsafes: telemetry older than {f['telemetry_timeout_s']:g} s -> {f['on_telemetry_loss']}; no heartbeat for {f['heartbeat_timeout_s']:g} s -> {f['on_fc_lost']}; "
        f"SIGINT/SIGTERM -> {f['on_signal']}"
    )
    sp = info["setpoints"]
    if sp is not None:
        print(
            f"live setpoints on UDP {sp['listen']}: hold after {sp['timeout_s']:g} s without one, land {sp['land_after_s']:g} s later; "
            f"reference bounds {sp['speed_m_s']:g} m/s, {sp['accel_m_s2']:.3g} m/s^2, {math.degrees(sp['rate_rad_s']):g} deg/s, {sp['angular_accel_rad_s2']:.3g} rad/s^2 ({sp['derivation']})"
        )
    print(f"logs: {info['logging_dir']}")
    for w in info["warnings"]:
        print(f"warning: {w}")


def simulator_summary(path: str) -> dict | None:
    """The deployment's `simulator:` section read by the simulator's own reader (sim.config), as
    `hexa-offboard sim` and the demo will read it: None without one; a bad key is a ConfigError."""
    from hexa_offboard.yamlcheck import load_yaml_file

    data = load_yaml_file(path)
    if not isinstance(data, dict) or "simulator" not in data:
        return None
    from sim.config import load_config  # the simulator's reader: one source of truth for its keys

    cfg = load_config(path)
    pacing = f"lockstep {cfg.lockstep_step:g} s/datagram" if cfg.pacing == "lockstep" else f"realtime x{cfg.speed:g}"
    links = [f"{l.name} {l.bind[0]}:{l.bind[1]}" + (f" -> {l.send_to[0]}:{l.send_to[1]}" if l.send_to else "") for l in cfg.links]
    return {"physics_rate_hz": cfg.physics_rate, "pacing": pacing, "links": links, "events": len(cfg.events), "signing": cfg.signing.describe()}


def run(args) -> int:
    from hexa_offboard.config import load_deployment

    dep = load_deployment(args.config)
    sim = simulator_summary(args.config)
    info, _ = gather(dep)
    info["simulator"] = sim
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        _print(info)
        if sim is not None:
            print(f"simulator section: valid; physics {sim['physics_rate_hz']:g} Hz, {sim['pacing']}, links {', '.join(sim['links'])}, {sim['events']} scripted events, {sim['signing']}")
    return 0
