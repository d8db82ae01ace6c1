"""`hexa-offboard campaign`: thousands of seeded SITL flights under sampled uncertainty."""

from __future__ import annotations

import json
import os
import signal
import statistics
import sys
import threading
import time

HELP = "robustness campaign: many seeded lockstep SITL flights under sampled uncertainty, with statistics"
DESCRIPTION = """\
Fly a deployment many times against the loopback simulator, each run with its own sample of what
is not known exactly (airframe mass, inertia, centre of mass, thrust constants, motor lag; link
latency, jitter and loss; sensor noise; wind, a gust, a rotor failing; mission parameters; gain
sets), all drawn from the distributions of a campaign YAML (config/campaigns/, every key in
docs/campaign.md). Every run is the real service and the real simulator exchanging MAVLink in
lockstep, so a run is a pure function of its seed: the same sample gives bit-identical metrics on
any worker, on a process pool or on a Dask cluster.

Writes into --out: results.csv (and results.parquet with pyarrow): one row per run with its id,
seed, sampled parameters, metrics, pass/fail and failure reason; samples.jsonl (each run's exact
deployment and simulator configuration); campaign.json; summary.json (pass rate with a Wilson 95 %
interval, failures per criterion, sensitivity of failing to each parameter, worst cases); and,
with matplotlib, metrics.png and scatter.png. A progress line goes to stderr. Ctrl-C stops
submitting, lets the flights in progress finish and writes everything that finished (a second
Ctrl-C abandons the flights in progress).

--replay ID --out DIR reruns run ID of the campaign in DIR as a SITL flight over UDP with full
logs (flight.csv, flight.tlog, events.log) and the `hexa-offboard plot` figures in
DIR/replay-ID/, and checks that its metrics equal the campaign's row (exit 1 if not).
--compare A B compares two campaigns' tables exactly (every column but wall_s, cpu_s, runner and lockstep_gave_up).

--workers K runs a local process pool (default: one per core); --cluster tcp://HOST:8786 uses a
Dask scheduler, --cluster local a Dask LocalCluster with one worker per core (the `cluster` extra:
pip install 'hexa-offboard[cluster]'). --runner core (default: service and simulator core in
one process, no sockets) or udp (the simulator's UDP shell in a thread on 127.0.0.1).

Exit codes: 0 the campaign ran (whatever its pass rate) or the replay/compare matched, 1 a replay or
comparison differed, 2 bad configuration, 130 interrupted.

examples:
  hexa-offboard campaign --config config/campaigns/tilted_hex_1000.yaml --samples 1000 --out out/c1000
  hexa-offboard campaign --config config/campaigns/bad_gains.yaml --samples 200 --cluster local --out out/bad
  hexa-offboard campaign --replay 17 --out out/bad
  hexa-offboard campaign --compare out/pool out/dask
"""


def add_arguments(p) -> None:
    p.add_argument("--config", metavar="FILE", help="campaign YAML (config/campaigns/*.yaml)")
    p.add_argument("--samples", type=int, metavar="N", help="number of runs (samples 0 .. N-1)")
    p.add_argument("--seed", type=int, metavar="S", help="campaign seed (default: the file's `seed`)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="K", help="local worker processes (default: one per core)")
    g.add_argument("--cluster", metavar="ADDR", help="a Dask scheduler (tcp://host:8786) or `local` for a LocalCluster")
    p.add_argument("--out", metavar="DIR", help="output folder (default: logs/campaign-NAME-TIME); with --replay: the campaign's folder")
    p.add_argument("--runner", choices=("core", "udp"), help="core: in-process, no sockets; udp: simulator thread over UDP (default: the file's, else core; --replay: udp)")
    p.add_argument("--replay", type=int, metavar="ID", help="rerun run ID of the campaign in --out with logs and plots, and check its metrics")
    p.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare the results tables of two campaign folders exactly")
    p.add_argument("--worst", type=int, default=5, metavar="K", help="worst cases to list (default: %(default)s)")
    p.add_argument("--no-plots", action="store_true", help="do not draw the figures")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def run(args) -> int:
    from hexa_offboard.errors import ConfigError

    if args.compare:
        return _compare(args)
    if args.replay is not None:
        return _replay(args)
    if not args.config:
        raise ConfigError("give --config FILE (a campaign YAML), or --replay ID / --compare A B", source="command line", key="--config")
    if args.samples is None or args.samples < 1:
        raise ConfigError("give --samples N (N >= 1)", source="command line", key="--samples")
    if args.workers is not None and args.workers < 1:
        raise ConfigError("must be >= 1", source="command line", key="--workers")
    return _campaign(args)


def _campaign(args) -> int:
    from hexa_offboard import __version__
    from hexa_offboard.campaign import execute, report, stats
    from hexa_offboard.campaign.spec import METRICS, build_sample, load_campaign

    spec = load_campaign(args.config)
    if args.seed is not None:
        spec = spec.with_seed(args.seed)
    runner = args.runner or spec.runner
    workers = args.workers or execute.default_workers()
    out = args.out or os.path.join("logs", time.strftime(f"campaign-{spec.name}-%Y%m%d-%H%M%S"))
    os.makedirs(out, exist_ok=True)
    meta = {
        "name": spec.name,
        "config": os.path.abspath(args.config),
        "samples": args.samples,
        "seed": spec.seed,
        "runner": runner,
        "workers": workers,
        "cluster": args.cluster,
        "version": __version__,
        "python": sys.version.split()[0],
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        "load_average_at_start": list(os.getloadavg()),
        "spec": spec.as_record(),
    }
    report.write_json(os.path.join(out, "campaign.json"), meta)
    columns = spec.columns()
    rows: list = []
    progress = execute.Progress(args.samples, quiet=args.quiet)
    samples_fh = open(os.path.join(out, "samples.jsonl"), "w", encoding="utf-8")

    def samples():
        for i in range(args.samples):
            s = build_sample(spec, i)
            samples_fh.write(json.dumps(s) + "\n")
            yield s

    def on_result(sample, metrics):
        row = report.make_row(sample, metrics, spec.criteria)
        rows.append(row)
        progress.update(row["passed"])

    where = f"Dask cluster {args.cluster}" if args.cluster else f"{workers} local worker{'s' if workers != 1 else ''}"
    progress.note(f"{args.samples} runs of {spec.name} (seed {spec.seed}, runner {runner}) on {where}; writing to {out}")
    # Ctrl-C stops the campaign even when it was started with SIGINT ignored (a shell's
    # background job, a CI runner): Python keeps an inherited SIG_IGN, and the service's own
    # commands (run, demo) install their handlers the same way.
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
    t0 = time.perf_counter()
    try:
        if args.cluster:
            interrupted = execute.run_dask(samples(), runner, args.cluster, workers, on_result, progress)
        else:
            interrupted = execute.run_local(samples(), runner, workers, on_result, progress)
    finally:
        samples_fh.close()
        progress.close()
    wall = time.perf_counter() - t0
    rows.sort(key=lambda r: r["id"])
    walls = [r["wall_s"] for r in rows if isinstance(r.get("wall_s"), float)]
    cpus = [r["cpu_s"] for r in rows if isinstance(r.get("cpu_s"), float)]
    meta.update(
        finished=time.strftime("%Y-%m-%d %H:%M:%S"),
        load_average_at_end=list(os.getloadavg()),
        interrupted=interrupted,
        runs=len(rows),
        wall_s=wall,
        runs_per_min=len(rows) / wall * 60.0 if wall > 0 else 0.0,
        run_wall_s_median=statistics.median(walls) if walls else None,
        run_wall_s_mean=statistics.fmean(walls) if walls else None,
        run_cpu_s_median=statistics.median(cpus) if cpus else None,
    )
    table_cols = report.table_columns(columns, rows)
    report.write_csv(os.path.join(out, "results.csv"), rows, table_cols)
    parquet = report.write_parquet(os.path.join(out, "results.parquet"), rows, table_cols)
    summary = stats.summarise(rows, columns, list(METRICS), worst=args.worst, categorical=spec.categorical())
    summary["campaign"] = meta
    summary["criteria"] = [c.describe() for c in spec.criteria]
    report.write_json(os.path.join(out, "summary.json"), summary)
    report.write_json(os.path.join(out, "campaign.json"), meta)
    for line in report.summary_text(summary, meta, out):
        print(line)
    figures = []
    if not args.no_plots and rows:
        from hexa_offboard.errors import MissingExtraError

        try:
            figures = report.make_figures(rows, summary, spec.criteria, out)
        except MissingExtraError as exc:
            print(f"no figures: {exc}")
    written = ["results.csv"] + (["results.parquet"] if parquet else []) + ["samples.jsonl", "summary.json", "campaign.json"] + [os.path.basename(f) for f in figures]
    print(f"written to {out}: {', '.join(written)}")
    return 130 if interrupted else 0


def _find_sample(out: str, run_id: int, args):
    """The sample as the campaign recorded it in samples.jsonl, or rebuilt from --config/--seed."""
    from hexa_offboard.campaign.spec import build_sample, load_campaign
    from hexa_offboard.errors import ConfigError

    path = os.path.join(out, "samples.jsonl")
    if os.path.exists(path):
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                if line.startswith(f'{{"id": {run_id},'):
                    sample = json.loads(line)
                    if args.config:  # the file must still give the same sample
                        spec = load_campaign(args.config)
                        if args.seed is not None:
                            spec = spec.with_seed(args.seed)
                        if json.loads(json.dumps(build_sample(spec, run_id))) != sample:
                            print(f"note: {args.config} (seed {spec.seed}) no longer gives the recorded sample {run_id}; replaying the recorded one")
                    return sample
    if not args.config:
        raise ConfigError(f"no run {run_id} recorded in {path}; give --config (and --seed) to rebuild it", source="command line", key="--replay")
    spec = load_campaign(args.config)
    if args.seed is not None:
        spec = spec.with_seed(args.seed)
    return json.loads(json.dumps(build_sample(spec, run_id)))


def _replay(args) -> int:
    from hexa_offboard.campaign import report
    from hexa_offboard.campaign.flight import fly_sample
    from hexa_offboard.errors import ConfigError, MissingExtraError

    if not args.out:
        raise ConfigError("--replay needs --out DIR: the campaign's folder", source="command line", key="--out")
    out = args.out
    sample = _find_sample(out, args.replay, args)
    runner = args.runner or "udp"
    folder = os.path.join(out, f"replay-{args.replay}")
    print(f"replaying run {args.replay} (seed {sample['seed']}) over runner {runner} into {folder}")
    metrics = fly_sample(sample, runner, folder=folder, tlog=True)
    run_dir = metrics.get("run_dir")
    plots = []
    if run_dir and not args.no_plots:
        try:
            from hexa_offboard.commands.plot import make_plots

            plots = make_plots(os.path.join(run_dir, "flight.csv"), os.path.join(folder, "plots"))
        except MissingExtraError as exc:
            print(f"no plots: {exc}")
    row = None
    results = os.path.join(out, "results.csv")
    if os.path.exists(results):
        _, rows = report.read_csv(results)
        row = next((r for r in rows if r["id"] == str(args.replay)), None)
    report.write_json(os.path.join(folder, "replay.json"), {"id": args.replay, "seed": sample["seed"], "runner": runner, "metrics": metrics})
    print(f"  service: {metrics.get('final_mode')} (exit {metrics.get('exit_code')}): {metrics.get('reason')}")
    print(f"  logs: {run_dir}")
    if plots:
        print(f"  plots: {os.path.dirname(plots[0])} ({', '.join(os.path.basename(p) for p in plots)})")
    if row is None:
        print("  no campaign row to compare with (results.csv has no such id)")
        return 0
    cmp = report.compare_metrics(row, metrics)
    same = all(c[3] for c in cmp)
    print(f"  metrics against the campaign row (runner {row.get('runner', '?')}): {'all identical' if same else 'DIFFERENT'}")
    for name, a, b, ok in cmp:
        print(f"    {name:<24} {a:<28} {b:<28} {'=' if ok else 'DIFFERS'}")
    return 0 if same else 1


def _compare(args) -> int:
    from hexa_offboard.campaign import report
    from hexa_offboard.errors import ConfigError

    paths = []
    for d in args.compare:
        p = d if d.endswith(".csv") else os.path.join(d, "results.csv")
        if not os.path.exists(p):
            raise ConfigError("no results.csv there", source=d)
        paths.append(p)
    res = report.compare_tables(*paths)
    print(f"compared {res['compared_rows']} rows x {res['compared_columns']} columns (ignored: {', '.join(res['ignored_columns']) or 'none'})")
    if res["ids_in_one_only"]:
        ids = res["ids_in_one_only"]
        print(f"  {len(ids)} ids in only one table (first: {ids[:10]}); sample i does not depend on N, so the common ids are comparable")
    if res["columns_in_one_only"]:
        print(f"  columns in only one table: {res['columns_in_one_only']}")
    if res["lockstep_gave_up"]:
        print(f"  {res['lockstep_gave_up']} udp-runner ticks went on without the simulator's answer: those runs are not exact")
    for d in res["differences"][:20]:
        print(f"  id {d['id']} {d['column']}: {d['a']} != {d['b']}")
    if res["identical"]:
        print("identical")
    elif res["common_identical"]:
        print(f"identical on the {res['compared_rows']} runs in both tables")
    else:
        print(f"DIFFERENT ({len(res['differences'])} cells)")
    return 0 if res["common_identical"] else 1
