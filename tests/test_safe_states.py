"""Safe states (issue 15): the plant's command watchdog (plant/failsafe.py) and the TCU's fault memory (tcu/safety.py)."""
from __future__ import annotations

import numpy as np
import pytest

from shiftbench.dbc.enums import CommandState
from shiftbench.plant.failsafe import CommandWatch
from shiftbench.plant.params import PlantParams
from shiftbench.tcu.safety import FaultMemory
from shiftbench.tools.faults.layer import FaultPlan
from shiftbench.tools.running.scenario import Scenario, make_setup
from shiftbench.tools.running.simulation import simulate

P = PlantParams()
DT = 0.016


def test_the_watchdog_holds_the_last_command_then_ramps_to_the_fail_safe_state():
    w = CommandWatch(P.command_hold, P.failsafe_rate, P.P_failsafe, DT, (0.0, 0.0))
    assert w.update((300.0, 80.0)) == (300.0, 80.0) and w.state == CommandState.Fresh
    held = [w.update() for _ in range(round(P.command_hold / DT))]
    assert all(h == (300.0, 80.0) for h in held) and w.state == CommandState.Held
    # the off-going held the larger command: it goes to line pressure P_failsafe, the other exhausts
    step = P.failsafe_rate * DT
    first = w.update()
    assert w.state == CommandState.Ramp and first == pytest.approx((300.0 - step, 80.0 - step))
    n = 0
    while w.state != CommandState.FailSafe:
        w.update()
        n += 1
        assert n < 1000
    assert w.applied == (P.P_failsafe, 0.0) and n + 1 == int(np.ceil(80.0 / step))
    # a valid command ends the outage at once
    assert w.update((10.0, 20.0)) == (10.0, 20.0) and w.state == CommandState.Fresh and w.stale == 0


def test_the_latch_keeps_the_gear_that_carried_the_torque():
    w = CommandWatch(0.0, P.failsafe_rate, P.P_failsafe, DT, (0.0, 0.0))
    w.update((20.0, 380.0))
    for _ in range(100):
        w.update()
    assert w.applied == (0.0, P.P_failsafe) and w.state == CommandState.FailSafe


def test_a_silent_tcu_mid_shift_leaves_the_plant_in_the_fail_safe_state():
    """Every command lost from 1.0 s (the hybrid's speed phase): held for command_hold, then ramped."""
    start = 1.0
    plan = FaultPlan.from_mapping({"silent": {"kind": "drop", "message": "TcuPressureCmd", "p": 1.0, "start": start}})
    r = simulate(make_setup(Scenario(duration=2.0), faults=plan))
    k = int(np.ceil(start / r.loop_time - 1e-9))        # the first cycle whose command is lost
    j = int(np.argmin(r.fresh))                         # the first cycle the plant ran without a valid command
    assert j in (k, k + 1) and r.fresh[:j].all() and not r.fresh[j:].any()
    hold = round(P.command_hold / r.loop_time)
    assert np.all(r.applied[j:j + hold] == r.applied[j - 1])
    assert np.all(np.abs(np.diff(r.applied[j + hold - 1:], axis=0)) <= P.failsafe_rate * r.loop_time + 1e-9)
    assert np.all(np.isfinite(r.truth["w_1"])) and tuple(r.applied[-1]) == (0.0, P.P_failsafe)
    assert r.plant_summary.watchdog.failsafe_cycles > 0 and r.plant_summary.watchdog.outages == 1
    # the on-coming carried the torque: second gear stays locked, no flare
    assert r.truth["lock_2"][-1] > 0.5 and r.truth["lock_1"][-1] < 0.5


def test_the_plant_and_analyze_count_its_outages_alike(tmp_path):
    """Issue 20: a bench's plant said "2 command outages (28 cycles towards or in the fail-safe state)" and
    analyze of its log "0x to the fail-safe state": in first gear the commands are the fail-safe state
    already (P_d1 = P_hold = P_failsafe, P_d2 = 0), so the plant goes from Held to FailSafe without a Ramp
    frame, which was all analyze counted.  Three outages: one within the hold, one in first gear past it,
    one in the speed phase past it (a ramp)."""
    from shiftbench.tools.logs.analysis import fault_summary
    from shiftbench.tools.logs.reading import read_log
    from shiftbench.tools.logs.report import fault_lines
    windows = {"short": (0.05, 0.1), "first_gear": (0.15, 0.4), "speed_phase": (1.2, 1.5)}
    plan = FaultPlan.from_mapping({name: {"kind": "drop", "message": "TcuPressureCmd", "p": 1.0, "start": a,
                                          "stop": b} for name, (a, b) in windows.items()})
    log = tmp_path / "outages.blf"
    r = simulate(make_setup(Scenario(duration=2.4), faults=plan), log=log)
    states = [CommandState(int(s)) for s in read_log(log).messages["PlantCommandState"]["State"]]
    assert CommandState.FailSafe in states and states.count(CommandState.Ramp) == 1   # the first-gear one: none
    # the outages as the cycles the plant ran without a valid command show them
    edges = np.flatnonzero(np.diff(np.concatenate(([1], r.fresh.astype(int), [1]))))
    lengths = edges[1::2] - edges[::2]
    hold = round(P.command_hold / r.loop_time)
    mine = r.plant_summary.watchdog
    assert (mine.outages, mine.to_failsafe) == (3, 2) == (len(lengths), int(np.sum(lengths > hold)))
    assert mine.longest == lengths.max() and mine.failsafe_cycles == np.sum(np.maximum(lengths - hold, 0)) > 0
    summary = fault_summary(read_log(log))
    assert summary["plant_commands"] == {"outages": 3, "longest": mine.longest, "to_failsafe": 2,
                                         "failsafe_cycles": mine.failsafe_cycles}
    # and in the same words
    said = f"{mine.outages} command outages (longest {mine.longest} cycles), 2 to the fail-safe state"
    assert said in r.plant_summary.line() and said in fault_lines("x", summary)[-1]


def test_fault_memory_entries_count_set_heal_and_set_again():
    m = FaultMemory(heal_cycles=3)
    m.update(10, {0x1100}, ())
    assert m.active == [0x1100] and m.changed == [0x1100]
    e = m.entries[0x1100]
    assert (e.first, e.last, e.count) == (10, 10, 1)
    m.update(11, {0x1100}, ())
    assert (e.last, e.count, m.changed) == (11, 1, [])
    for c in (12, 13):
        m.update(c, (), {0x1100})
    assert e.active
    m.update(14, (), {0x1100})
    assert not e.active and m.changed == [0x1100] and m.active == []
    m.update(20, {0x1100}, ())
    assert e.active and e.count == 2 and (e.first, e.last) == (10, 20)
    m.update(21, (), ())       # not judged: neither heals nor fails
    assert e.active and e.passes == 0
