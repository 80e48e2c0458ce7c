"""``shiftbench reproduce``: the claims' report, its figures and logs, and the table of thesis results in docs/results.md."""
import json
import re
from pathlib import Path

import pytest

from conftest import assert_one_legend_clear_of_the_axes
from shiftbench.tools.thesis import reproduce as rp
from shiftbench.tools.logs.analysis import shift_rows
from shiftbench.tools.cli import main
from shiftbench.tools.logs.figures import THESIS_FIGURES, draw, plt
from shiftbench.tools.logs.reading import read_log

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results.md"


#: the claims whose runs use a trained network: its weights come from OpenBLAS, whose kernels (chosen per CPU)
#: round differently -- measured for the Fig. 4.9 thesis-profile row: shift 1.252 s (the page's machine),
#: 1.256 s (OPENBLAS_CORETYPE SkylakeX), 1.280 s (Haswell), the verdicts alike
_PER_CPU = ("4.9",)
_NUMBER = re.compile(r"[-+]?\d+\.\d+")


def _same_row(page: str, suite: str) -> bool:
    """A row of the page against the suite's: equal, or (a trained network's claim) equal but for its measured
    numbers, each within 3 % or 0.005."""
    if page == suite:
        return True
    if page.split(" | ")[0].lstrip("| ") not in _PER_CPU:
        return False
    cells_page, cells_suite = page.split(" | "), suite.split(" | ")
    if len(cells_page) != len(cells_suite) or cells_page[-1] != cells_suite[-1]:
        return False   # the verdict is exact
    if _NUMBER.sub("#", page) != _NUMBER.sub("#", suite):
        return False
    return all(abs(float(a) - float(b)) <= max(0.03 * abs(float(b)), 0.005)
               for a, b in zip(_NUMBER.findall(page), _NUMBER.findall(suite)))


def test_the_results_page_table_is_the_report_summary_of_the_suites_numbers(claims_matrix):
    outcomes = [o for c in rp.CLAIMS for o in c.outcomes(claims_matrix)]
    page, suite = rp.doc_summary(RESULTS).splitlines(), rp.summary_table(outcomes).splitlines()
    stale = [f"page: {a}\nsuite: {b}" for a, b in zip(page, suite) if not _same_row(a, b)]
    assert len(page) == len(suite) and not stale, (
        "docs/results.md's table of thesis results is stale (shiftbench reproduce --doc docs/results.md):\n"
        + "\n".join(stale))


def test_a_trained_networks_row_may_differ_in_its_numbers_only():
    row = "| 4.9 | edge-time | trained | thesis | - | locked: shift 1.252 s, dip 0.827 (torque sensor 0.833, -0.006) | yes |"
    assert _same_row(row, row.replace("1.252", "1.280").replace("-0.006", "-0.005"))
    assert not _same_row(row, row.replace("1.252", "1.352"))
    assert not _same_row(row, row.replace("| yes |", "| **no** |"))
    assert not _same_row(row, row.replace("locked:", "forced:"))
    other = row.replace("| 4.9 |", "| 6.8 |")
    assert not _same_row(other, other.replace("1.252", "1.256"))


def test_every_claim_is_defined_once_about_a_thesis_figure():
    keys = [c.key for c in rp.CLAIMS]
    assert len(keys) == len(set(keys))
    numbers = {s.number for s in THESIS_FIGURES}
    for c in rp.CLAIMS:
        assert c.figures in numbers and c.statement and c.criterion and c.cases, c.key
        assert len(set(c.labels)) == len(c.labels), c.key
    assert {c.kind for c in rp.CLAIMS} == {"noisy-speed", "edge-time"}
    assert all({r.profile for r in c.readings} == {"shipped", "thesis"} for c in rp.CLAIMS)


def test_reproduce_writes_logs_figures_and_report(tmp_path, capsys):
    out = tmp_path / "repro"
    assert main(["reproduce", "--claims", "6.5", "--profile", "thesis", "--out", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    (outcome,) = result["outcomes"]
    assert outcome["claim"] == "6.5/edge-time" and outcome["profile"] == "thesis" and outcome["met"] is True
    # Scheme I from shift start (the thesis profile): a neutral while the on-coming fills (measured -0.090 each)
    assert all(d < 0.0 for d in outcome["numbers"]["dips"].values())
    report = (out / "report.md").read_text()
    claim = rp.claim("6.5/edge-time")
    assert claim.statement in report and claim.criterion in report and result["summary"] in report
    (figure,) = result["figures"]
    assert figure["number"] == "6.5-edge-time-thesis"
    assert (out / figure["png"]).stat().st_size > 10_000 and f"]({figure['png']})" in report
    # every log is a CAN log of its run: analysed back, it gives the numbers of the claim (DBC resolution), and it
    # says which profile ran it
    reading = rp.Reading("thesis")
    for fe in rp.FILL_ERRORS:
        log = out / (rp.Run(strategy="scheme1", estimator="scheme-a", fill=fe).under(reading).slug + ".blf")
        assert log.name.endswith("-thesis-4s.blf")
        decoded = read_log(log)
        assert decoded.provenance["tcu"][0]["Calibration"]["set"]["profile"] == "thesis"
        row = shift_rows(decoded, log.name)[0]
        assert row["torque_phase_dip_ratio"] == pytest.approx(outcome["numbers"]["dips"][f"{fe}"], abs=0.01), fe
    assert result["runs"] == 3 and result["measurements"] is None


def test_reproduce_json_and_the_results_table_agree(tmp_path, capsys):
    """What ``reproduce --json`` reports for a claim is what docs/results.md's table says of it, verdict and numbers."""
    assert main(["reproduce", "--claims", "6.4", "--out", str(tmp_path), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    readme = rp.doc_summary(RESULTS).splitlines()
    assert [o["profile"] for o in result["outcomes"]] == ["shipped", "thesis"]
    for line in result["summary"].splitlines()[2:]:
        if line.startswith("| 6.4 "):
            assert line in readme, line
    for o in result["outcomes"]:
        met = "yes" if o["met"] else "**no**"
        row = f"| 6.4 | edge-time | {o['case']} | {o['profile']} | - | {o['measured']} | {met} |"
        assert row in readme, row


def test_the_hold_rule_and_the_words(claims_matrix):
    """A claim on noisy speed runs at seeds 0-4 and holds at 4 of them; the table says in words where a case holds."""
    c = rp.claim("6.2/noisy-speed")
    assert c.seeds == rp.SEEDS == (0, 1, 2, 3, 4) and rp.HOLDS_AT == 4
    assert [r.label for r in c.readings] == ["shipped, 0.22 (rad/s)^2", "shipped, 0.22 rpm^2", "thesis, 0.22 (rad/s)^2",
                                             "thesis, 0.22 rpm^2"]
    assert [r.label for r in rp.claim("6.4/edge-time").readings] == ["shipped", "thesis"]
    reading = c.readings[3]
    o = c.evaluate(claims_matrix, "any fill case", reading)
    case = c.case("any fill case")
    each = [seed for seed in rp.SEEDS
            if c.check({role: claims_matrix[run.under(reading, seed)] for role, run in case.runs})[0]]
    assert o.seeds == 5 and o.numbers["seeds_met"] == each and o.seeds_met == len(each) and o.met == (len(each) >= 4)
    assert f"holds at {len(each)} of 5 seeds" in o.measured
    outcomes = lambda *met: [rp.Outcome("k", "c", m, "", {}, p, n) for (p, n), m in zip(
        [("shipped", "a"), ("shipped", "b"), ("thesis", "a"), ("thesis", "b")], met)]
    assert rp.in_words(outcomes(True, True, True, True)) == "holds under every profile and reading"
    assert rp.in_words(outcomes(False, False, False, False)) == "holds under no profile and reading"
    assert rp.in_words(outcomes(True, True, False, False)) == \
        "holds only under the shipped profile (either noise reading)"
    assert rp.in_words(outcomes(False, True, False, True)) == "holds only with the noise read as b (either profile)"
    assert rp.in_words(outcomes(False, False, True, False)) == "holds only under thesis, a"


def test_progress_counts_every_step(tmp_path):
    ticks = []
    rp.reproduce(tmp_path, ["6.5"], progress=ticks.append)
    assert len(ticks) == rp.steps(["6.5"]) and set(ticks) == {1}
    assert rp.steps() > rp.steps(["6.5"]) + 30     # the whole matrix, the measurements, the figures


def test_bad_claims_and_doc_are_one_line(tmp_path, capsys):
    assert main(["reproduce", "--claims", "6.11", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "6.11" in err[0] and "6.1/edge-time" in err[0], err
    readme = tmp_path / "README.md"
    readme.write_text("no block here\n")
    assert main(["reproduce", "--claims", "6.6", "--out", str(tmp_path / "r"), "--doc", str(readme)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no '<!-- reproduce" in err[0], err


def test_update_doc_replaces_only_its_block(tmp_path):
    path = tmp_path / "README.md"
    path.write_text(f"head\n{rp.DOC_BEGIN}\nold\n{rp.DOC_END}\ntail\n")
    rp.update_doc(path, "| new |")
    assert path.read_text() == f"head\n{rp.DOC_BEGIN}\n| new |\n{rp.DOC_END}\ntail\n"
    assert rp.doc_summary(path) == "| new |"



def test_fig_4_9_draws_the_ideal_sensor_and_nn_runs_visibly_to_the_same_end(tmp_path):
    """reproduce's Fig. 4.9: the ideal run was hidden under the torque sensor's (the same shift) and ended at 2.3 s
    against the NN's 3.5 s; now each line has its own dash pattern, the earlier ones wider, all end together."""
    result = rp.reproduce(tmp_path, ["4.9"], profiles=["shipped"])
    (figure,) = result["figures"]
    ((spec, runs),) = rp.figure_specs([rp.claim("4.9/edge-time")], profiles=["shipped"])
    assert figure["number"] == spec.number and figure["logs"] == [r.slug + ".blf" for r in runs]
    fig = draw(spec.kind, [(label, read_log(tmp_path / log)) for (label, _), log in zip(spec.runs, figure["logs"])])
    lines = [line for line in fig.axes[0].get_lines() if (line.get_gid() or "").endswith("TruthShaftTorques.T_s")]
    assert [line.get_gid().split("|")[0] for line in lines] == [label for label, _ in spec.runs] and len(lines) == 3
    assert len({line.get_linestyle() for line in lines}) == 3
    widths = [line.get_linewidth() for line in lines]
    assert widths == sorted(widths, reverse=True) and widths[0] > widths[-1]
    ends = {line.get_xdata()[-1] for line in lines}
    assert len(ends) == 1 and ends.pop() > 3.0      # past the supervisor's forced lock at 3.0 s
    assert_one_legend_clear_of_the_axes(fig)
    plt.close(fig)
