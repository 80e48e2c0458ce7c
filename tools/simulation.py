"""``simulate``: plant and TCU nodes in one process over in-process python-can buses, in lockstep.

The fast, deterministic path used by tests, figures and sweeps.  The nodes are
the same classes the separate processes run (:mod:`.lockstep` schedules
them, on its :class:`~.lockstep.SharedBus` or python-can's ``virtual`` bus);
the bench part of the run describes the scenario on ``BenchProvenance`` and
schedules the shift with ``BenchShiftRequest``.  Truth frames travel on a
second channel (heard by the TCU only in the ideal mode).  Every frame a node
sends is also handed to the log writer (python-can ``Logger``, format by file
extension).  The metrics come from the plant's truth rows taken in-process, so
a run without truth frames (``Scenario.truth = false``) is measured all the same.
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np

from ..dbc.spec import contract
from ..errors import ParameterError
from ..plant.node import CONSUMES as PLANT_CONSUMES
from ..plant.node import PlantNode
from ..plant.truth import TRUTH_DTYPE
from ..port import Port
from ..tcu.node import TcuNode, consumed_frames
from .canbus import open_log
from .lockstep import VirtualBuses, run_lockstep
from .metrics import ShiftEnd, shift_metrics
from .scenario import Scenario, Setup, make_setup

__all__ = ["SimulationResult", "simulate", "send_shift_request"]


@dataclasses.dataclass
class SimulationResult:
    setup: Setup
    truth: np.ndarray            # plant truth rows (structured, TRUTH_FIELDS), every sample
    phase: np.ndarray            # TCU shift phase per cycle
    t_cycle: np.ndarray          # s, time of each TCU cycle
    commands: np.ndarray         # (cycles, 2) P_d1, P_d2 sent
    measured: np.ndarray         # (cycles, 3) rad/s, w_1, w_2, w_wf as the TCU measured them from its sensors
    metrics: dict                # shift_metrics of the run (complete False with a reason otherwise)
    plant_summary: object
    tcu_summary: object
    log: str | None
    loop_time: float             # s, the cycle the run used

    @property
    def scenario(self) -> Scenario:
        return self.setup.scenario


def send_shift_request(port: Port, at_cycle: int, request_counter: int = 1, gear: int = 2):
    """Send ``BenchShiftRequest``: a new request (``request_counter``) to ``gear`` at plant cycle ``at_cycle``.

    The E2E alive counter of this event message follows the request counter, so
    a new request is a new counter value however many processes send requests,
    and a repetition of the same request is a repetition (REPEATED) to the TCU.
    """
    port.sender.counters["BenchShiftRequest"] = request_counter % 15
    port.send("BenchShiftRequest", {"TargetGear": gear, "RequestCounter": request_counter, "AtCycle": at_cycle})


def simulate(scenario: Scenario | Setup = Scenario(), plant_params=None, calibration=None, sensors=None,
             log: str | os.PathLike | None = None, progress=None, interface: str = "shared",
             stop_after_shift: bool = False) -> SimulationResult:
    """Run one scenario in lockstep; write the CAN log to ``log`` when given (any python-can format).

    ``scenario`` is a :class:`Scenario` (with the parameter sets given apart, each
    defaulting to Table 4.1) or a whole :class:`Setup`; the plant's true fill time
    follows :func:`.scenario.true_fill_time`.  ``interface``: the in-process bus,
    ``"shared"`` or python-can's ``"virtual"`` (the same frames either way).
    ``stop_after_shift``: end the run, before its duration, at the first cycle
    by which the on-coming clutch has held its lock for 0.4 s (every metric
    window is covered, :class:`.metrics.ShiftEnd`) and the TCU's shift has ended
    (DONE or FAULT), so a supervisor abort is never cut off.
    """
    setup = scenario if isinstance(scenario, Setup) else make_setup(scenario, plant_params, sensors, calibration)
    sc, cal = setup.scenario, setup.calibration
    if sc.shifts > 1:
        raise ParameterError(f"Scenario.shifts = {sc.shifts}: simulate runs one shift (shiftbench series runs a series)")
    logger = open_log(log) if log is not None else None
    try:
        with VirtualBuses("sim", interface) as buses:
            c = consumed_frames(sc.estimator)
            ids = lambda names: [contract().spec(n).frame_id for n in names]   # noqa: E731  (receive filters)
            truth_out = buses.bus("truth", consumes=())
            truth_in = buses.bus("truth", consumes=ids(c)) if sc.estimator == "true" else None
            plant = PlantNode(Port(buses.bus(consumes=ids(PLANT_CONSUMES)), PLANT_CONSUMES, truth_bus=truth_out,
                                   tap=logger), setup.plant, setup.sensors, sc.loop_time, sc.truth_per_cycle, sc.speed,
                              cal.P_hold, torque_sensor=sc.torque_sensor, truth=sc.truth, tip_in=sc.tip_in,
                              tip_in_time=sc.tip_in_time)
            tcu = TcuNode(Port(buses.bus(consumes=ids(c)), c, tap=logger), sc.strategy, sc.quality,
                          sc.estimator, cal, sc.loop_time, sc.truth_per_cycle, log=lambda *_: None,
                          nn_weights=sc.nn_weights or None, truth_source=truth_in)
            dt, _, cycles, k_shift = sc.timing(plant.port.contract)
            bench_bus = buses.bus(consumes=())
            bench = Port(bench_bus, (), tap=logger)
            bench.describe("BenchProvenance", setup.provenance())
            send_shift_request(bench, k_shift)
            buses.close(bench_bus)   # the bench only schedules the shift; it must not queue every frame after
            rows = [plant.last_truth.tobytes()]   # joined once at the end: one copy, not one per cycle
            phase, commands, measured = [], [], []
            end = ShiftEnd(k_shift * dt)
            measurable = False

            def record():
                nonlocal measurable
                meas, cmd, status = tcu.last
                phase.append(int(status.phase))
                commands.append((cmd.P_d1, cmd.P_d2))
                measured.append((meas.w_1, meas.w_2, meas.w_wf))
                rows.append(plant.last_truth.tobytes())
                if stop_after_shift and not measurable:
                    measurable = end.update(plant.last_truth)

            until = (lambda: measurable and not tcu.phase.active) if stop_after_shift else None
            plant_summary = run_lockstep(plant, [tcu], cycles, record, progress, until)
            truth = np.frombuffer(bytearray(b"".join(rows)), dtype=TRUTH_DTYPE)
    finally:
        if logger is not None:
            logger.stop()
    metrics = shift_metrics(truth, k_shift * dt, setup.plant.R_1, setup.plant.R_2)
    return SimulationResult(setup, truth, np.array(phase), np.arange(len(phase)) * dt, np.array(commands),
                            np.array(measured), metrics, plant_summary, tcu.finish(),
                            None if log is None else os.fspath(log), dt)
