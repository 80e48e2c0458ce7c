"""The fault matrix: each fault kind at graded levels x the three strategies at ideal fill, in lockstep.

:func:`run_matrix` runs every :data:`CASES` entry for every strategy over the
virtual bus (one seed; lockstep is deterministic, so the outcome of a case is a
fact about the code, not luck) and judges each run (:class:`Outcome`): what was
injected, what the receiving nodes detected, how the shift ended.  The tests
assert on them (``tests/test_fault_matrix.py``); :func:`markdown` is the table in
docs/faults.md: ``python -m shiftbench.tools.faults.matrix`` prints it, and with
``--doc docs/faults.md`` (a developer's step in a checkout) writes it into that
file's section instead (a test checks docs/faults.md against it).

How a run may end (docs/faults.md, safe states): the shift completes with its
torque-phase dip within :data:`DIP_TOLERANCE` of the fault-free run, or the TCU
ends in a documented safe state (shift refused, back to the old gear, lock
forced); in every case never both clutches slipping with the engine flaring more
than :data:`FLARE_LIMIT` rpm above the first-gear speed, the clutch locked at
the end the one of the gear the TCU reports, every number finite.
"""
from __future__ import annotations

import collections
import dataclasses
import math
import os
import pathlib
import tempfile

import numpy as np

from ...dbc.enums import DEFAULT_SENSOR_KIND, FaultKind, SafeState, ShiftPhase
from ...dbc.secoc import SecOCParams
from ...dbc.spec import contract
from .layer import FaultPlan
from ..running.scenario import Scenario, make_setup
from ..running.simulation import simulate

__all__ = ["CASES", "STRATEGIES", "Case", "Outcome", "run_matrix", "markdown", "MATRIX_HEADING", "DIP_TOLERANCE",
           "FLARE_LIMIT", "SEED", "DURATION"]

#: the plant's sensor frames (the default sensor kind's)
SENSORS = " ".join(contract().sensor_frames(DEFAULT_SENSOR_KIND))
COMMAND = "TcuPressureCmd"
#: cycles 40..90 at 16 ms: the window of the attack measured in issue 15
ATTACK = {"start": 0.64, "stop": 1.456}
STRATEGIES = ("hybrid", "scheme1", "scheme2")
#: the run whose log a replay comes from: another strategy's fault-free run (other commands, same cycles)
REPLAY_SOURCE = {"hybrid": "scheme2", "scheme1": "hybrid", "scheme2": "scheme1"}
SEED = 1
DURATION = 2.4          # s: the ideal hybrid locks about 1.2 s after the 0.5 s request; metrics need t_lock + 0.4 s
DIP_TOLERANCE = 0.15
FLARE_LIMIT = 500.0     # rpm
MATRIX_HEADING = "## The fault matrix"


@dataclasses.dataclass(frozen=True)
class Case:
    """One fault at one level: the ``[faults]`` sub-table, and whether SecOC is on."""

    fault: str
    level: str
    table: dict
    secoc: bool = False


CASES = (
    Case("sensor frames dropped", "1 %", {"kind": "drop", "message": SENSORS, "p": 0.01}),
    Case("sensor frames dropped", "5 %", {"kind": "drop", "message": SENSORS, "p": 0.05}),
    Case("sensor frames dropped", "20 %", {"kind": "drop", "message": SENSORS, "p": 0.2}),
    Case("commands dropped", "1 %", {"kind": "drop", "message": COMMAND, "p": 0.01}),
    Case("commands dropped", "5 %", {"kind": "drop", "message": COMMAND, "p": 0.05}),
    Case("sensor frames delayed (5 %)", "1 cycle", {"kind": "delay", "message": SENSORS, "p": 0.05, "cycles": 1}),
    Case("sensor frames delayed (5 %)", "2 cycles", {"kind": "delay", "message": SENSORS, "p": 0.05, "cycles": 2}),
    Case("sensor frames delayed (5 %)", "3 cycles", {"kind": "delay", "message": SENSORS, "p": 0.05, "cycles": 3}),
    Case("duplicated (sensors, commands)", "5 %", {"kind": "duplicate", "message": f"{SENSORS} {COMMAND}", "p": 0.05}),
    Case("bit flips (sensors, commands)", "1e-3 / frame", {"kind": "flip", "message": f"{SENSORS} {COMMAND}", "p": 1e-3}),
    Case("bit flips (sensors, commands)", "1e-2 / frame", {"kind": "flip", "message": f"{SENSORS} {COMMAND}", "p": 1e-2}),
    Case("command alive counter frozen", "0.2 s", {"kind": "freeze", "message": COMMAND, "start": 0.8, "stop": 1.0}),
    Case("commands replayed from another run", "SecOC off", {"kind": "replay", "message": COMMAND, **ATTACK}),
    Case("commands replayed from another run", "SecOC on", {"kind": "replay", "message": COMMAND, **ATTACK}, True),
    Case("commands forged (correct E2E CRC, 400 kPa)", "SecOC off",
         {"kind": "forge", "message": COMMAND, **ATTACK, "values": {"P_d1": 400.0, "P_d2": 400.0}}),
    Case("commands forged (correct E2E CRC, 400 kPa)", "SecOC on",
         {"kind": "forge", "message": COMMAND, **ATTACK, "values": {"P_d1": 400.0, "P_d2": 400.0}}, True),
    Case("babbling node on ID 0x000", "0.2 s", {"kind": "babble", "start": 0.8, "stop": 1.0}),
)

#: what a receiver counts for each kind: its reject reasons, or frames it lost ("missing") or got late
DETECTED_AS = {
    FaultKind.Drop: ("missing",),
    FaultKind.Delay: ("late", "e2e_wrongsequence", "e2e_repeated", "secoc_freshness"),
    FaultKind.Duplicate: ("e2e_repeated", "secoc_freshness"),
    FaultKind.Flip: ("e2e_wrongcrc", "secoc_mac", "secoc_freshness"),
    FaultKind.Freeze: ("e2e_repeated", "secoc_mac"),
    FaultKind.Replay: ("secoc_mac", "secoc_freshness", "e2e_wrongsequence"),   # REPEATED: the genuine frame
    FaultKind.Forge: ("secoc_mac", "secoc_freshness"),
    FaultKind.Babble: ("unknown_id",),
}
#: kinds the contract cannot detect without SecOC: a frame with a correct CRC and the next alive counter
UNDETECTABLE_WITHOUT_SECOC = (FaultKind.Forge, FaultKind.Replay)


@dataclasses.dataclass
class Outcome:
    """One run of the matrix, judged."""

    case: Case
    strategy: str
    injected: int = 0             # frames injected that the receiver could see (not after its last cycle)
    detected: int = 0             # frames the receiving nodes counted with that kind's evidence
    detectable: bool = True       # False: forged/replayed with SecOC off (correct CRC, next counter)
    changed_commands: int = 0     # cycles the plant applied a fresh command other than the TCU's
    rejected: dict = dataclasses.field(default_factory=dict)   # receiver evidence by reason
    ending: str = ""              # complete / refused / old gear / lock forced / VIOLATION: ...
    dip: float | None = None
    dip_reference: float | None = None
    flare_rpm: float = 0.0        # largest flare above the first-gear speed while both clutches slip
    tcu_gear: int = 0
    locked_gear: int = 0
    finite: bool = True
    log_rows: list = dataclasses.field(default_factory=list)   # analyze's injected-vs-detected rows of the log
    log_ok: bool = True           # the log read back without damage
    violations: list = dataclasses.field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.violations


def _evidence(result, kind, ids, contract):
    """What the receivers of the frames ``ids`` counted as ``kind``: (reason -> frames)."""
    out = collections.Counter()
    names = {contract.by_id[i].secoc.authentic if contract.by_id[i].secoc is not None else contract.by_id[i].name
             for i in ids if i in contract.by_id}
    for node, rejects in result.rejects.items():
        for name, reasons in rejects.items():
            key = name if name in names else ("unknown_id" if name.startswith("0x") else None)
            if key is None:
                continue
            for reason, n in reasons.items():
                if reason in DETECTED_AS[kind]:
                    out[reason] += n
    if "missing" in DETECTED_AS[kind]:
        out["missing"] += sum(n for name, n in result.tcu_summary.lost.items() if name in names)
        if COMMAND in names:
            out["missing"] += result.plant_summary.missed_commands
    if "late" in DETECTED_AS[kind]:
        out["late"] += sum(n for name, n in result.tcu_summary.late.items() if name in names)
    return {k: v for k, v in out.items() if v}


def _flare(truth, R_1):
    """Largest w_1 - w_2/R_1 (rpm) while both clutches slip (0 if never)."""
    both = (truth["lock_1"] < 0.5) & (truth["lock_2"] < 0.5)
    if not both.any():
        return 0.0
    return max(0.0, float(np.max(truth["w_1"][both] - truth["w_2"][both] / R_1)) * 60.0 / (2 * math.pi))


def judge(case, strategy, result, reference, contract, log_summary=None, log_damage=None) -> Outcome:
    """The :class:`Outcome` of one run against the fault-free ``reference`` run of its strategy."""
    o = Outcome(case, strategy)
    cycles = len(result.phase)
    kind = FaultKind[case.table["kind"].capitalize()]
    # what a receiver could see: frames due before the run ended (a frame delayed past the last cycle never comes)
    seen = [(k, fid, c, n, d) for k, fid, c, n, d in result.injections if k == kind and
            c + (d if k == FaultKind.Delay else 0) < cycles]
    o.injected = sum(n for *_, n, _ in seen)
    ids = {fid for _, fid, *_ in result.injections if _ == kind} | {fid for _, fid, *_ in seen}
    o.rejected = _evidence(result, kind, ids, contract)
    o.detected = sum(o.rejected.values())
    o.detectable = case.secoc or kind not in UNDETECTABLE_WITHOUT_SECOC
    # a fresh command the plant took that is not the one the TCU sent for the cycle: someone else's
    differs = np.any(np.abs(result.applied - result.commands) > 0.05, axis=1)
    o.changed_commands = int(np.sum(differs & result.fresh))
    m, ref = result.metrics, reference.metrics
    o.dip, o.dip_reference = m.get("torque_phase_dip_ratio"), ref.get("torque_phase_dip_ratio")
    o.flare_rpm = _flare(result.truth, result.setup.plant.R_1)
    tr = result.truth
    o.locked_gear = 1 if tr["lock_1"][-1] > 0.5 and tr["lock_2"][-1] < 0.5 else 2 \
        if tr["lock_2"][-1] > 0.5 and tr["lock_1"][-1] < 0.5 else 0
    o.tcu_gear = result.tcu_gear
    o.finite = all(np.all(np.isfinite(tr[n])) for n in tr.dtype.names) and bool(np.all(np.isfinite(result.commands)))
    phase = ShiftPhase(int(result.phase[-1]))
    safe = SafeState(result.safe_state)
    if phase == ShiftPhase.DONE and m["complete"] and abs(o.dip - o.dip_reference) <= DIP_TOLERANCE:
        o.ending = f"complete, dip {o.dip - o.dip_reference:+.2f}"
    elif phase == ShiftPhase.FAULT and safe in (SafeState.OldGear, SafeState.ForceLock):
        o.ending = {SafeState.OldGear: "back to first gear", SafeState.ForceLock: "lock forced"}[safe]
    elif phase == ShiftPhase.IDLE and result.request_refused:
        o.ending = "shift refused"
    else:
        o.ending = "VIOLATION"
        o.violations.append(f"ended in phase {phase.name} (safe state {safe.name}), complete {m['complete']}, "
                            f"dip {o.dip} against {o.dip_reference}")
    if o.flare_rpm > FLARE_LIMIT:
        o.violations.append(f"engine flare {o.flare_rpm:.0f} rpm with both clutches slipping")
    if o.locked_gear != o.tcu_gear:
        o.violations.append(f"gear {o.locked_gear} locked, the TCU reports {o.tcu_gear}")
    if not o.finite:
        o.violations.append("a NaN or infinite value")
    if o.detectable and o.detected != o.injected:
        o.violations.append(f"{o.injected} injected, {o.detected} detected ({o.rejected})")
    if log_summary is not None:
        o.log_rows = [r for r in log_summary["injected"] if r["kind"] == kind.name]
        o.log_ok = log_damage is None
        if not o.log_ok:
            o.violations.append(f"the log does not read back: {log_damage}")
        if sum(r["frames"] for r in o.log_rows) != sum(n for k, _, _, n, _ in result.injections if k == kind):
            o.violations.append("analyze lists other injections than were made")
        in_log = sum(r["frames"] - r["after_end"] for r in o.log_rows)
        if o.detectable and sum(r["detected"] for r in o.log_rows) != in_log:
            o.violations.append(f"analyze finds {sum(r['detected'] for r in o.log_rows)} of the {in_log} in the log")
    return o


def _run(strategy, case, key, log, sources=None):
    table = dict(case.table)
    if table["kind"] == "replay":
        table["source"] = sources[strategy]
    plan = FaultPlan.from_mapping({"seed": SEED, case.fault: table})
    setup = make_setup(Scenario(strategy=strategy, duration=DURATION), faults=plan,
                       secoc=SecOCParams(enabled=case.secoc))
    return simulate(setup, log=log, secoc_key=key if case.secoc else None)


def run_matrix(key: bytes | None = None, cases=CASES, strategies=STRATEGIES, folder=None, progress=None):
    """Every case x strategy: a list of :class:`Outcome` (in order), each with its log read back and analysed.

    ``key``: the SecOC key of the runs with SecOC on (default: a fresh random one);
    ``folder``: where the logs go (default: a temporary folder, removed after).
    """
    from ..logs.analysis import fault_summary
    from ..logs.reading import read_log
    c = contract()
    key = key or os.urandom(16)
    with tempfile.TemporaryDirectory() as tmp:
        folder = pathlib.Path(folder or tmp)
        reference, sources = {}, {False: {}, True: {}}
        for s in dict.fromkeys([*strategies, *(REPLAY_SOURCE[s] for s in strategies)]):
            for secoc in (False, True):
                log = folder / f"{s}-faultfree{'-secoc' if secoc else ''}.blf"
                result = simulate(make_setup(Scenario(strategy=s, duration=DURATION),
                                             secoc=SecOCParams(enabled=secoc)), log=log,
                                  secoc_key=key if secoc else None)
                reference.setdefault(s, result)
                sources[secoc][s] = str(log)
        outcomes = []
        for case in cases:
            for s in strategies:
                log = folder / f"{s}-{case.fault.split()[0]}-{len(outcomes)}.blf"
                replay = {t: sources[case.secoc][REPLAY_SOURCE[t]] for t in strategies if REPLAY_SOURCE[t] in sources[case.secoc]}
                result = _run(s, case, key, log, replay)
                decoded = read_log(log, secoc_key=key if case.secoc else None)
                outcomes.append(judge(case, s, result, reference[s], c, fault_summary(decoded), decoded.damage))
                if progress is not None:
                    progress(1)
    return outcomes


def markdown(outcomes) -> str:
    """The fault-matrix section of docs/faults.md: one row per case, one column per strategy."""
    by = collections.OrderedDict()
    for o in outcomes:
        by.setdefault((o.case.fault, o.case.level), {})[o.strategy] = o
    strategies = [s for s in STRATEGIES if any(s in row for row in by.values())]
    out = [MATRIX_HEADING, "",
           f"Generated by `python -m shiftbench.tools.faults.matrix --doc docs/faults.md` (`tools/faults/matrix.py`; "
           f"checked by `tests/test_fault_matrix.py`): lockstep over the virtual bus, ideal fill, {DURATION:g} s "
           f"runs, seed {SEED}. Each cell: how the shift ended (the dip against the fault-free run's), then frames detected / "
           f"injected by the receiving node (the plant for commands, the TCU for sensor frames and floods).", "",
           "| fault | level | " + " | ".join(strategies) + " |", "|---|---|" + "---|" * len(strategies)]
    for (fault, level), row in by.items():
        cells = []
        for s in strategies:
            o = row[s]
            det = f"{o.detected}/{o.injected} detected" if o.detectable else \
                f"undetectable without SecOC: {o.changed_commands} commands changed"
            cells.append(f"{o.ending}; {det}")
        out.append(f"| {fault} | {level} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def replace_section(text: str, section: str) -> str:
    """``text`` with its matrix section (from :data:`MATRIX_HEADING` to the next heading) replaced by ``section``."""
    head, rest = text.split(MATRIX_HEADING, 1)
    lines = rest.split("\n")
    end = next((i for i, line in enumerate(lines[1:], 1) if line.startswith("#")), len(lines))
    tail = "\n".join(lines[end:])
    return head + section + ("\n" + tail if tail else "")


def main(argv=None):
    """Run the matrix (or some of its cases) and print its section of docs/faults.md; ``--doc FILE`` writes it there."""
    import argparse
    parser = argparse.ArgumentParser(prog="python -m shiftbench.tools.faults.matrix",
                                     description="Run the fault matrix and print its section of docs/faults.md (markdown).")
    parser.add_argument("--doc", metavar="FILE", help="write the section into FILE's fault-matrix section "
                                                         "instead (docs/faults.md)")
    parser.add_argument("--fault", action="append", metavar="TEXT", help="only the cases whose fault names TEXT")
    parser.add_argument("--strategy", action="append", choices=STRATEGIES, help="only this strategy (repeatable)")
    args = parser.parse_args(argv)
    cases = [c for c in CASES if not args.fault or any(f in c.fault for f in args.fault)]
    if not cases:
        parser.exit(2, f"{parser.prog}: error: no case names {' or '.join(map(repr, args.fault))}\n")
    page = None
    if args.doc:   # checked before the runs: a wrong file is said at once, and never half-written
        if args.fault or args.strategy:
            parser.exit(2, f"{parser.prog}: error: --doc writes the whole matrix: without --fault and --strategy\n")
        try:
            page = pathlib.Path(args.doc).read_text(encoding="utf-8")
        except OSError as exc:
            parser.exit(2, f"{parser.prog}: error: {args.doc}: {exc.strerror}\n")
        if MATRIX_HEADING not in page:
            parser.exit(2, f"{parser.prog}: error: {args.doc}: no '{MATRIX_HEADING}' section to write into\n")
    section = markdown(run_matrix(cases=cases, strategies=args.strategy or STRATEGIES))
    if page is None:
        print(section, end="")
        return
    pathlib.Path(args.doc).write_text(replace_section(page, section), encoding="utf-8")
    print(f"{args.doc}: fault-matrix section written")


if __name__ == "__main__":
    main()
