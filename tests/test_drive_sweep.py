"""Drive sweeps: a cycle axis and calibration axes (shift lines, the TCU's fill times, its torque intervention)
checked before any drive, one row per drive from its report, calibrations compared with their Pareto set of
fuel against the worst dip."""
import json
import math

import pytest

from conftest import assert_every_axis_has_its_unit, assert_one_legend_clear_of_the_axes
from shiftbench.tcu.schedule import load_schedule
from shiftbench.tools.cli import main
from shiftbench.tools.running.sweep import design, load_spec, pareto, read_results
from shiftbench.tools.running.sweep_report import plt, report_figures

# two cycles' first minute (a launch and four to six shifts each) under shift lines 10 % earlier and 20 % later
SPEC = """
[drive]
start = 0
end = 60
[sweep]
name = "lines"
sampling = "grid"
[sweep.axes]
"drive.cycle" = ["udds", "wltc3b"]
"drive.line_scale" = [0.9, 1.2]
"""


def write(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, says", [
    ('[sweep.axes]\n"drive.line_scale" = [3]', "DriveParams.line_scale = 3"),
    ('[sweep.axes]\n"drive.down_scale" = [1.45]', "no hysteresis"),
    ('[sweep.axes]\n"drive.fill_time_offset" = [-0.3]', "fill time of element A negative"),
    ('[sweep.axes]\n"drive.cycle" = ["wltc9"]', "wltc9"),
    ('[sweep.axes]\n"drive.end" = [2000]', "must lie within 0 .. 1369 s"),
    ('[sweep.axes]\n"scenario.speed" = [3]', "a drive sets it from its cycle"),
    ('[sweep.axes]\n"tcu.fill_time" = [0.2]', "vary drive.fill_time_offset instead"),
    ('[sweep.axes]\n"tcu.torque_cut" = [0.95]', "Calibration.torque_cut = 0.95"),
    ('[sweep.axes]\n"drive.schedule" = ["seven-speed"]', "no shift schedule 'seven-speed'"),
    ('stop_after_shift = true\n[sweep.axes]\n"tcu.torque_cut" = [0.2]', "stop_after_shift is for sweeps of one shift"),
])
def test_a_bad_drive_axis_is_one_line_before_any_drive(tmp_path, capsys, text, says):
    spec = write(tmp_path / "bad.toml", f'[drive]\ncycle = "udds"\nend = 30\n[sweep]\nsampling = "grid"\n{text}\n')
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_a_drive_sweep_names_its_cycle(tmp_path, capsys):
    spec = write(tmp_path / "bad.toml", '[sweep]\nsampling = "grid"\n[sweep.axes]\n"drive.line_scale" = [1.1]\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "0"]) == 2
    assert "a drive sweep names its cycle" in capsys.readouterr().err


def test_the_calibration_axes_reach_the_tcu(tmp_path):
    """The shift lines scaled and re-checked, the TCU's fill times moved with the plant's left alone, the torque
    cut in the TCU's calibration, each drive started where its window starts."""
    spec = write(tmp_path / "s.toml", '[drive]\ncycle = "wltc3b"\nstart = 150\nend = 180\n[sweep]\nsampling = "grid"\n'
                 '[sweep.axes]\n"drive.line_scale" = [1.1]\n"drive.down_scale" = [0.9]\n'
                 '"drive.fill_time_offset" = [0.05]\n"tcu.torque_cut" = [0.3]\n')
    (run,) = design(load_spec(spec))
    cycle, schedule = run.drive
    base = load_schedule("six-speed")
    assert schedule.up[2] == pytest.approx([w * 1.1 for w in base.up[2]])
    assert schedule.down[2] == pytest.approx([w * 1.1 * 0.9 for w in base.down[2]])
    assert cycle.duration == pytest.approx(30.0) and run.setup.scenario.duration == pytest.approx(30.0)
    assert run.setup.scenario.speed == pytest.approx(float(cycle.speed_at(0.0))) and run.setup.scenario.speed > 0.5
    for truth, belief in zip(run.setup.gearbox.elements, run.setup.belief.elements):
        assert belief.fill_time == pytest.approx(truth.fill_time + 0.05)
    assert run.setup.calibration.torque_cut == 0.3


def test_pareto_set_of_hand_made_points():
    fuel = [5.0, 6.0, 5.0, 7.0, 4.0, math.nan, 5.5]
    dip = [0.8, 0.9, 0.7, 0.95, 0.2, 2.0, 0.8]
    # 2 is dominated by 0 (same fuel, worse dip), 6 by 0 (more fuel, same dip); NaN in no set
    assert pareto(fuel, dip) == [0, 1, 3, 4]
    assert pareto([1.0, 1.0], [0.5, 0.5]) == [0, 1]   # equal points dominate neither


def _front(points):
    """The non-dominated points, by the definition (lower fuel, higher dip), one pair at a time."""
    return [i for i, (f, q) in enumerate(points)
            if not any(g <= f and r >= q and (g < f or r > q) for j, (g, r) in enumerate(points) if j != i)]


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("drive-sweep")
    out = tmp / "out"
    assert main(["sweep", str(write(tmp / "lines.toml", SPEC)), "--out", str(out), "--workers", "0"]) == 0
    assert main(["sweep-report", str(out)]) == 0
    return out


def test_later_shift_lines_shift_less_and_burn_more(swept):
    t = read_results(swept)
    assert t["status"] == ["complete"] * 4
    rows = {(c, s): i for i, (c, s) in enumerate(zip(t["drive.cycle"], t["drive.line_scale"]))}
    for cycle in ("udds", "wltc3b"):
        early, late = rows[cycle, 0.9], rows[cycle, 1.2]
        assert t["cycle_name"][early] == f"{cycle}[0-60s]"
        assert t["distance_km"][early] == pytest.approx(t["distance_km"][late], rel=0.01)   # both kept to the trace
        # the engine held to higher speeds: more fuel per km, never more shifts
        assert t["fuel_l_per_100km"][late] > t["fuel_l_per_100km"][early] * 1.04, cycle
        assert t["shifts"][late] <= t["shifts"][early], cycle
    assert sum(t["shifts"][rows[c, 1.2]] for c in ("udds", "wltc3b")) < \
        sum(t["shifts"][rows[c, 0.9]] for c in ("udds", "wltc3b"))


def test_the_summary_compares_calibrations_with_their_pareto_set(swept):
    t = read_results(swept)
    summary = json.loads((swept / "summary.json").read_text())
    assert summary["drive"] and summary["pareto_quality"] == "worst_dip"
    groups = summary["calibrations"]
    assert [g["calibration"] for g in groups] == [{"drive.line_scale": 0.9}, {"drive.line_scale": 1.2}]
    for g in groups:
        rows = g["runs"]
        km = sum(t["distance_km"][i] for i in rows)
        assert g["fuel_l_per_100km"] == pytest.approx(sum(t["fuel_kg"][i] for i in rows) / 0.745 / km * 100)
        assert g["shifts"] == sum(t["shifts"][i] for i in rows)
        dips = [t["worst_dip"][i] for i in rows if math.isfinite(t["worst_dip"][i])]
        assert (g["worst_dip"] is None) == (not dips) and (not dips or g["worst_dip"] == min(dips))
    judged = [k for k, g in enumerate(groups) if g["worst_dip"] is not None]
    assert summary["pareto"] == [judged[k] for k in _front([(groups[k]["fuel_l_per_100km"], groups[k]["worst_dip"])
                                                           for k in judged])]
    for name, runs in summary["pareto_by_cycle"].items():
        rows = [i for i in range(len(t["run"])) if t["cycle_name"][i] == name and math.isfinite(t["worst_dip"][i])]
        assert runs == [t["run"][rows[k]] for k in _front([(t["fuel_l_per_100km"][i], t["worst_dip"][i])
                                                          for i in rows])], name
    assert summary["pareto"], "the calibration that burns least with a judged upshift is never dominated"


def test_the_report_has_the_calibrations_and_the_pareto_figure(swept):
    text = (swept / "report.md").read_text()
    assert "| 0 | line_scale 0.9 |" in text and "![pareto](report/pareto.png)" in text
    assert (swept / "report" / "pareto.png").stat().st_size > 10_000
    meta = json.loads((swept / "sweep.json").read_text())
    (fig,) = report_figures(read_results(swept), meta).values()
    try:
        assert_one_legend_clear_of_the_axes(fig)
        assert_every_axis_has_its_unit(fig)
        assert len([ax for ax in fig.axes if ax.get_visible()]) == 3   # all cycles, and each of the two
    finally:
        plt.close(fig)
