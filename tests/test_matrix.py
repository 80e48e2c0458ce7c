"""shiftbench matrix: the runs it makes, the table and figure pages it writes, the torque intervention's table."""
import csv

import pytest

from shiftbench.errors import ParameterError
from shiftbench.gearbox import load_gearbox
from shiftbench.tools.cli import main
from shiftbench.tools.logs.figures import SIGNAL_LABELS
from shiftbench.tools.running.shift_matrix import MatrixRun, matrix_runs, measure, page_title, shift_page

SIX = load_gearbox("six-speed")


def test_the_matrix_runs_every_strategy_where_it_applies():
    runs = matrix_runs(SIX)
    # 5 upshifts: 2 power-on pedals x 3 fills x 3 strategies + coast x 3 fills; 5 downshifts: 3 pedals x 3 fills
    assert len(runs) == 5 * (2 * 3 * 3 + 3) + 5 * 3 * 3 == 150
    assert {r.strategy for r in runs if r.up and r.pedal > 0} == {"hybrid", "scheme1", "scheme2"}
    assert {r.strategy for r in runs if not r.up or r.pedal == 0} == {""}
    # the torque intervention runs each power-on upshift a second time
    assert len(matrix_runs(SIX, torque_cut=0.3)) == 150 + 5 * 2 * 3 * 3
    with pytest.raises(ParameterError, match="shift 2-4 is not a single-step shift"):
        matrix_runs(SIX, shifts=["2-4"])


def test_a_small_matrix_writes_its_table_pages_and_intervention(tmp_path, capsys):
    out = tmp_path / "m"
    code = main(["matrix", "--out", str(out), "--shifts", "3-4,4-3", "--pedals", "0,0.3", "--fill-errors", "0",
                 "--torque-cut", "0.3"])
    printed = capsys.readouterr().out
    assert "6 of 9 runs within every bound" in printed and code == 1
    with open(out / "matrix.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["shift"], r["type"], r["strategy"], r["torque_cut"]) for r in rows[:3]] == [
        ("3-4", "coast-up", "", "0.0"), ("3-4", "power-on-up", "hybrid", "0.0"), ("3-4", "power-on-up", "hybrid", "0.3")]
    base, cut = rows[1], rows[2]
    # measured: the cut takes 12 % off the on-coming's energy (1534 -> 1351 J) at the same shift time, but the
    # output's torque falls with the engine's in the speed phase: dip 0.94 -> 0.26, out of the bound
    assert float(cut["energy_on_j"]) < 0.9 * float(base["energy_on_j"])
    assert base["verdict"] == "ok" and cut["verdict"].startswith("dip 0.2")
    assert {r["verdict"] for r in rows if r["type"] != "power-on-up"} == {"ok"}
    text = (out / "matrix.md").read_text()
    assert "## Torque intervention on the power-on upshifts (cut 0.3)" in text
    for kind in ("power-on-up", "power-on-down", "coast-up", "coast-down"):
        assert f"![{kind}]({kind}.png)" in text and (out / f"{kind}.png").stat().st_size > 10_000
        assert (out / "logs" / f"{kind}.blf").exists()


def test_a_matrix_row_runs_in_real_time_as_a_bench_of_processes(tmp_path, capsys):
    """--mode realtime: the run is a real-time bench of processes over a hub on 127.0.0.1; its row is measured
    from the bench's log and says the cycles plant and TCU missed.  What holds at any load: the row is there with
    its type and gears; it completes within the bounds unless a stall of the machine made a node miss a cycle."""
    out = tmp_path / "rt"
    code = main(["matrix", "--mode", "realtime", "--out", str(out), "--shifts", "5-6", "--pedals", "0",
                 "--fill-errors", "0", "--no-figures"])
    assert code in (0, 1)
    with open(out / "matrix.csv") as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["shift"] == "5-6" and row["missed_cycles"].isdigit()
    assert (row["complete"] == "True" and row["type"] == "coast-up" and row["verdict"] == "ok") \
        or int(row["missed_cycles"]) > 0, row
    assert "runs in real time, each a bench of processes" in (out / "matrix.md").read_text()


def test_the_torque_intervention_table_is_a_lockstep_one(tmp_path, capsys):
    assert main(["matrix", "--mode", "realtime", "--torque-cut", "0.3", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--torque-cut runs in lockstep only" in err[0]


def page_legend(fig):
    return [t.get_text() for legend in fig.legends for t in legend.get_texts()]


@pytest.mark.parametrize("shift, pedal, slot_1, slot_2", [
    # 3 = A+B, 2 = A+C: the pair (2, 3) has C in slot 1, B in slot 2; a downshift's slot 1 comes on
    ("3-2", 0.8, "C, on-coming", "B, off-going"),
    ("2-3", 0.0, "C, off-going", "B, on-coming"),
    # 6 = C+E, 5 = B+E: the pair (5, 6), B in slot 1
    ("6-5", 0.0, "B, on-coming", "C, off-going"),
])
def test_a_shift_type_page_names_each_element_and_its_role(tmp_path, shift, pedal, slot_1, slot_2):
    """The page's pressures and clutch torques are labelled with the element in each slot and its role in the
    shift, not the thesis's 1-2 upshift's (P_c1 off-going), which is wrong for a downshift."""
    run = MatrixRun(shift, pedal, 0.0, "")
    log = tmp_path / "page.blf"
    row = measure("six-speed", run, log=log)
    labels = page_legend(shift_page(log, page_title(row["type"], run)))
    for want in (f"pressure P_c1 ({slot_1})", f"pressure P_c2 ({slot_2})",
                 f"clutch torque T_c1 ({slot_1})", f"clutch torque T_c2 ({slot_2})"):
        assert want in labels, labels
    assert not {SIGNAL_LABELS[s] for s in ("P_c1", "P_c2", "T_c1", "T_c2")} & set(labels)


def test_a_bad_matrix_option_is_one_line(capsys, tmp_path):
    assert main(["matrix", "--out", str(tmp_path), "--pedals", "0,x"]) == 2
    assert "give numbers separated by commas" in capsys.readouterr().err
