"""``drive``: a car follows a drive cycle, plant, engine controller and TCU in lockstep (docs/drive.md).

The nodes are :func:`.simulation.simulate`'s, on the same in-process buses: the plant with its engine controller
(the map engine) on a gearbox file, the TCU with its shift schedule (every shift type on), and the bench's driver,
:class:`~.driver.CycleDriver` with the :class:`~.driver.PreviewDriver` on the cycle, sending ``BenchDriver`` each
cycle.  The driver's brake pedal works the plant's wheel brakes (``PlantNode.brake_max``: :data:`BRAKE_FORCE` at
the tyres at full pedal).  No shift is requested by the bench: each one is the schedule's.

:class:`DriveResult` holds the run per cycle (time, speed, gear, pedal, brake) and the plant's truth rows;
:func:`drive_report` turns it into the per-drive report (docs/drive.md, "The drive report"): the trace error
against the cycle's tolerance band, the shifts by type with their metrics (docs/metrics.md), shifts per km and
hunting, the clutch energy per element, fuel, the worst shift of each type, supervisor aborts and safe states, and
the TCU's adaptation memory per element at the end (docs/drive.md, "Adaptation over a drive").
"""
from __future__ import annotations

import dataclasses
import math
import re
import os

import numpy as np

from ...dbc.enums import AdaptOutcome
from ...errors import ParameterError, UsageError
from ...params import ParameterSet, param
from ...plant import model as m
from ...plant.truth import TRUTH_DTYPE
from ...tcu.adaptation import nominal_fill_time
from ...tcu.safety import describe_code
from ...tcu.schedule import GearSelector, ShiftSchedule
from ...tcu.signals import ShiftPhase
from ..logs.metrics import shift_metrics
from .canbus import open_log
from .cycles import Cycle, load_cycle, trace_error
from .driver import CycleDriver, PreviewDriver
from ..faults.layer import InProcessFaults
from .lockstep import VirtualBuses, run_lockstep
from .simulation import wire_nodes
from .scenario import Setup, every_element_late

__all__ = ["DriveResult", "DriveParams", "drive", "drive_from_log", "CarSpeed", "drive_report", "adaptation_report",
           "drive_shifts", "drive_launches", "rolling_start", "start_setup", "with_fill_offset", "page_window",
           "report_from_log",
           "SET_BY_THE_DRIVE", "BRAKE_FORCE", "FUEL_DENSITY", "HUNTING_S", "STANDSTILL", "DIP_MIN_ACCEL", "PAGE_MARGIN",
           "WORST"]

#: N, the brakes' force at the tyres at full brake pedal (the driver model's test car, docs/drive.md)
BRAKE_FORCE = 15e3
#: kg/L, petrol (EN 228) at 15 degC, for litres per 100 km
FUEL_DENSITY = 0.745
#: m/s: a cycle starting slower starts from standstill (the plant's slowest rolling start)
STANDSTILL = 0.5
#: m/s^2: the dip ratio min a / a_post of a power-on upshift (docs/metrics.md) is judged from this acceleration
#: after it on (an upshift into cruise, a_post near 0, has a ratio without meaning: docs/drive.md)
DIP_MIN_ACCEL = 0.2
#: s: a shift that undoes the one before it within this time is hunting
HUNTING_S = 3.0
#: s: a worst shift's detail page shows its shift from this long before t_cmd to this long after t_lock
#: (the metrics' windows: a_pre 0.2 s before t_cmd, a_post and the lock-up shock up to 0.4 s after t_lock)
PAGE_MARGIN = (0.5, 0.6)


@dataclasses.dataclass
class DriveResult:
    cycle: Cycle                 # the cycle driven (its window, from 0)
    setup: Setup
    t: np.ndarray                # s, each plant cycle's end
    v: np.ndarray                # m/s, the car's speed then
    gear: np.ndarray             # the TCU's gear each cycle
    target: np.ndarray           # the gear it is shifting to (= gear when no shift is under way)
    phase: np.ndarray            # the TCU's shift phase each cycle
    launching: np.ndarray        # the TCU's launch control slips first gear's element (tcu/launch.py) each cycle
    pedal: np.ndarray            # the driver's pedal and brake each cycle (0 .. 1)
    brake: np.ndarray
    truth: np.ndarray            # the plant's truth rows, every sample
    fuel_kg: float               # the fuel the engine burnt
    plant_summary: object        # the nodes' summaries (None: a drive read from its log)
    tcu_summary: object
    log: str | None
    loop_time: float
    safe_states: int = 0         # cycles the TCU reported a safe state
    faults: dict = dataclasses.field(default_factory=dict)   # the TCU's fault memory: code -> occurrences
    adaptation: object = None    # the TCU's Adaptation as the drive left it (tcu/adaptation.py)
    adapt_events: list = dataclasses.field(default_factory=list)   # each shift it evaluated: t, element, outcome, fill


def rolling_start(cycle: Cycle, schedule: ShiftSchedule, gearbox, wheel_radius: float,
                  driver: PreviewDriver | None = None) -> tuple:
    """(speed m/s, gear, pedal) a drive of ``cycle`` starts with: the cycle's speed at its time 0, the pedal the
    driver model asks for there (a copy of ``driver``, default :class:`PreviewDriver`), and the gear the schedule
    holds at that speed and pedal -- so that the start is quasi-steady where the drive goes on; below
    :data:`STANDSTILL`, at rest in first with the pedal released (the launch control's start)."""
    model = dataclasses.replace(driver) if driver is not None else PreviewDriver(cycle)
    speed = float(cycle.speed_at(0.0))
    if speed < STANDSTILL:   # within the trace's tolerance of rest: a start from standstill in first
        return 0.0, 1, 0.0
    pedal, _ = model.step(0.0, speed, 0.0)
    w_2 = speed / (wheel_radius * gearbox.final_drive)
    return speed, GearSelector(schedule, gearbox.ratios).scheduled_gear(w_2, pedal), pedal


#: the Scenario keys a drive sets itself from its cycle (start speed, gear and pedal, duration) or leaves unused
#: (a single shift's request, series and tip-in): a drive sweep refuses them as axes or keys
SET_BY_THE_DRIVE = ("speed", "shift", "pedal", "duration", "t_shift", "shifts", "tip_in", "tip_in_time")


@dataclasses.dataclass(frozen=True)
class DriveParams(ParameterSet):
    """What a drive of a drive sweep drives, and the calibrations of the TCU's it varies beyond ``[tcu]``
    (table ``[drive]`` of a sweep SPEC, axes ``drive.KEY``; docs/drive.md, "Drive sweeps")."""

    cycle: str = param("", check=None, doc="the drive cycle: a shipped name (wltc3b, udds, ...) or a CSV file (a "
                       "drive sweep must name one)")
    start: float = param(0.0, "s", "nonnegative", "drive the cycle from this time (as drive --from)", hi=100000)
    end: float = param(None, "s", "positive", "... to this time (unset: its end; as drive --to)", kind=float,
                       hi=100000)
    schedule: str = param("six-speed", check=None, doc="the TCU's shift schedule: a shipped name or a TOML file")
    line_scale: float = param(1.0, "-", "positive", "every up and down shift line's output speed times this "
                              "(above 1: each shift later, at a higher engine speed; below 1: earlier)", lo=0.5, hi=2)
    down_scale: float = param(1.0, "-", "positive", "the downshift lines times this on top (below 1: wider "
                              "hysteresis; a down line that reaches its up line is refused)", lo=0.5, hi=1.5)
    fill_time_offset: float = param(0.0, "s", "finite", "added to the TCU's calibrated fill time of every element "
                                    "(its gearbox belief), the plant's true fill times unchanged: every shift's "
                                    "fill-time error is minus this", lo=-1, hi=1)

    TOML_TABLE = "drive"

    def check(self):
        if self.end is not None and not self.end > self.start:
            raise ParameterError(f"DriveParams.end = {self.end:g} s must lie after start = {self.start:g} s")


def start_setup(setup_of, cycle: Cycle, schedule: ShiftSchedule) -> Setup:
    """The :class:`Setup` of a drive of ``cycle``: ``setup_of(**start)`` (the run's own sets, a Setup) started
    rolling where the cycle starts (:func:`rolling_start`: its speed, gear, pedal), for the cycle's duration,
    every element of the plant's gearbox filling the scenario's ``fill_time_error`` late
    (:func:`.scenario.every_element_late`).  A schedule for another number of gears than the gearbox's is refused."""
    probe = setup_of()   # the files' plant and gearbox, for the start
    box = probe.plant_gearbox()
    if schedule.gears != box.top:
        raise UsageError(f"schedule {schedule.source}: a schedule for {schedule.gears} gears, gearbox "
                         f"{box.name} has {box.top}")
    speed, gear, pedal = rolling_start(cycle, schedule, box, probe.plant.h_f)
    shift = f"{gear}-{gear + 1}" if gear < box.top else f"{gear}-{gear - 1}"
    return every_element_late(setup_of(speed=speed, shift=shift, pedal=round(pedal, 6), duration=cycle.duration,
                                       t_shift=0.0))


def with_fill_offset(setup: Setup, offset: float) -> Setup:
    """``setup`` with ``offset`` (s) added to every element's fill time in the TCU's gearbox belief, the plant's
    unchanged (the TCU's fill-time calibration off by ``offset``); a fill time below 0 is refused."""
    if offset == 0.0:
        return setup
    if setup.belief is None:
        raise ParameterError("drive.fill_time_offset needs a gearbox file (the TCU's fill times are its elements')")
    elements = []
    for el in setup.belief.elements:
        if el.fill_time + offset < 0:
            raise ParameterError(f"drive.fill_time_offset = {offset:+g} s makes the TCU's fill time of element "
                                 f"{el.name} negative (its fill time {el.fill_time:g} s)")
        elements.append(el.replace(fill_time=el.fill_time + offset))
    return dataclasses.replace(setup, belief=setup.belief.replace(elements=tuple(elements)))


def drive(cycle: Cycle, setup: Setup, schedule: ShiftSchedule, log: str | os.PathLike | None = None,
          progress=None, secoc_key: bytes | None = None, driver: PreviewDriver | None = None,
          say=lambda *_: None, adaptation=None) -> DriveResult:
    """Drive ``cycle`` (from its time 0 to its end) with ``setup`` (a gearbox file and the map engine; its
    scenario's speed and shift give the start speed and gear, see :func:`rolling_start`) and the TCU's ``schedule``.

    Writes the CAN log to ``log`` when given (any python-can format; stopped and readable whatever ends the run,
    Ctrl-C included).  ``driver``: the driver model (default: :class:`PreviewDriver` on ``cycle``); ``say``: gets
    each line the TCU logs (a refused or aborted shift, a safe state).  ``adaptation``: the TCU's
    :class:`~shiftbench.tcu.adaptation.Adaptation` (default: off, from the calibration), which every shift of the
    drive is evaluated by -- the drive's real shifts, one after the other, no test-cell reset between them.
    """
    from ...dbc.spec import contract
    sc = setup.scenario
    if setup.gearbox is None or not setup.engine.is_map:
        raise ParameterError("a drive needs a gearbox file and the map engine (--gearbox six-speed): the thesis's "
                             "two-speed test cell has no shift schedule and no pedal")
    if setup.secoc.enabled and secoc_key is None:
        raise UsageError("SecOC is on: give the key (--secoc-key FILE or --secoc-key-env NAME)")
    c = contract()
    dt = sc.loop_time or c.loop_time
    cycles = int(math.floor(cycle.duration / dt + 1e-9))
    model = driver or PreviewDriver(cycle)
    files = setup.read_files()
    logger = open_log(log) if log is not None else None
    try:
        with VirtualBuses("drive") as buses:
            plant, tcu, bench = wire_nodes(setup, buses, logger, secoc_key, InProcessFaults(None, c, dt), files,
                                           plant_options={"brake_max": BRAKE_FORCE * setup.plant.h_f},
                                           tcu_options={"log": say, "schedule": schedule, "launch": True,
                                                        **({"adaptation": adaptation} if adaptation is not None else {})})
            bench.describe("BenchProvenance", {**setup.provenance(), "cycle": cycle.name,
                                               "cycle_duration": cycle.duration})
            car = CycleDriver(bench, lambda: plant.cycle, model, lambda: float(plant.state.y[m.Y_V]), dt)
            rows = [plant.last_truth.tobytes()]
            record_v, gears, targets, phases, launching, pedals, brakes = [], [], [], [], [], [], []
            safe, events = [0], []

            def record():
                adapt = tcu.adaptation
                if sum(adapt.tally.values()) > len(events):   # a shift ended this cycle: the adaptation's verdict
                    events.append({"t": (len(record_v) + 1) * dt, "element": adapt.element,
                                   "outcome": adapt.outcome.name.lower(), "fill_time_detected": adapt.estimate.fill_time})
                record_v.append(float(plant.state.y[m.Y_V]))
                status = tcu.last[2] if tcu.last is not None else None
                gears.append(status.gear if status else sc.gears[0])
                targets.append(status.target_gear if status else sc.gears[0])
                phases.append(int(status.phase) if status else 0)
                launching.append(tcu.strategy.launching)
                safe[0] += bool(status and status.safe_state)
                pedals.append(car.pedal_brake[0])
                brakes.append(car.pedal_brake[1])
                rows.append(plant.last_truth.tobytes())

            plant_summary = run_lockstep(plant, [car, tcu], cycles, record, progress)
            truth = np.frombuffer(bytearray(b"".join(rows)), dtype=TRUTH_DTYPE)
            fuel = plant.ecm.fuel
    finally:
        if logger is not None:
            logger.stop()
    n = len(record_v)
    tcu_summary = tcu.finish()
    return DriveResult(cycle, setup, (np.arange(n) + 1) * dt, np.array(record_v), np.array(gears), np.array(targets),
                       np.array(phases), np.array(launching, dtype=bool),
                       np.array(pedals), np.array(brakes), truth, fuel, plant_summary, tcu_summary,
                       None if log is None else os.fspath(log), dt, safe[0],
                       {code: entry[0] for code, entry in tcu_summary.faults.items()}, tcu.adaptation, events)


def drive_from_log(decoded, cycle: Cycle, setup: Setup, log: str | os.PathLike | None = None) -> DriveResult:
    """The :class:`DriveResult` of a drive of ``cycle`` with ``setup`` from its decoded CAN log (a bench of
    processes' recording, or :func:`drive`'s log), so that :func:`drive_report` judges it as it judges a drive run
    here.  Per plant cycle k of the drive (t = (k + 1) loop time, the cycle's end): the car's speed of the truth
    then, the gear, target and phase of the TCU's status answering cycle k, the driver's pedal and brake of the
    ``BenchDriver`` frame holding at k, each the last before where a cycle is missing (real time).  Whether the launch control
    held first gear's element is what its command shows: in first gear on the pair (1, 2) with no shift under way,
    ``P_d1`` below ``P_hold`` (the strategy holds a locked element at ``P_hold``; a launch saturated at ``P_hold``
    would read as locked for those cycles).  Fuel: the last ``TruthFuel``; the fault memory: ``TcuFaultMemory``;
    safe states: the status's ``SafeState``."""
    from ...errors import LogError
    from ...dbc.counters import unwrap
    need = [name for name in ("TcuStatus", "TcuPressureCmd", "BenchDriver", "TruthFuel")
            if name not in decoded.messages]
    if decoded.truth is None or need:
        raise LogError(f"a drive's report needs the truth and the TCU's, the driver's and the fuel frames: the log has "
                       f"no {', '.join(need) or 'truth frames'}")
    dt = decoded.loop_time
    status, command = decoded.messages["TcuStatus"], decoded.messages["TcuPressureCmd"]
    # the plant's cycles of the drive (a bench's TCU also answers the frames the plant sends after its last)
    k = np.arange(min(int(round(float(status["_t"].max()) / dt)) + 1, int(math.floor(cycle.duration / dt + 1e-9))))

    def held(cols, at, name, before):
        """``cols[name]`` of the frame holding at each cycle k (its cycle ``at``, s or cycles), ``before`` before
        the first."""
        order = np.argsort(at, kind="stable")
        i = np.searchsorted(np.asarray(at)[order], k + 1e-6, side="right") - 1
        values = np.asarray(cols[name], dtype=float)[order]
        return np.where(i >= 0, values[np.maximum(i, 0)], before)

    on_cycle = status["_t"] / dt
    gear0 = setup.scenario.gears[0]
    gear = held(status, on_cycle, "Gear", gear0).astype(int)
    target = held(status, on_cycle, "TargetGear", gear0).astype(int)
    phase = held(status, on_cycle, "ShiftPhase", 0).astype(int)
    safe = held(status, on_cycle, "SafeState", 0)
    # first gear's element holds at pair 1's P_hold (its element's, Calibration.for_pair)
    P_hold = setup.pair_calibration(1).P_hold
    P_d1 = held(command, command["_t"] / dt, "P_d1", P_hold)
    pair = held(command, command["_t"] / dt, "ActivePair", 0)
    launching = (pair == 1) & (gear == 1) & np.isin(phase, [int(ShiftPhase.IDLE), int(ShiftPhase.DONE)]) & \
        (P_d1 < P_hold - 0.05)   # P_d1's step on the bus: 197.625 kPa logs as 197.6
    driver = decoded.messages["BenchDriver"]
    at = unwrap(np.asarray(driver["AtCycle"]).astype(np.int64))
    pedal, brake = held(driver, at, "Pedal", setup.scenario.pedal), held(driver, at, "Brake", 0.0)
    t = (k + 1) * dt
    truth = decoded.truth
    v = np.interp(t, truth["t"], truth["V"])
    faults = {}
    memory = decoded.messages.get("TcuFaultMemory")
    if memory is not None:
        for code, count in zip(memory["Code"].astype(int), memory["Count"].astype(int)):
            faults[int(code)] = max(faults.get(int(code), 0), int(count))
    fuel = float(decoded.messages["TruthFuel"]["m_fuel"][-1]) / 1e3   # g -> kg
    return DriveResult(cycle, setup, t, v, gear, target, phase, launching, pedal, brake, truth, fuel, None, None,
                       None if log is None else os.fspath(log), dt, int(np.count_nonzero(safe)), faults)


class CarSpeed:
    """The vehicle speed a bench's driver sees on a bench of processes: ``TruthSpeeds2.V`` (m/s) of the newest
    truth frame the bench has recorded (the car's own speed, as a driver sees the road; not a signal the TCU or
    the engine controller uses).  :meth:`see` takes each recorded frame; calling it gives the speed."""

    def __init__(self, contract, speed: float = 0.0):
        spec = contract.spec("TruthSpeeds2")
        self._id, self._message, self._length = spec.frame_id, spec.message, spec.length
        self.speed = speed

    def see(self, msg):
        if msg.arbitration_id == self._id and not msg.is_extended_id and len(msg.data) == self._length:
            self.speed = float(self._message.decode(bytes(msg.data), decode_choices=False)["V"])

    def __call__(self) -> float:
        return self.speed


def _shift_type(up: bool, powered: bool) -> str:
    return f"{'power-on' if powered else 'coast'}-{'up' if up else 'down'}"


def drive_shifts(result: DriveResult) -> list:
    """Each shift of a drive: the TCU's phase leaving rest (``t_cmd``), its gears (from, to), type, outcome and
    metrics (docs/metrics.md, on the truth of the pair it ran on, up to ``t_end``: the next shift or the launch
    control's opening of first gear's element at a stop, whichever comes first; None: the drive's end), the slot
    energies booked on the elements by name, and the adaptation's verdict on it (its on-coming element, the
    outcome, the fill time it detected)."""
    box = result.setup.plant_gearbox()
    ph = result.phase
    rest = np.isin(ph, [int(ShiftPhase.IDLE), int(ShiftPhase.DONE), int(ShiftPhase.FAULT)])
    rest = np.concatenate([[True], rest])   # the start is at rest: a shift from the first cycle on counts
    starts = list(np.flatnonzero(rest[:-1] & ~rest[1:]))
    out = []
    for j, i in enumerate(starts):
        end = starts[j + 1] if j + 1 < len(starts) else len(ph)
        before = int(result.gear[i - 1]) if i else int(result.setup.scenario.gears[0])
        # the gear it came to rest in (a stop's launch-ready takes second to first after it with no shift)
        settled = np.flatnonzero(rest[i + 1:end + 1])
        after = int(result.gear[i + settled[0] if settled.size else end - 1])
        faulted = bool(np.any(ph[i:end] == int(ShiftPhase.FAULT)))
        target = int(result.target[i])
        if target == before:   # a phase without a gear to go to (none is known): not a shift
            continue
        t_cmd = float(result.t[i - 1]) if i else 0.0
        t_end = float(result.t[end - 1]) if j + 1 < len(starts) else None
        opens = np.flatnonzero(result.launching[i:end])   # the launch control opening first gear's element ends it
        if opens.size:
            t_end = float(result.t[i + opens[0] - 1])
        up = target > before
        low = min(before, target)
        off, on = box.pair(low)
        metrics = shift_metrics(result.truth, t_cmd, box.ratio(low), box.ratio(low + 1), t_end)
        energies = {off: metrics.get("clutch_energy_1_j"), on: metrics.get("clutch_energy_2_j")}
        t_next = float(result.t[end - 1]) if j + 1 < len(starts) else math.inf
        verdict = next((e for e in result.adapt_events if t_cmd < e["t"] <= t_next), {})
        kind = metrics.get("shift_type")   # power-on or coast as docs/metrics.md says; without one the pedal's
        powered = kind.startswith("power-on") if kind else float(result.pedal[i]) > 0
        out.append({"t_cmd": t_cmd, "t_end": t_end, "from": before, "to": target, "type": _shift_type(up, powered),
                    "outcome": "fault" if faulted else "done" if after == target else
                    "cut" if end == len(ph) and not rest[-1] else "unfinished",   # cut: by the drive's end
                    "energy_j": {k: v for k, v in energies.items() if v is not None},
                    "adapt_element": verdict.get("element"), "adapt_outcome": verdict.get("outcome"),
                    "fill_time_detected": verdict.get("fill_time_detected"), **metrics})
    return out


def drive_launches(result: DriveResult) -> list:
    """Each opening of first gear's element by the TCU's launch control (held open or slipping, tcu/launch.py,
    until it locks): its start and end (s), the speed reached (m/s), the clutch energy (J) booked on that element
    (slot 1 of pair 1), whether it ``locked`` (not: the drive ended standing, or slipping) and whether the car
    stood during it (``from_rest``: below :data:`STANDSTILL`).  A launch is one from rest that locked: an opening
    on the move (a rolling start in first below the element's opening speed) slips and locks again without the
    car having stopped."""
    box = result.setup.plant_gearbox()
    on = np.concatenate([[False], result.launching, [False]]).astype(int)
    edges = np.diff(on)
    t, E = result.truth["t"], result.truth["E_clutch_1"]
    out = []
    for i, j in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        t0, t1 = (float(result.t[i - 1]) if i else 0.0), float(result.t[j - 1])
        out.append({"t_start": t0, "t_end": t1, "speed_end": float(result.v[j - 1]), "element": box.pair(1)[0],
                    "energy_j": float(np.interp(t1, t, E) - np.interp(t0, t, E)),
                    "locked": bool(j < len(result.launching)),
                    "from_rest": bool(result.v[i:j].min() < STANDSTILL)})
    return out


def _hunting(shifts) -> int:
    """Shifts that undo the one before within :data:`HUNTING_S`."""
    return sum(1 for a, b in zip(shifts, shifts[1:])
               if (b["from"], b["to"]) == (a["to"], a["from"]) and b["t_cmd"] - a["t_cmd"] <= HUNTING_S)


#: per shift type: (metric, worse when 'max' or 'min') of its worst shift
WORST = {"power-on-up": ("torque_phase_dip_ratio", "min"), "power-on-down": ("sync_error_rpm", "max"),
         "coast-up": ("peak_jerk", "max"), "coast-down": ("sync_error_rpm", "max")}


def _judged(shift: dict, metric: str):
    """The shift's ``metric`` where it means something (None: not measured, NaN, or a dip ratio whose a_post is
    below :data:`DIP_MIN_ACCEL`)."""
    value = shift.get(metric)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    if metric == "torque_phase_dip_ratio" and (shift.get("a_post") or 0.0) < DIP_MIN_ACCEL:
        return None
    return value


def adaptation_report(adaptation) -> dict:
    """The TCU's adaptation memory at the end of a drive, per element (docs/drive.md): the fill time it fills for
    next (s), its calibrated one and the offset between them, the friction factor, the learning events of this
    drive (``learned``) and of the memory in all (``shifts``, a file's included), and the other verdicts on the
    shifts onto it (``outcomes``: implausible, missed, frozen, aborted)."""
    names = sorted({*adaptation.memory, *(name for name, _ in adaptation.tally)})
    elements = {}
    for name in names:
        cell, nominal = adaptation.cell(name), nominal_fill_time(adaptation.cal, adaptation.gearbox, name)
        outcomes = {o.name.lower(): n for (el, o), n in sorted(adaptation.tally.items(), key=lambda x: x[0][1])
                    if el == name and o != AdaptOutcome.LEARNED}
        elements[name] = {"fill_time_s": round(cell.fill_time, 6), "calibrated_s": round(nominal, 6),
                          "offset_s": round(cell.fill_time - nominal, 6), "friction": round(cell.friction, 4),
                          "learned": adaptation.tally[name, AdaptOutcome.LEARNED], "shifts": cell.shifts,
                          "outcomes": outcomes}
    return {"enabled": adaptation.enabled, "file": adaptation.path, "refused": adaptation.note, "elements": elements}


#: a cycle window's name (:meth:`.cycles.Cycle.window`): ``wltc3b[60-200s]``
_WINDOW = re.compile(r"(?P<cycle>.+)\[(?P<start>[^-\]]+)-(?P<end>[^\]]+)s\]")


def report_from_log(decoded, cycle_file=None) -> tuple | None:
    """The per-drive report of a drive's decoded CAN log (``shiftbench drive`` or ``drive --bench`` wrote it), as
    ``drive`` gives it: the cycle (and its window) and the scenario from the log's ``BenchProvenance``, rebuilt
    with :func:`drive_from_log`; the shipped calibration (a run's own calibration file is not in its log: its
    P_hold would set where the launch control's opening is read from the commands).  ``cycle_file``: the CSV of a
    user's cycle, whose name is all the log keeps.  Returns (the report, the gearbox's name), or None: the log is
    not a drive's (no cycle in its provenance)."""
    from .scenario import load_setup
    docs = decoded.provenance.get("bench") or []
    doc = next((d for d in reversed(docs) if "cycle" in d), None)
    if doc is None:
        return None
    window = _WINDOW.fullmatch(doc["cycle"])
    name = window["cycle"] if window else doc["cycle"]
    try:
        cycle = load_cycle(cycle_file or name)
        if window:
            cycle = cycle.window(float(window["start"]), float(window["end"]))
    except ParameterError as exc:
        raise ParameterError(f"a drive of cycle {name!r}: {exc} (a cycle of your own: give its CSV)") from None
    scenario = {k: v for k, v in doc["scenario"].items() if v is not None}
    setup = load_setup(**scenario)
    return drive_report(drive_from_log(decoded, cycle, setup)), setup.plant_gearbox().name


def page_window(shift: dict, t_last: float) -> list:
    """[t0, t1] (s) of a measured shift's detail page: :data:`PAGE_MARGIN` around t_cmd .. t_lock, within the
    drive (0 .. ``t_last``) and up to the shift's ``t_end`` (what follows is another shift's or a launch's)."""
    end = min(t_last, shift["t_lock"] + PAGE_MARGIN[1], shift["t_end"] if shift["t_end"] is not None else t_last)
    return [round(max(0.0, shift["t_cmd"] - PAGE_MARGIN[0]), 3), round(end, 3)]


def drive_report(result: DriveResult, shifts: list | None = None) -> dict:
    """The per-drive report (docs/drive.md): trace error, shifts by type, busyness, launches, energy, fuel, worst
    shifts."""
    shifts = drive_shifts(result) if shifts is None else shifts
    launches = drive_launches(result)
    trace = trace_error(result.cycle, result.t, result.v)
    distance = float(np.sum(result.v) * result.loop_time)   # m, as the car drove it
    by_type, energy, worst = {}, {}, {}
    for launch in launches:
        energy[launch["element"]] = energy.get(launch["element"], 0.0) + launch["energy_j"]
    for s in shifts:
        by_type[s["type"]] = by_type.get(s["type"], 0) + 1
        for name, e in s["energy_j"].items():
            energy[name] = energy.get(name, 0.0) + e
        metric, sense = WORST[s["type"]]
        value = _judged(s, metric)
        if value is None:
            continue
        best = worst.get(s["type"])
        if best is None or (value < best[metric] if sense == "min" else value > best[metric]):
            worst[s["type"]] = {"t_cmd": s["t_cmd"], "from": s["from"], "to": s["to"], metric: value,
                                "window": page_window(s, float(result.t[-1]))}
    dips = [v for s in shifts if s["type"] == "power-on-up" and (v := _judged(s, "torque_phase_dip_ratio")) is not None]
    syncs = [v for s in shifts if s["type"].endswith("down") and (v := _judged(s, "sync_error_rpm")) is not None]
    km = distance / 1e3
    return {
        "cycle": result.cycle.name, "duration_s": round(float(result.t[-1]), 3) if len(result.t) else 0.0,
        "distance_km": round(km, 4), "cycle_distance_km": round(result.cycle.distance / 1e3, 4),
        "trace": {"rms_kmh": round(trace.rms * 3.6, 3), "outside_s": round(trace.outside, 3),
                  "worst_kmh": round(trace.worst * 3.6, 3)},
        "shifts": len(shifts), "shifts_by_type": by_type,
        "shifts_per_km": round(len(shifts) / km, 3) if km > 0 else None, "hunting": _hunting(shifts),
        "launches": sum(x["locked"] and x["from_rest"] for x in launches),
        "launch_energy_j": round(sum(x["energy_j"] for x in launches), 1),
        "aborted": sum(s["outcome"] == "fault" for s in shifts),
        "unfinished": sum(s["outcome"] == "unfinished" for s in shifts),
        "cut_by_the_end": sum(s["outcome"] == "cut" for s in shifts),
        "safe_state_cycles": result.safe_states,
        "fault_memory": {f"0x{code:04X}": {"what": describe_code(code), "count": count}
                         for code, count in sorted(result.faults.items())},
        "clutch_energy_j": {k: round(v, 1) for k, v in sorted(energy.items())},
        "fuel_kg": round(result.fuel_kg, 5),
        "fuel_l_per_100km": round(result.fuel_kg / FUEL_DENSITY / km * 100, 3) if km > 0 else None,
        "worst_dip": round(min(dips), 3) if dips else None,
        "worst_sync_error_rpm": round(max(syncs), 1) if syncs else None,
        "worst_shift": worst,
        "adaptation": adaptation_report(result.adaptation) if result.adaptation is not None else None,
    }
