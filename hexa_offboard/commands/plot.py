"""`hexa-offboard plot`: figures from a flight log."""

from __future__ import annotations

import glob
import os
import sys
import warnings

import numpy as np

from hexa_offboard.errors import HexaError

HELP = "plot a flight log: tracking errors, attitude, wrench, thrusts against limits, loop timing"
DESCRIPTION = """\
Read a flight log written by `hexa-offboard run` (flight.csv, or the run folder holding it) and
write five PNG figures:

  tracking.png   position (m) and attitude (deg) tracking errors, with the flight phases
  pose.png       position against the reference (NED), and attitude quaternion against it
  wrench.png     the commanded torque (N m) and force (N), body FRD
  thrusts.png    every rotor's thrust against its limits, and how often rotors saturate
  timing.png     tick lateness, state age and compute time per tick (us)
  observer.png   the external wrench estimate (body FRD), against the simulator's true external
                 wrench when a truth.csv lies beside the log (`demo --mission contact` writes it)
  contact.png    a contact mission's normal force: reference, estimate, truth (with truth.csv),
                 and the force layer's state (docs/interaction.md)

LOG may also be a folder of runs, such as the demo folder the demo's summary names: the newest
run in it is plotted. A log in which the vehicle never flew under control (no tick in ACTIVE,
LANDING or FAILSAFE) has nothing to plot: exit 1 with the reason.

--out DIR puts them there (default: a `plots` folder beside the log). Needs matplotlib (the
`plot` extra: pip install 'hexa-offboard[plot]').

examples:
  hexa-offboard plot logs/flight-20250101-120000
  hexa-offboard plot logs/flight-20250101-120000/flight.csv --out /tmp/plots
"""


def add_arguments(p) -> None:
    p.add_argument("log", metavar="LOG", help="flight.csv, or the run folder that holds it")
    p.add_argument("--out", metavar="DIR", help="where to write the PNGs (default: LOG's folder/plots)")


def resolve_log(path: str) -> str:
    """flight.csv itself, a run folder holding it, or a folder of runs (the demo folder the demo's
    summary names: its deployment.yaml and one flight-*/ run): then the newest run in it."""
    from hexa_offboard.errors import ConfigError

    if os.path.isdir(path):
        direct = os.path.join(path, "flight.csv")
        runs = sorted(glob.glob(os.path.join(glob.escape(path), "flight-*", "flight.csv")), key=os.path.getmtime)
        if os.path.exists(direct) or not runs:
            path = direct
        else:
            path = runs[-1]
            if len(runs) > 1:
                print(f"hexa-offboard plot: {len(runs)} runs in {path}; plotting the newest, {os.path.dirname(path)}", file=sys.stderr)
    if not os.path.exists(path):
        raise ConfigError("no such flight log (give flight.csv, its run folder, or a demo folder)", source=path)
    return path


class NothingToPlot(HexaError):
    """The log holds no controlled flight: no figure would show anything."""


def _phase_spans(t, phase):
    """(t_start, t_end, code) runs of constant phase."""
    spans = []
    if len(t) == 0:
        return spans
    start = 0
    for k in range(1, len(t) + 1):
        if k == len(t) or phase[k] != phase[start]:
            spans.append((t[start], t[k - 1], int(phase[start])))
            start = k
    return spans


def _shade(ax, spans):
    from hexa_offboard.flightlog import PHASES

    colors = {"takeoff": "#dde7f5", "trajectory": "#e6f4e1", "hover": "#e6f4e1", "waypoint": "#e6f4e1", "stopping": "#fbeedd", "leveling": "#f8e1e1", "descending": "#f1e1f8", "on_ground": "#eeeeee"}
    for t0, t1, code in spans:
        name = PHASES[code] if 0 <= code < len(PHASES) else ""
        if name in colors:
            ax.axvspan(t0, t1, color=colors[name], lw=0, zorder=0)
            ax.text(0.5 * (t0 + t1), 1.0, name, transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=7, color="#555")


def _continuous(q):
    """Flip signs so consecutive quaternions are on the same hemisphere (rows of NaN pass)."""
    q = q.copy()
    prev = None
    for k in range(len(q)):
        if not np.isfinite(q[k, 0]):
            continue
        if prev is not None and float(q[k] @ prev) < 0.0:
            q[k] = -q[k]
        prev = q[k]
    return q


def make_plots(log_path: str, out_dir: str) -> list[str]:
    from hexa_offboard.errors import require_matplotlib
    from hexa_offboard.flightlog import read_flight_log, read_header

    with warnings.catch_warnings():  # an empty log is reported below, in one line
        warnings.filterwarnings("ignore", "loadtxt: input contained no data", UserWarning)
        log = read_flight_log(log_path)
    header = read_header(log_path)
    t = log["t_s"]
    flying = log["sent"] > 0
    tracked = np.isfinite(log["pos_err_m"])
    if not tracked.any():
        raise NothingToPlot(_why_nothing(log))
    plt = require_matplotlib()
    os.makedirs(out_dir, exist_ok=True)
    spans = _phase_spans(t[tracked], log["phase"][tracked]) if tracked.any() else []
    written = []

    def save(fig, name):
        path = os.path.join(out_dir, name)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    # tracking errors
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for ax, key, label in ((axes[0], "pos_err_m", "position error (m)"), (axes[1], "att_err_deg", "attitude error (deg)")):
        _shade(ax, spans)
        ax.plot(t[tracked], log[key][tracked], lw=0.8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("t (s)")
    fig.suptitle("tracking errors")
    save(fig, "tracking.png")

    # pose against the reference
    fig, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for i, a in enumerate("ned"):
        line = axes[0].plot(t, log[f"p_{a}_m"], lw=0.9, label=f"p_{a}")[0]
        axes[0].plot(t[tracked], log[f"ref_p_{a}_m"][tracked], "--", lw=0.9, color=line.get_color(), label=f"ref {a}")
    axes[0].set_ylabel("position NED (m)")
    axes[0].legend(ncol=6, fontsize=8)
    q = np.stack([log[f"q_{a}"] for a in "wxyz"], axis=1)
    qr = np.stack([log[f"ref_q_{a}"] for a in "wxyz"], axis=1)
    q, qr = _continuous(q), _continuous(qr)  # q and -q are one attitude: plot without sign flips
    for i, a in enumerate("wxyz"):
        line = axes[1].plot(t, q[:, i], lw=0.9, label=f"q_{a}")[0]
        axes[1].plot(t[tracked], qr[tracked, i], "--", lw=0.9, color=line.get_color())
    axes[1].set_ylabel("attitude quaternion (FRD -> NED)")
    axes[1].legend(ncol=4, fontsize=8)
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle("pose (solid) and reference (dashed)")
    save(fig, "pose.png")

    # wrench
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for a in "xyz":
        axes[0].plot(t, log[f"tau_{a}_Nm"], lw=0.8, label=f"tau_{a}")
        axes[1].plot(t, log[f"f_{a}_N"], lw=0.8, label=f"f_{a}")
    axes[0].set_ylabel("torque (N m)")
    axes[1].set_ylabel("force (N)")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        ax.legend(ncol=3, fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle("commanded wrench, body FRD")
    save(fig, "wrench.png")

    # thrusts against limits
    n = sum(1 for k in log if k.startswith("thrust_"))
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    for i in range(n):
        axes[0].plot(t, log[f"thrust_{i + 1}_N"], lw=0.8, label=f"rotor {i + 1}")
    for key, style in (("thrust_min_N", ":"), ("thrust_max_N", ":")):
        if key in header:
            for v in sorted({float(x) for x in header[key].split(",")}):
                axes[0].axhline(v, color="k", ls=style, lw=1.0)
    axes[0].set_ylabel("thrust (N)")
    axes[0].legend(ncol=n, fontsize=8)
    axes[1].plot(t, log["saturated"], lw=0.8, color="C3")
    axes[1].set_ylabel("rotors at a limit")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle("rotor thrusts and their limits (dotted)")
    save(fig, "thrusts.png")

    # loop timing
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for ax, key, label in ((axes[0], "lateness_us", "tick lateness (us)"), (axes[1], "state_age_us", "state age (us)"), (axes[2], "compute_us", "compute (us)")):
        y = log[key]
        ok = np.isfinite(y)
        ax.plot(t[ok], y[ok], ".", ms=1.5)
        if ok.any():
            med, p99 = np.percentile(y[ok], [50, 99])
            ax.set_title(f"median {med:.0f} us, p99 {p99:.0f} us", fontsize=8, loc="right")
            ax.set_yscale("symlog", linthresh=10.0)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[2].set_xlabel("t (s)")
    rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 else float("nan")
    fig.suptitle(f"control loop timing ({rate:.0f} ticks/s, {int(flying.sum())} commands)")
    save(fig, "timing.png")
    if "ext_f_x_N" in log:
        _interaction_plots(plt, log, header, log_path, tracked, save)
    return written


def _interaction_plots(plt, log, header, log_path, tracked, save):
    """observer.png and (a contact mission) contact.png; the truth from truth.csv if present."""
    from hexa_offboard.interaction import STATE_NAMES

    t = log["t_s"]
    truth = None
    tpath = os.path.join(os.path.dirname(os.path.abspath(log_path)), "truth.csv")
    if os.path.exists(tpath):
        from hexa_offboard.commands.contact import aligned_truth, read_truth

        truth = aligned_truth(log, read_truth(tpath))
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    names = (("tau", "Nm", "torque (N m)"), ("f", "N", "force (N)"))
    for ax, (q, unit, label) in zip(axes, names):
        for a in "xyz":
            line = ax.plot(t[tracked], log[f"ext_{q}_{a}_{unit}"][tracked], lw=0.9, label=f"estimate {q}_{a}")[0]
            if truth is not None:
                ax.plot(t[tracked], truth[f"ext_{q}_{a}_{unit}"][tracked], "--", lw=0.9, color=line.get_color(), label=f"true {q}_{a}")
        ax.set_ylabel(label)
        ax.legend(ncol=6, fontsize=7)
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("t (s)")
    fig.suptitle("external wrench, body FRD: the observer's estimate" + (" (solid) and the simulator's truth (dashed)" if truth is not None else ""))
    save(fig, "observer.png")
    state = log["contact_state"]
    if not np.isfinite(state).any() or "contact_normal" not in header:
        return
    normal = [float(x) for x in header["contact_normal"].split(",")]
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax = axes[0]
    ax.plot(t, log["force_ref_N"], lw=1.2, color="k", label="reference")
    ax.plot(t, log["force_est_N"], lw=0.9, label="estimate (observer)")
    if truth is not None:
        from hexa_offboard.commands.contact import true_normal_force

        ax.plot(t, true_normal_force(truth, normal), "--", lw=0.9, label="true (simulator)")
    ax.set_ylabel("normal force (N)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    axes[1].plot(t, state, lw=0.9, drawstyle="steps-post")
    axes[1].set_yticks(range(len(STATE_NAMES)), STATE_NAMES, fontsize=7)
    axes[1].set_xlabel("t (s)")
    axes[1].grid(alpha=0.3)
    fig.suptitle("contact: normal force along the surface normal, and the force layer's state")
    save(fig, "contact.png")


def _why_nothing(log) -> str:
    from hexa_offboard.service import Mode

    n = len(log["t_s"])
    if n == 0:
        return "nothing to plot: the log has no ticks"
    seen = []
    for m in log["mode"]:
        name = Mode(int(m)).name if int(m) in Mode._value2member_map_ else str(int(m))
        if name not in seen:
            seen.append(name)
    return f"nothing to plot: the vehicle never flew under control ({n} ticks, modes {' -> '.join(seen)}; tracking starts in ACTIVE)"


def run(args) -> int:
    from hexa_offboard.errors import ConfigError

    path = resolve_log(args.log)
    out = args.out or os.path.join(os.path.dirname(os.path.abspath(path)), "plots")
    try:
        files = make_plots(path, out)
    except ValueError as exc:
        raise ConfigError(str(exc), source=path) from None
    for f in files:
        print(f)
    return 0
