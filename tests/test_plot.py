"""`hexa-offboard plot`: the folders the demo names, and logs with nothing to plot."""

import math
import os

import numpy as np
import pytest

from hexa_offboard import cli
from hexa_offboard.flightlog import PHASE_CODES, columns
from hexa_offboard.service import Mode

N_ROTORS = 6


def write_log(path, rows):
    """A flight log with `rows` (dicts by column name; missing cells nan), as the service writes it."""
    names = [c[0] for c in columns(N_ROTORS)]
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("# hexa-offboard flight log v1\n# thrust_min_N: -10,-10,-10,-10,-10,-10\n# thrust_max_N: 10,10,10,10,10,10\n")
        fh.write("# units: " + ",".join(c[1] for c in columns(N_ROTORS)) + "\n" + ",".join(names) + "\n")
        for r in rows:
            fh.write(",".join(repr(float(r.get(n, math.nan))) for n in names) + "\n")
    return path


def flown(n=200):
    rows = []
    for k in range(n):
        t = 0.004 * k
        row = {"t_s": t, "mode": int(Mode.ACTIVE), "phase": PHASE_CODES["hover"], "sent": 1, "saturated": 0, "q_w": 1.0,
               "pos_err_m": 0.01 * math.sin(t), "att_err_deg": 0.1, "lateness_us": 5.0, "state_age_us": 900.0, "compute_us": 150.0}
        for a in "ned":
            row[f"p_{a}_m"] = row[f"ref_p_{a}_m"] = 0.0
        row.update({"ref_q_w": 1.0, "ref_q_x": 0.0, "ref_q_y": 0.0, "ref_q_z": 0.0, "q_x": 0.0, "q_y": 0.0, "q_z": 0.0})
        row.update({f"{w}_{a}_{u}": 0.1 for w, u in (("tau", "Nm"), ("f", "N")) for a in "xyz"})
        row.update({f"thrust_{i + 1}_N": 2.0 for i in range(N_ROTORS)})
        rows.append(row)
    return rows


def never_flown(n=50):
    return [{"t_s": 0.004 * k, "mode": int(Mode.WAIT_FC if k < 40 else Mode.FC_LOST), "phase": 0, "sent": 0, "saturated": 0} for k in range(n)]


def test_plot_accepts_the_demo_folder_the_summary_names(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    demo = tmp_path / "demo-20260101-120000"  # what the demo writes: its deployment and one run
    (demo / "flight-20260101-120001").mkdir(parents=True)
    (demo / "deployment.yaml").write_text("# the demo's copy\n")
    write_log(str(demo / "flight-20260101-120001" / "flight.csv"), flown())
    assert cli.main(["plot", str(demo)]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out.split()
    assert len(out) == 6 and all(p.startswith(str(demo / "flight-20260101-120001" / "plots")) and os.path.exists(p) for p in out)


def test_plot_of_a_log_that_never_flew_says_so_in_one_line_and_draws_nothing(tmp_path, capsys):
    run = tmp_path / "flight-x"
    write_log(str(run / "flight.csv"), never_flown())
    assert cli.main(["plot", str(run)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nothing to plot" in err and "never flew" in err and "WAIT_FC -> FC_LOST" in err
    assert not (run / "plots").exists()


def test_plot_of_an_empty_log_and_of_a_folder_without_one(tmp_path, capsys):
    write_log(str(tmp_path / "empty" / "flight.csv"), [])
    assert cli.main(["plot", str(tmp_path / "empty")]) == 1
    assert "no ticks" in capsys.readouterr().err
    (tmp_path / "nothing").mkdir()
    assert cli.main(["plot", str(tmp_path / "nothing")]) == 2
    assert "no such flight log" in capsys.readouterr().err


def test_flight_log_fixture_reads_back(tmp_path):
    from hexa_offboard.flightlog import read_flight_log

    log = read_flight_log(write_log(str(tmp_path / "f" / "flight.csv"), flown(3)))
    assert np.allclose(log["thrust_1_N"], 2.0) and list(log["mode"]) == [int(Mode.ACTIVE)] * 3
