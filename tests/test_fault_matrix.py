"""The fault matrix of issue 15 (tools/faults/matrix.py): each fault kind at graded levels x the three strategies.

The matrix runs once (module fixture, lockstep over the virtual bus, ideal fill,
short runs); each case is judged by :func:`shiftbench.tools.faults.matrix.judge`
and asserted here: injected = detected where the contract can detect it, the
shift completes within the dip tolerance or ends in a documented safe state,
no flare with both clutches open, no lock in a gear the TCU does not report,
no NaN, the log reads back and analyze lists what was injected.
"""
from __future__ import annotations

import pathlib
import subprocess
import sys

import can
import numpy as np
import pytest
from conftest import installed_copy

from shiftbench.dbc.enums import SafeState, ShiftPhase
from shiftbench.tools.faults import matrix as fm
from shiftbench.tools.faults.layer import KINDS, FaultPlan
from shiftbench.tools.running.scenario import Scenario, make_setup
from shiftbench.tools.running.simulation import simulate

PAGE = pathlib.Path(__file__).resolve().parents[1] / "docs" / "faults.md"
CASES = [(i, s) for i in range(len(fm.CASES)) for s in fm.STRATEGIES]


@pytest.fixture(scope="module")
def matrix():
    outcomes = fm.run_matrix()
    return {(fm.CASES.index(o.case), o.strategy): o for o in outcomes}


@pytest.mark.parametrize("index, strategy", CASES,
                         ids=[f"{fm.CASES[i].fault}-{fm.CASES[i].level}-{s}".replace(" ", "_") for i, s in CASES])
def test_case(matrix, index, strategy):
    o = matrix[index, strategy]
    assert o.ok, o.violations
    # the judge's verdicts, restated as the assertions
    assert o.finite and o.flare_rpm <= fm.FLARE_LIMIT and o.locked_gear == o.tcu_gear
    assert o.ending.startswith("complete") or o.ending in ("shift refused", "back to first gear", "lock forced")
    if o.detectable:
        assert o.detected == o.injected, o.rejected
    assert o.log_ok and sum(r["frames"] for r in o.log_rows) >= o.injected


def _pair(matrix, fault):
    rows = {c.secoc: i for i, c in enumerate(fm.CASES) if c.fault == fault}
    return rows[False], rows[True]


@pytest.mark.parametrize("fault", ["commands forged (correct E2E CRC, 400 kPa)", "commands replayed from another run"])
@pytest.mark.parametrize("strategy", fm.STRATEGIES)
def test_secoc_closes_the_attack_that_works_without_it(matrix, fault, strategy):
    """SecOC off: the plant applies the intruder's frames (undetectable: correct CRC, next counter).
    SecOC on: every one of them rejected, no command changed, the shift as fault-free."""
    off, on = matrix[_pair(matrix, fault)[0], strategy], matrix[_pair(matrix, fault)[1], strategy]
    assert not off.detectable and off.injected > 0 and off.changed_commands >= off.injected // 2, off
    assert on.injected == off.injected and on.detected == on.injected
    assert set(on.rejected) <= {"secoc_mac", "secoc_freshness"}
    assert on.changed_commands == 0 and on.ending.startswith("complete")
    assert abs(on.dip - on.dip_reference) < 1e-9


def test_every_kind_and_every_graded_level_is_in_the_matrix():
    kinds = {c.table["kind"] for c in fm.CASES}
    assert kinds == set(KINDS)
    levels = {(c.table["kind"], c.table.get("message") == fm.COMMAND, c.table.get("p")) for c in fm.CASES}
    for p in (0.01, 0.05, 0.2):
        assert ("drop", False, p) in levels
    for p in (0.01, 0.05):
        assert ("drop", True, p) in levels
    assert {c.table.get("cycles") for c in fm.CASES if c.table["kind"] == "delay"} == {1, 2, 3}
    assert any(c.table["kind"] == "flip" and c.table["p"] == 1e-3 for c in fm.CASES)
    babble = next(c for c in fm.CASES if c.table["kind"] == "babble")
    assert babble.table["stop"] - babble.table["start"] == pytest.approx(0.2)


def test_the_faults_page_shows_this_matrix(matrix):
    """docs/faults.md's matrix section is what ``python -m shiftbench.tools.faults.matrix --doc docs/faults.md`` writes."""
    text = PAGE.read_text(encoding="utf-8")
    section = fm.markdown([matrix[k] for k in CASES])
    assert section in text, "docs/faults.md's matrix is stale: run python -m shiftbench.tools.faults.matrix --doc docs/faults.md"


def _frames(path):
    with can.LogReader(str(path)) as reader:
        return [(m.arbitration_id, bytes(m.data)) for m in reader]


def test_the_same_seed_gives_the_same_log(tmp_path):
    plan = FaultPlan.from_mapping({"seed": 7, "drop": {"kind": "drop", "message": fm.SENSORS, "p": 0.1},
                                   "flip": {"kind": "flip", "message": fm.COMMAND, "p": 0.05},
                                   "late": {"kind": "delay", "message": fm.SENSORS, "p": 0.05, "cycles": 2}})
    setup = make_setup(Scenario(duration=1.2), faults=plan)
    a, b = simulate(setup, log=tmp_path / "a.blf"), simulate(setup, log=tmp_path / "b.blf")
    assert a.injections == b.injections and len(a.injections) > 10
    assert _frames(tmp_path / "a.blf") == _frames(tmp_path / "b.blf")
    other = simulate(make_setup(Scenario(duration=1.2), faults=FaultPlan.from_mapping(
        {"seed": 8, **{n: f.non_default() for n, f in plan.faults}})))
    assert other.injections != a.injections


def test_a_fault_after_the_shift_holds_the_gear():
    """Sensor frames lost after the lock: the TCU keeps second gear (limp home) and reports HoldGear."""
    plan = FaultPlan.from_mapping({"after": {"kind": "drop", "message": "PlantEdgesOutputShaft", "p": 1.0, "start": 2.0}})
    r = simulate(make_setup(Scenario(duration=2.4), faults=plan))
    assert r.metrics["complete"] and ShiftPhase(int(r.phase[-1])) == ShiftPhase.DONE
    assert SafeState(r.safe_state) == SafeState.HoldGear and r.tcu_gear == 2
    assert r.truth["lock_2"][-1] > 0.5 and r.truth["lock_1"][-1] < 0.5
    assert np.all(r.commands[-5:, 1] == r.commands[-1, 1]) and r.commands[-1, 0] == 0.0


def test_the_matrix_tool_prints_its_section_and_writes_only_with_doc(tmp_path):
    """``python -m shiftbench.tools.faults.matrix`` rewrote the README of the package it ran from: a traceback
    once installed, a changed README in a checkout (issue 20).  It prints the section; ``--doc FILE`` (the
    whole matrix only) writes it into FILE, checked before any run."""
    site = installed_copy(tmp_path / "site")
    readme = PAGE.read_bytes()

    def tool(*argv):
        return subprocess.run([sys.executable, "-m", "shiftbench.tools.faults.matrix", *argv], cwd=tmp_path,
                              env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"}, capture_output=True, text=True,
                              timeout=300)

    def files():   # but the caches of Python and numba
        return sorted(f for f in tmp_path.rglob("*") if "__pycache__" not in f.parts)
    before = files()
    out = tool("--fault", "babbling", "--strategy", "hybrid")
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    assert out.stdout.startswith(fm.MATRIX_HEADING + "\n") and out.stdout.count("\n| babbling node on ID 0x000 |") == 1
    assert files() == before and PAGE.read_bytes() == readme   # nothing written
    doc = tmp_path / "doc.md"
    doc.write_text("# doc\n\nno matrix here\n")
    for argv, says in ((["--doc", str(doc)], f"{doc}: no '{fm.MATRIX_HEADING}' section to write into"),
                       (["--doc", str(tmp_path / "none.md")], "No such file or directory"),
                       (["--doc", str(doc), "--fault", "babbling"], "--doc writes the whole matrix"),
                       (["--fault", "no such fault"], "no case names 'no such fault'")):
        out = tool(*argv)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1 and says in lines[0] and out.stdout == "", (argv, out.stderr)
    assert doc.read_text() == "# doc\n\nno matrix here\n"


def test_the_doc_section_is_replaced_and_nothing_else():
    text = f"# x\n\nbefore\n\n{fm.MATRIX_HEADING}\n\nold table\n\n## After\n\nkept\n"
    section = f"{fm.MATRIX_HEADING}\n\nnew table\n"
    assert fm.replace_section(text, section) == f"# x\n\nbefore\n\n{section}\n## After\n\nkept\n"
