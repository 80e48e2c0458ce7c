"""A series of shifts in one CAN session (``shiftbench series``): N shifts (the thesis's 1-2 upshift, or any
single-step shift of a gearbox file, ``--shift``), the TCU keeping its memory.

Schedule (:func:`schedule`; Scenario ``shifts`` N, ``duration`` D, ``t_shift``):
shift n (0 is the first) has the plant cycles [n K, (n + 1) K), K = round(D / dt).
For n >= 1 a ``BenchReset`` at cycle n K with ShiftIndex n puts the plant back in
quasi-steady first gear at the scenario's speed with the truth of shift n
(``PlantParams.for_shift``: a drifting or listed fill time and friction) and
restarts the TCU's shift state; then ``BenchShiftRequest`` n + 1 asks for the
upshift at cycle n K + round(t_shift / dt).  The TCU holds one pending request,
so the bench sends shift n's reset and request once the plant has passed the
cycle of request n - 1 (:class:`Scheduler`): in lockstep that is deterministic,
and in real time it is D - t_shift ahead of the reset.

Rows (:func:`series_rows`, one per shift, whether it ran in-process or came from
a log): the metrics of docs/metrics.md (``shift_metrics`` up to the next reset),
what the TCU reported on ``TcuAdaptation`` (the fill time the shift ran with, the
fill time it detected, the learned values after it, the outcome), the plant's true
fill time and friction of that shift (a gearbox file's: its on-coming element's), and the fill end the on-coming's
pressure sensor shows (the first cycle it reads above zero after reading zero: the TCU's learning law does not
use it; it is the comparison).
"""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from ...dbc.counters import Unwrapper
from ...dbc.enums import AdaptOutcome, ShiftPhase
from ...dbc.spec import contract
from ...plant.node import CONSUMES as PLANT_CONSUMES
from ...port import Port
from ...tcu.adaptation import Adaptation
from ...tcu.node import consumed_frames
from ..faults.layer import InProcessFaults
from .canbus import open_log
from .driver import ConstantDriver
from .lockstep import VirtualBuses, run_lockstep
from ..logs.metrics import METRIC_NAMES, find_shifts, shift_metrics
from .scenario import RunFiles, Setup, oncoming_element
from .simulation import send_shift_request

__all__ = ["Event", "schedule", "Scheduler", "PlantCycles", "send_event", "SeriesResult", "run_series", "series_rows",
           "rows_from_log", "series_plot", "series_figure", "ROW_KEYS", "ADAPT_SIGNALS"]

#: the TcuAdaptation signals a row reports
ADAPT_SIGNALS = ("LearnedFillTime", "DetectedFillTime", "LearnedFriction", "ShiftsLearned", "AdaptOutcome")
#: the keys of a row, after those of the metrics
ROW_KEYS = ("shift", "complete", "reason", *METRIC_NAMES, "fill_time_true", "friction_true", "fill_time_used",
            "fill_time_detected", "fill_time_pressure", "fill_time_learned", "friction_learned", "outcome")


@dataclasses.dataclass(frozen=True)
class Event:
    """One frame of the bench's schedule: ``kind`` 'reset' or 'request' at plant cycle ``at_cycle`` for shift ``shift``
    (a request: to ``gear``)."""

    kind: str
    at_cycle: int
    shift: int
    gear: int = 2


def schedule(scenario, contract) -> list[Event]:
    """The events of a series (module docstring), in the order they take effect."""
    _, _, K, k_shift = scenario.timing(contract)
    events = []
    for n in range(scenario.shifts):
        if n:
            events.append(Event("reset", n * K, n))
        events.append(Event("request", n * K + k_shift, n, scenario.gears[1]))
    return events


class Scheduler:
    """Hands out the events of a schedule as the plant's cycles pass (:meth:`due`).

    The first shift's events are due at once; shift n's once a plant cycle after request n - 1 has been
    seen (the TCU answered that cycle, so it has taken the request and its one request slot is free).
    """

    def __init__(self, events):
        self.events = list(events)
        self._next = 0
        self._after = -math.inf   # cycle of the last request handed out

    def due(self, plant_cycle: int) -> list[Event]:
        """Events to send now that ``plant_cycle`` (unwrapped) is the newest plant cycle seen."""
        out = []
        while self._next < len(self.events) and plant_cycle > self._after:
            event = self.events[self._next]
            out.append(event)
            self._next += 1
            if event.kind == "request":
                self._after = event.at_cycle
        return out

    @property
    def done(self) -> bool:
        return self._next == len(self.events)


class PlantCycles:
    """The newest plant cycle (unwrapped) seen on a bus, from ``PlantPressures`` (sent in every sensor kind)."""

    def __init__(self, contract):
        spec = contract.spec("PlantPressures")
        self._id, self._message, self._length = spec.frame_id, spec.message, spec.length
        self._cycles = Unwrapper(16)
        self.newest = -1

    def see(self, msg):
        """Take one received python-can message; its plant cycle (unwrapped), or None for other frames and
        broken ones."""
        if msg.arbitration_id != self._id or msg.is_extended_id or len(msg.data) != self._length:
            return None
        cycle = self._cycles.update(int(self._message.decode(bytes(msg.data), decode_choices=False)["PlantCycle"]))
        self.newest = max(self.newest, cycle)
        return cycle


def send_event(port: Port, event: Event):
    """Send an event's frame: the request counter is the shift number, the reset counter the shift index."""
    if event.kind == "request":
        send_shift_request(port, event.at_cycle % 65536, (event.shift + 1) % 256, event.gear)
    else:
        port.sender.counters["BenchReset"] = event.shift % 15
        port.send("BenchReset", {"ResetCounter": event.shift % 256, "AtCycle": event.at_cycle % 65536,
                                 "ShiftIndex": event.shift})


@dataclasses.dataclass
class SeriesResult:
    setup: Setup
    rows: list                   # one dict per shift (ROW_KEYS)
    adaptation: Adaptation       # the TCU's, as it ended (its memory is what a clean stop writes)
    plant_summary: object
    tcu_summary: object
    log: str | None


def run_series(setup: Setup, adaptation: Adaptation | None = None, log=None, progress=None,
               files: RunFiles | None = None) -> SeriesResult:
    """Run a series in lockstep over python-can's virtual bus (as ``simulate`` runs one shift), with the
    setup's faults injected as ``simulate`` does.

    ``adaptation``: the TCU's (default: from ``setup.scenario.adapt``, starting from the calibration);
    ``files``: what :meth:`~.scenario.Setup.read_files` read (default: read here, before the log is opened).
    """
    sc, cal = setup.scenario, setup.calibration
    for n in range(sc.shifts):   # every shift's truth is valid before anything runs
        setup.plant.for_shift(n)
    c = contract()
    dt = sc.timing(c)[0]
    files = files or setup.read_files()
    logger = open_log(log) if log is not None else None
    faults = InProcessFaults(setup.faults, c, dt, tap=logger)
    try:
        with VirtualBuses("series") as buses:
            truth_out = buses.bus("truth")
            truth_in = buses.bus("truth") if sc.estimator == "true" else None
            plant = setup.plant_node(Port(faults.attach(buses.bus(), "PLANT"), PLANT_CONSUMES, truth_bus=truth_out,
                                          tap=logger))
            adaptation = adaptation or Adaptation(cal, dt, sc.adapt, gearbox=setup.belief)
            tcu = setup.tcu_node(Port(faults.attach(buses.bus(), "TCU"), consumed_frames(sc.estimator), tap=logger),
                                 files=files, truth_source=truth_in, adaptation=adaptation)
            faults.add_intruder(buses.bus, files.replay)
            events = schedule(sc, c)
            scheduler = Scheduler(events)

            def send(due, provenance=False):
                # a bench attachment per send: an idle one would queue every frame of the run
                bus = buses.bus()
                bench = Port(faults.attach(bus, "BENCH"), (), tap=logger)
                if provenance:
                    bench.describe("BenchProvenance", setup.provenance())
                for event in due:
                    send_event(bench, event)
                buses.close(bus)

            send(scheduler.due(0), provenance=True)
            truth, tcu_rows = [plant.last_truth], []
            down = sc.gears[1] < sc.gears[0]   # the on-coming is the low gear's element: its pressure is P_c1

            def record():
                if tcu.last is not None:   # the TCU has run a cycle (faults may have dropped its first frames)
                    meas, _, status = tcu.last
                    tcu_rows.append((meas.t, int(status.phase), meas.P_c1 if down else meas.P_c2,
                                     *(tcu.adaptation.signals()[name] for name in ADAPT_SIGNALS)))
                truth.append(plant.last_truth)
                due = scheduler.due(plant.cycle)
                if due:
                    send(due)

            cycles = sc.timing(c)[2] * sc.shifts
            # the driver's attachment hears nothing (an empty receive filter): it only sends
            driver = ConstantDriver(Port(faults.attach(buses.bus(consumes=()), "BENCH"), (), tap=logger),
                                    lambda: plant.cycle, pedal=sc.pedal)
            plant_summary = run_lockstep(plant, [driver, *faults.controllers(tcu)], cycles, record, progress)
    finally:
        faults.shutdown()
        if logger is not None:
            logger.stop()
    columns = np.array(tcu_rows, dtype=float).T
    tcu_cols = {"t": columns[0], "ShiftPhase": columns[1], "PressureOn": columns[2],
                **dict(zip(ADAPT_SIGNALS, columns[3:]))}
    resets = [(e.at_cycle * dt, e.shift) for e in events if e.kind == "reset"]
    oncoming = None
    if setup.gearbox is not None:   # the file's on-coming element: its true fill time and mu over the belief's
        name = oncoming_element(setup.gearbox, *sc.gears)
        true, believed = setup.gearbox.element(name), setup.belief.element(name)
        oncoming = (true.fill_time, true.mu_static / believed.mu_static)
    rows = series_rows(np.concatenate(truth), tcu_cols, resets, setup.plant, cal, dt * sc.timing(c)[2] * sc.shifts,
                       setup.shift_ratios() if setup.gearbox is not None else None, oncoming)
    return SeriesResult(setup, rows, adaptation, plant_summary, tcu.finish(), None if log is None else os.fspath(log))


def series_rows(truth, tcu, resets, plant, calibration, t_end, ratios=None, oncoming=None) -> list[dict]:
    """One row per shift of a series (``ROW_KEYS``).

    ``truth``: the plant's truth rows; ``tcu``: per TCU cycle ``t``, ``ShiftPhase``, ``PressureOn`` (the
    on-coming's pressure sensor it received) and the ``TcuAdaptation`` signals; ``resets``: (time s, shift index) of each
    test-cell reset; ``plant``: the plant's PlantParams (the truth of shift n is ``plant.for_shift(n)``);
    ``t_end``: the end of the run (s); ``ratios``: (R_low, R_high) of a gearbox file's shift (None: the
    two-speed's of each shift's truth); ``oncoming``: (true fill time s, true friction factor) of a gearbox
    file's on-coming element (None: the two-speed's C2 of each shift's truth).  A segment whose request did not
    start a shift has a row saying so.
    """
    starts = np.array(find_shifts(phase=tcu["ShiftPhase"], t_phase=tcu["t"]))
    t_tcu = np.asarray(tcu["t"], dtype=float)
    segments = [(0.0, 0)] + [(float(t), int(i)) for t, i in resets]
    rows = []
    for s, (t0, index) in enumerate(segments):
        t1 = segments[s + 1][0] if s + 1 < len(segments) else t_end
        truth_n = plant.for_shift(index)
        fill_true, friction_true = oncoming or (truth_n.dt_c2, truth_n.mu_2_static / calibration.mu_2)
        row = {"shift": index + 1, "fill_time_true": fill_true, "friction_true": friction_true}
        inside = starts[(starts >= t0 - 1e-9) & (starts < t1 - 1e-9)]
        if not inside.size:
            rows.append({**row, "complete": False, "reason": "no shift started in this segment"})
            continue
        t_cmd = float(inside[0])
        m = shift_metrics(truth, t_cmd, *(ratios or (truth_n.R_1, truth_n.R_2)), t1)
        row.update({"complete": m["complete"], "reason": m.get("reason")})
        row.update({k: m[k] for k in METRIC_NAMES if k in m})
        k_cmd = int(np.searchsorted(t_tcu, t_cmd - 1e-9))
        k_end = int(np.searchsorted(t_tcu, t1 - 1e-9)) - 1     # the segment's last TCU cycle
        phase = np.asarray(tcu["ShiftPhase"])[k_cmd:k_end + 1]
        ended = np.flatnonzero(np.isin(phase, (int(ShiftPhase.DONE), int(ShiftPhase.FAULT))))
        # the outcome of this shift is on the frame of the cycle it ended in (the TCU evaluates it there)
        outcome = AdaptOutcome(int(tcu["AdaptOutcome"][k_cmd + ended[0]])) if ended.size else None
        # from its first reading of zero on: a downshift's slot 1 reads the last pair's element until the switch
        pressure = np.asarray(tcu["PressureOn"])[k_cmd:k_end + 1]
        empty = np.flatnonzero(pressure <= 0.0)
        filled = np.flatnonzero(pressure[empty[0]:] > 0.0) + empty[0] if empty.size else empty
        row.update({
            "fill_time_used": float(tcu["LearnedFillTime"][k_cmd]),
            "fill_time_detected": float(tcu["DetectedFillTime"][k_cmd + ended[0]])
            if outcome in (AdaptOutcome.LEARNED, AdaptOutcome.FROZEN) else None,
            "fill_time_pressure": float(t_tcu[k_cmd + filled[0]] - t_cmd) if filled.size else None,
            "fill_time_learned": float(tcu["LearnedFillTime"][k_end]),
            "friction_learned": float(tcu["LearnedFriction"][k_end]),
            "outcome": outcome.name.lower() if outcome is not None else
            "interrupted" if s + 1 < len(segments) else "unfinished",
        })
        rows.append(row)
    return rows


def rows_from_log(decoded) -> list[dict]:
    """The rows of a series from its decoded CAN log (a bench's recording, or ``series --log``)."""
    from ...errors import LogError
    from ...plant.params import PlantParams
    from ...tcu.calibration import Calibration
    from ..logs.analysis import resets
    need = [name for name in ("TcuStatus", "TcuAdaptation", "PlantPressures") if name not in decoded.messages]
    if decoded.truth is None or need:
        raise LogError(f"a series' rows need the truth and the TCU's frames: the log has no "
                       f"{', '.join(need) or 'truth frames'}")
    plant_doc, tcu_doc = (decoded.provenance.get(n, [None])[-1] for n in ("plant", "tcu"))
    plant = PlantParams.from_summary(plant_doc["PlantParams"]) if plant_doc else PlantParams()
    cal = Calibration.from_summary(tcu_doc["Calibration"]) if tcu_doc else Calibration()
    status, adapt, sensors = (decoded.messages[n] for n in ("TcuStatus", "TcuAdaptation", "PlantPressures"))
    n = min(status["_t"].size, adapt["_t"].size)
    # the pressure sensor the TCU received in each of its cycles: the plant frame of the same cycle
    at = np.searchsorted(sensors["_t"], status["_t"][:n] - 1e-9)
    pressure = np.where(at < sensors["_t"].size, sensors["PressureC2"][np.minimum(at, sensors["_t"].size - 1)], 0.0)
    tcu = {"t": status["_t"][:n], "ShiftPhase": status["ShiftPhase"][:n], "PressureOn": pressure,
           **{name: adapt[name][:n] for name in ADAPT_SIGNALS}}
    times, indices = resets(decoded)
    t_end = float(max(decoded.truth["t"][-1], status["_t"][-1]))
    return series_rows(decoded.truth, tcu, list(zip(times, indices)), plant, cal, t_end)


def series_plot(rows, title=""):
    """Figure of a series: dip ratio, and learned (after each shift) and detected against true fill time, per
    shift; its one legend below the panels (:func:`~shiftbench.tools.logs.figures.figure_legend`)."""
    import matplotlib.ticker
    from ..logs.figures import figure_legend, plt
    n = np.array([r["shift"] for r in rows])

    def column(key):
        return np.array([r.get(key) if r.get(key) is not None else math.nan for r in rows], dtype=float)

    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7.5, 6.5), layout="constrained")
    ax1.plot(n, column("torque_phase_dip_ratio"), "o-", label="torque-phase dip ratio")
    ax1.axhline(0.8, color="0.5", ls="--", lw=1, label="dip ratio 0.8")
    ax1.set_ylabel("dip ratio min a / a_post (-)")
    ax2.plot(n, 1e3 * column("fill_time_true"), "k-", lw=2, label="true fill time (plant)")
    ax2.plot(n, 1e3 * column("fill_time_used"), "s-", ms=4, label="fill time the shift ran with (TCU)")
    ax2.plot(n, 1e3 * column("fill_time_detected"), "x", ms=7, label="detected from speeds (TCU)")
    ax2.plot(n, 1e3 * column("fill_time_pressure"), "+", ms=7, color="0.4", label="pressure sensor > 0 (not used)")
    ax2.set_ylabel("fill time (ms)")
    ax2.set_xlabel("shift of the series (-)")
    ax2.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    if title:
        ax1.set_title(title)
    figure_legend(fig, width_chars=90)
    return fig


def series_figure(rows, path, title=""):
    """PNG at ``path`` of :func:`series_plot`; returns its path."""
    from ..logs.figures import plt
    fig = series_plot(rows, title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return os.fspath(path)
