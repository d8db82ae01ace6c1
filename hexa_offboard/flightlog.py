"""The flight log: one CSV row per control tick, readable by pandas and numpy.

    # hexa-offboard flight log v1 ...            (comment lines: what, when, mode codes)
    # units: s,-,m,...                            (one unit per column, in column order)
    t_s,mode,p_n_m,...                            (the header)
    0.004000,0,...

    pandas.read_csv(path, comment="#")
    numpy.genfromtxt(path, delimiter=",", names=True, comments="#")   or read_flight_log(path)

Columns with no value on a tick (no state yet, nothing commanded) are `nan`.
"""

from __future__ import annotations

import math

import numpy as np

from hexa_offboard.logfile import RecordFile
from hexa_offboard.service import Mode

FORMAT_VERSION = 1


def columns(n_rotors: int, output_columns=None) -> list[tuple[str, str]]:
    """(name, unit) of every column, in order. `output_columns`: the output stage's setpoint
    columns (hexa_offboard.outputs; the per-motor commands cmd_1..cmd_n by default)."""
    if output_columns is None:
        output_columns = [(f"cmd_{i + 1}", "-") for i in range(n_rotors)]
    cols = [("t_s", "s"), ("mode", "-"), ("phase", "-"), ("fc_time_s", "s")]
    cols += [(f"p_{a}_m", "m") for a in "ned"]
    cols += [(f"q_{a}", "-") for a in "wxyz"]
    cols += [(f"omega_{a}_rad_s", "rad/s") for a in "xyz"]
    cols += [(f"v_{a}_m_s", "m/s") for a in "xyz"]
    cols += [(f"ref_p_{a}_m", "m") for a in "ned"]
    cols += [(f"ref_q_{a}", "-") for a in "wxyz"]
    cols += [("pos_err_m", "m"), ("att_err_deg", "deg"), ("phi_rot", "J"), ("phi_trans", "J")]
    cols += [(f"tau_{a}_Nm", "N m") for a in "xyz"] + [(f"f_{a}_N", "N") for a in "xyz"]
    cols += [("unallocated_norm", "N|N m"), ("saturated", "-")]
    cols += [(f"thrust_{i + 1}_N", "N") for i in range(n_rotors)]
    cols += list(output_columns)
    cols += [("sent", "-"), ("lateness_us", "us"), ("state_age_us", "us"), ("compute_us", "us")]
    # the external wrench observer (hexa_offboard.interaction), body FRD, and the force layer
    cols += [(f"ext_tau_{a}_Nm", "N m") for a in "xyz"] + [(f"ext_f_{a}_N", "N") for a in "xyz"]
    cols += [("force_ref_N", "N"), ("force_est_N", "N"), ("contact_state", "-")]
    return cols


class TickRow:
    """One flight-log row, filled by column name: every slice below is looked up in the column
    list once, so the tick writes floats into a list and never counts columns."""

    def __init__(self, cols, n_rotors: int):
        at = {name: i for i, (name, _) in enumerate(cols)}.__getitem__
        self.values = [math.nan] * len(cols)
        self._blank = [math.nan] * len(cols)
        self.i_t, self.i_mode, self.i_phase, self.i_fc_time = at("t_s"), at("mode"), at("phase"), at("fc_time_s")
        self.s_p = slice(at("p_n_m"), at("p_d_m") + 1)
        self.s_q = slice(at("q_w"), at("q_z") + 1)
        self.s_omega = slice(at("omega_x_rad_s"), at("omega_z_rad_s") + 1)
        self.s_v = slice(at("v_x_m_s"), at("v_z_m_s") + 1)
        self.s_ref_p = slice(at("ref_p_n_m"), at("ref_p_d_m") + 1)
        self.s_ref_q = slice(at("ref_q_w"), at("ref_q_z") + 1)
        self.s_errors = slice(at("pos_err_m"), at("phi_trans") + 1)
        self.s_wrench = slice(at("tau_x_Nm"), at("f_z_N") + 1)
        self.i_unalloc, self.i_sat = at("unallocated_norm"), at("saturated")
        self.s_thrust = slice(at("thrust_1_N"), at(f"thrust_{n_rotors}_N") + 1)
        self.s_setpoint = slice(self.s_thrust.stop, at("sent"))  # the output stage's columns
        self.i_sent, self.i_late, self.i_age, self.i_compute = at("sent"), at("lateness_us"), at("state_age_us"), at("compute_us")
        self.s_ext = slice(at("ext_tau_x_Nm"), at("ext_f_z_N") + 1)
        self.i_force_ref, self.i_force_est, self.i_contact = at("force_ref_N"), at("force_est_N"), at("contact_state")

    def clear(self) -> None:
        self.values[:] = self._blank

    def state(self, s, age_s: float, q) -> None:
        v = self.values
        x = s.flat  # R 9, p 3, omega 3, v 3 (hexa_offboard.mavlink.codec.VehicleState)
        v[self.i_fc_time] = s.fc_time
        v[self.s_p] = x[9:12]
        v[self.s_q] = q
        v[self.s_omega] = x[12:15]
        v[self.s_v] = x[15:18]
        v[self.i_age] = age_s * 1e6

    def step(self, r, ref_q, res) -> None:
        """A control step's result (hexa_offboard.step.StepResult) for reference r."""
        v = self.values
        v[self.s_ref_p] = r[9:12]
        v[self.s_ref_q] = ref_q
        v[self.s_errors] = (res.pos_err_m, res.att_err_deg, res.phi_rot, res.phi_trans)
        v[self.s_wrench] = res.wrench
        v[self.i_unalloc] = res.unallocated_norm
        v[self.i_sat] = res.saturated_rotors
        v[self.s_thrust] = res.allocation.thrust_list
        v[self.s_setpoint] = res.setpoint


    def interaction(self, ext, contact) -> None:
        """The observer's estimate (body [tau; f]) and, on a contact mission, the force layer."""
        v = self.values
        v[self.s_ext] = list(ext)
        if contact is not None:
            v[self.i_force_ref], v[self.i_force_est], v[self.i_contact] = contact.force_ref, contact.f_normal, contact.state


def mode_legend() -> str:
    return ", ".join(f"{m.value}={m.name}" for m in Mode)


# the mission phase of a tick (mission.Mission.phase), 0 before the mission starts
# new phases go at the end: the codes of the old ones are in logs already written
PHASES = ("none", "takeoff", "hover", "trajectory", "waypoint", "hold", "stopping", "leveling", "descending", "on_ground", "ground", "live", "approach", "contact", "retract")
PHASE_CODES = {name: i for i, name in enumerate(PHASES)}
# from the end of the take-off to the start of the descent (which ends in ground contact)
TRACKING_PHASES = tuple(PHASE_CODES[p] for p in ("hover", "trajectory", "waypoint", "hold", "stopping", "leveling", "live", "approach", "retract"))


def phase_code(name: str) -> int:
    return PHASE_CODES.get(name.split(" ")[0], 0)


def phase_legend() -> str:
    return ", ".join(f"{i}={name}" for i, name in enumerate(PHASES))


def flight_metrics(log: dict) -> dict:
    """Tracking errors after the take-off (TRACKING_PHASES: from the end of the take-off to the
    start of the descent), and the fraction of commanded ticks with a rotor at a thrust limit,
    from a read_flight_log dict."""
    phase = log["phase"]
    track = np.isin(phase, TRACKING_PHASES) & (log["sent"] > 0) & np.isfinite(log["pos_err_m"])
    pos, att = log["pos_err_m"][track], log["att_err_deg"][track]
    flying = (log["sent"] > 0) & np.isfinite(log["pos_err_m"])
    sat = log["saturated"][flying]
    out = {
        "tracked_ticks": int(track.sum()),
        "position_rms_m": float(np.sqrt(np.mean(pos**2))) if pos.size else math.nan,
        "attitude_rms_deg": float(np.sqrt(np.mean(att**2))) if att.size else math.nan,
        "max_position_error_m": float(pos.max()) if pos.size else math.nan,
        "max_attitude_error_deg": float(att.max()) if att.size else math.nan,
        "saturated_fraction": float(np.mean(sat > 0)) if sat.size else 0.0,
    }
    return out


class FlightLog:
    """The CSV flight log, one row per tick; whole rows only on disk (hexa_offboard.logfile)."""

    def __init__(self, path: str, n_rotors: int, header: list[str] = (), cols=None):
        self.path = path
        self.n_rotors = n_rotors
        cols = columns(n_rotors) if cols is None else cols
        self.names = [c[0] for c in cols]
        lines = [f"# hexa-offboard flight log v{FORMAT_VERSION}"]
        lines += [f"# {line}" for line in header]
        lines.append(f"# mode codes: {mode_legend()}")
        lines.append(f"# phase codes: {phase_legend()}")
        lines.append("# units: " + ",".join(c[1] for c in cols))
        lines.append(",".join(self.names))
        self.file = RecordFile(path, ("\n".join(lines) + "\n").encode("utf-8"))
        fmts = ["%.6f", "%d", "%d", "%.6f"] + ["%.7g"] * (len(cols) - 4)
        self._fmt = ",".join(fmts) + "\n"

    @property
    def rows(self) -> int:
        return self.file.records

    def write(self, values) -> None:
        """`values` in column order (see `columns`)."""
        self.file.append((self._fmt % tuple(values)).encode("ascii"))

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def read_flight_log(path: str) -> dict:
    """Column name -> numpy array (float) for a flight log; ValueError if it is not one."""
    header, skip = None, 0
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            skip += 1
            if not line.startswith("#"):
                header = line.strip().split(",")
                break
    if not header or header[0] != "t_s":
        raise ValueError("not a hexa-offboard flight log (no 't_s,...' header line)")
    data = np.loadtxt(path, delimiter=",", skiprows=skip, ndmin=2, dtype=float)
    if data.size == 0:
        data = np.empty((0, len(header)))
    if data.shape[1] != len(header):
        raise ValueError(f"rows have {data.shape[1]} values, the header names {len(header)}")
    return {name: data[:, i] for i, name in enumerate(header)}


def read_header(path: str) -> dict:
    """The `# key: value` comment lines of a flight log as a dict of strings."""
    out = {}
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if not line.startswith("#"):
                break
            key, sep, value = line[1:].strip().partition(": ")
            if sep:
                out[key] = value
    return out
