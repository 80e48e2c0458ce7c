"""``shiftbench reproduce``: the claims' report, its figures and logs, and the README's table of thesis results."""
import json
from pathlib import Path

import pytest

from shiftbench.tools import reproduce as rp
from shiftbench.tools.analysis import shift_rows
from shiftbench.tools.cli import main
from shiftbench.tools.figures import THESIS_FIGURES
from shiftbench.tools.logs import read_log

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_readme_table_is_the_report_summary_of_the_suites_numbers(claims_matrix):
    outcomes = [o for c in rp.CLAIMS for o in c.outcomes(claims_matrix)]
    assert rp.readme_summary(README) == rp.summary_table(outcomes), (
        "README.md's table of thesis results is stale: shiftbench reproduce --readme README.md")


def test_every_claim_is_defined_once_about_a_thesis_figure():
    keys = [c.key for c in rp.CLAIMS]
    assert len(keys) == len(set(keys))
    numbers = {s.number for s in THESIS_FIGURES}
    for c in rp.CLAIMS:
        assert c.figures in numbers and c.statement and c.criterion and c.cases, c.key
        assert len(set(c.labels)) == len(c.labels), c.key
    assert {c.kind for c in rp.CLAIMS} == {"noisy-speed", "edge-time"}


def test_reproduce_writes_logs_figures_and_report(tmp_path, capsys):
    out = tmp_path / "repro"
    assert main(["reproduce", "--claims", "6.2", "--out", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    (outcome,) = result["outcomes"]
    assert outcome["claim"] == "6.2/noisy-speed" and outcome["met"] is True
    # the base-line of Scheme A drops the dip by 0.385 at +0.1 s against the true-acceleration run (measured)
    assert outcome["numbers"]["0.1"]["dip_lower"] > 0.3
    report = (out / "report.md").read_text()
    claim = rp.claim("6.2/noisy-speed")
    assert claim.statement in report and claim.criterion in report and result["summary"] in report
    (figure,) = result["figures"]
    assert (out / figure["png"]).stat().st_size > 10_000 and f"]({figure['png']})" in report
    # every log is a CAN log of its run: analysed back, it gives the numbers of the claim (DBC resolution)
    for fe in rp.FILL_ERRORS:
        logs = {role: out / (rp.Run("noisy-speed", estimator=est, fill=fe).slug + ".blf")
                for role, est in (("base-line", "baseline-a"), ("true", "true"))}
        rows = {role: shift_rows(read_log(log), log.name)[0] for role, log in logs.items()}
        assert read_log(logs["true"]).sensor_kind == "noisy-speed"
        dip_lower = rows["true"]["torque_phase_dip_ratio"] - rows["base-line"]["torque_phase_dip_ratio"]
        assert dip_lower == pytest.approx(outcome["numbers"][f"{fe}"]["dip_lower"], abs=0.01), fe
    assert result["runs"] == 6 and result["measurements"] is None


def test_progress_counts_every_step(tmp_path):
    ticks = []
    rp.reproduce(tmp_path, ["6.5"], progress=ticks.append)
    assert len(ticks) == rp.steps(["6.5"]) and set(ticks) == {1}
    assert rp.steps() > rp.steps(["6.5"]) + 30     # the whole matrix, the measurements, the figures


def test_bad_claims_and_readme_are_one_line(tmp_path, capsys):
    assert main(["reproduce", "--claims", "6.11", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "6.11" in err[0] and "6.1/edge-time" in err[0], err
    readme = tmp_path / "README.md"
    readme.write_text("no block here\n")
    assert main(["reproduce", "--claims", "6.6", "--out", str(tmp_path / "r"), "--readme", str(readme)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no '<!-- reproduce" in err[0], err


def test_update_readme_replaces_only_its_block(tmp_path):
    path = tmp_path / "README.md"
    path.write_text(f"head\n{rp.README_BEGIN}\nold\n{rp.README_END}\ntail\n")
    rp.update_readme(path, "| new |")
    assert path.read_text() == f"head\n{rp.README_BEGIN}\n| new |\n{rp.README_END}\ntail\n"
    assert rp.readme_summary(path) == "| new |"

