"""`hexa-offboard demo --mission contact`: the contact mission against the loopback simulator,
measured against the simulator's truth (docs/interaction.md).

The service and the simulator run in this process, in lockstep over real UDP on 127.0.0.1 (the
simulator in its own thread, as `sim.SimulatorThread`): the truth (the contact wrench the
simulator applied, the external wrench, the pose) is read at every tick of the service, which is
what the estimate is compared with. A two-process demo could not see the truth.

    result = fly_contact("config/contact_sitl.yaml", log_dir)      # -> ContactRun
    result.metrics                                                  # contact_metrics(): numbers
"""

from __future__ import annotations

import asyncio
import json
import math
import os
from dataclasses import dataclass

import numpy as np

from hexa_offboard.interaction import CONTACT

TRUTH_COLUMNS = (
    ["t_s", "sim_time_s"] + [f"R_{i}{j}" for i in range(3) for j in range(3)]
    + [f"contact_{n}" for n in ("tau_x_Nm", "tau_y_Nm", "tau_z_Nm", "f_x_N", "f_y_N", "f_z_N")]
    + [f"ext_{n}" for n in ("tau_x_Nm", "tau_y_Nm", "tau_z_Nm", "f_x_N", "f_y_N", "f_z_N")]
    + ["p_n_m", "p_e_m", "p_d_m", "in_contact"]
)  # fmt: skip


def truth_clock(step: float, sim_handle):
    """A LockstepClock that records the simulator's truth at every tick of the service (after
    the wait: the simulator has handled every datagram up to the tick and waits for the next)."""
    from hexa_offboard.offboard import LockstepClock

    class TruthClock(LockstepClock):
        def __init__(self):
            super().__init__(step)
            self.rows = []
            self.at_tick = []  # callables(now) a scenario may add

        async def wait_until(self, deadline):
            await super().wait_until(deadline)
            s = sim_handle.snapshot()
            self.rows.append([self.now(), s.time, *s.R.ravel().tolist(), *s.contact_wrench.tolist(), *s.external_wrench.tolist(), *s.position.tolist(), float(s.in_contact)])

    return TruthClock()


@dataclass
class ContactRun:
    code: int
    service: object
    log: dict
    truth: dict
    metrics: dict
    run_dir: str


def fly_contact(deployment_path: str, log_dir: str, sim_changes=None, scenario=None) -> ContactRun:
    """Fly the deployment (with a `simulator:` section) in lockstep, sockets on 127.0.0.1 free
    ports; the simulator's section of the same file (with `sim_changes` applied) is the vehicle."""
    import sim
    from hexa_offboard.config import load_deployment
    from hexa_offboard.flightlog import read_flight_log
    from hexa_offboard.offboard import OffboardService
    from sim.client import loopback_config

    dep = load_deployment(deployment_path)
    scfg = sim.load_config(deployment_path)
    step = 1.0 / dep.control.rate_hz
    base = loopback_config(None, lockstep_step=step)
    scfg = scfg.with_changes(links=base.links, pacing="lockstep", lockstep_step=step, lockstep_link="companion", **(sim_changes or {}))
    with sim.SimulatorThread(scfg) as handle:
        port = handle.addresses["companion"][1]
        from hexa_offboard.mavlink.endpoint import parse_connection

        dep = _with_connection(dep, parse_connection(f"udpout:127.0.0.1:{port}"))
        clock = truth_clock(step, handle)
        service = OffboardService(dep, log_dir=log_dir, out=lambda s: None, clock=clock, install_signals=False)

        async def main():
            task = asyncio.create_task(service.run())
            helper = asyncio.create_task(scenario(service, handle)) if scenario is not None else None
            code = await asyncio.wait_for(task, 600)
            if helper is not None:
                helper.cancel()
            return code

        code = asyncio.run(main())
    log = read_flight_log(os.path.join(service.run_dir, "flight.csv"))
    truth = {name: col for name, col in zip(TRUTH_COLUMNS, np.array(clock.rows, dtype=float).T)}
    _write_truth(os.path.join(service.run_dir, "truth.csv"), clock.rows)
    tr = dep.mission.trajectory
    metrics = contact_metrics(log, truth, tr.surface_normal, tr.force_n if tr.type == "contact" else 0.0) if tr.type == "contact" else {}
    return ContactRun(code, service, log, truth, metrics, service.run_dir)


def _with_connection(dep, endpoint):
    from dataclasses import replace

    return replace(dep, link=replace(dep.link, endpoint=endpoint))


def _write_truth(path: str, rows) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("# the simulator's truth at each service tick: R body->NED, contact and external wrench body FRD [tau; f]\n")
        fh.write(",".join(TRUTH_COLUMNS) + "\n")
        for r in rows:
            fh.write(",".join(f"{v:.9g}" for v in r) + "\n")


def read_truth(path: str) -> dict:
    a = np.genfromtxt(path, delimiter=",", names=True, comments="#", skip_header=1)  # line 1: what it is
    return {n: a[n] for n in a.dtype.names}


def aligned_truth(log: dict, truth: dict) -> dict:
    """The truth at each flight-log row (the service's tick times; nearest earlier record)."""
    idx = np.clip(np.searchsorted(truth["t_s"], log["t_s"] + 1e-9) - 1, 0, len(truth["t_s"]) - 1)
    return {k: v[idx] for k, v in truth.items()}


def true_normal_force(truth: dict, normal) -> np.ndarray:
    """(R f_contact) . n: the contact force along the surface normal, N (> 0 pushes out)."""
    n = np.array(normal, dtype=float)
    n = n / np.linalg.norm(n)
    f = np.stack([truth["contact_f_x_N"], truth["contact_f_y_N"], truth["contact_f_z_N"]], axis=1)
    R = np.stack([truth[f"R_{i}{j}"] for i in range(3) for j in range(3)], axis=1).reshape(-1, 3, 3)
    return np.einsum("kij,kj,i->k", R, f, n)


def contact_metrics(log: dict, truth: dict, normal, force_cmd: float) -> dict:
    """Force tracking (the simulator's true contact force), the estimate's error, attitude error
    in contact. The hold is the part of CONTACT after the force ramp (force_ref at the command)."""
    tr = aligned_truth(log, truth)
    f_true = true_normal_force(tr, normal)
    state = log["contact_state"]
    contact = state == CONTACT
    hold = contact & (np.abs(log["force_ref_N"] - force_cmd) < 1e-9)
    t = log["t_s"]
    out = {"force_cmd_n": force_cmd, "contact_ticks": int(contact.sum()), "hold_ticks": int(hold.sum())}
    if contact.any():
        first = t[contact][0]
        out["contact_time_s"] = float(np.sum(np.diff(t)[contact[:-1]])) if contact.sum() > 1 else 0.0
        out["first_contact_t_s"] = float(first)
    touching = truth["in_contact"] > 0
    out["true_peak_force_n"] = float(np.max(true_normal_force(truth, normal)[touching])) if touching.any() else 0.0
    if hold.any():
        e = f_true[hold] - force_cmd
        out["force_rms_error_n"] = float(np.sqrt(np.mean(e**2)))
        out["force_max_error_n"] = float(np.max(np.abs(e)))
        out["force_mean_n"] = float(np.mean(f_true[hold]))
        out["peak_overshoot_n"] = float(max(0.0, out["true_peak_force_n"] - force_cmd))
        est_err = log["force_est_N"][hold] - f_true[hold]
        out["estimate_rms_error_n"] = float(np.sqrt(np.mean(est_err**2)))
        out["estimate_mean_error_n"] = float(np.mean(est_err))
        att = log["att_err_deg"][contact]
        out["attitude_rms_in_contact_deg"] = float(np.sqrt(np.mean(att**2)))
        out["attitude_max_in_contact_deg"] = float(np.max(att))
    return out


# ------------------------------------------------------------------------------ the demo


def run_demo(args, say) -> int:
    """`demo --mission contact`: fly config/contact_sitl.yaml (or --config), print the figures."""
    from hexa_offboard.commands.plot import NothingToPlot, make_plots
    from hexa_offboard.errors import MissingExtraError

    from hexa_offboard.paths import new_run_folder

    folder = new_run_folder(args.log_dir or "logs", "contact")
    say(f"hexa-offboard demo: the contact mission of {args.config} in lockstep over UDP on 127.0.0.1 (simulator in this process, for its truth)")
    run = fly_contact(args.config, folder)
    s = run.service.summary_data
    m = dict(run.metrics)
    m.update({"ok": run.code == 0 and s["final_mode"] == "DONE", "final_mode": s["final_mode"], "reason": s["reason"],
              "interaction": s["interaction"], "log": os.path.join(run.run_dir, "flight.csv")})
    plots = []
    if not args.no_plots:
        try:
            plots = make_plots(m["log"], os.path.join(run.run_dir, "plots"))
        except (MissingExtraError, NothingToPlot) as exc:
            say(f"hexa-offboard demo: no plots: {exc}")
    if args.json:
        print(json.dumps({k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in m.items()}, indent=2))
    else:
        _print(m, plots, say)
    return 0 if m["ok"] else 1


def _print(m, plots, say):
    f = lambda key, d=3: "n/a" if m.get(key) is None or not math.isfinite(m.get(key, math.nan)) else f"{m[key]:.{d}f}"  # noqa: E731
    ia = m["interaction"]
    say("")
    say(f"hexa-offboard demo: {'contact mission flown and landed' if m['ok'] else 'contact mission NOT completed'} ({m['final_mode']}: {m['reason']})")
    say(f"  contacts {ia.get('contacts')}, losses {ia.get('losses')}, contact time {f('contact_time_s', 2)} s (first at t = {f('first_contact_t_s', 2)} s)")
    say(f"  normal force (the simulator's truth) over the hold: commanded {f('force_cmd_n', 2)} N, mean {f('force_mean_n')} N, RMS error {f('force_rms_error_n')} N, max error {f('force_max_error_n')} N")
    say(f"  peak force {f('true_peak_force_n')} N (overshoot {f('peak_overshoot_n')} N); attitude error in contact RMS {f('attitude_rms_in_contact_deg', 3)} deg, max {f('attitude_max_in_contact_deg', 3)} deg")
    say(f"  wrench estimate along the normal over the hold: mean error {f('estimate_mean_error_n', 4)} N, RMS {f('estimate_rms_error_n', 4)} N")
    say(f"  log: {m['log']} (truth.csv beside it)")
    if plots:
        say(f"  plots: {os.path.dirname(plots[0])} ({', '.join(os.path.basename(p) for p in plots)})")
