"""``simulate``: plant and TCU nodes in one process over in-process python-can buses, in lockstep.

The fast, deterministic path used by tests, figures and sweeps.  The nodes are
the same classes the separate processes run (:mod:`.lockstep` schedules
them, on its :class:`~.lockstep.SharedBus` or python-can's ``virtual`` bus);
the bench part of the run describes the scenario on ``BenchProvenance`` and
schedules the shift with ``BenchShiftRequest`` and drives (``BenchDriver`` each cycle:
:class:`~.driver.ConstantDriver`).  Truth frames travel on a
second channel (heard by the TCU only in the ideal mode).  Every frame a node
sends is also handed to the log writer (python-can ``Logger``, format by file
extension).  With faults (:mod:`.faults`) each node's control bus is a
:class:`~.faults.FaultBus` (the log then has what it really sent, and the
annotations), and a third sender, the intruder, answers each cycle first; with
SecOC on every node gets its layer (the key is the caller's).  The metrics come
from the plant's truth rows taken in-process, so a run without truth frames
(``Scenario.truth = false``) is measured all the same.
"""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from ...errors import ParameterError, UsageError
from ...plant.node import CONSUMES as PLANT_CONSUMES
from ...plant.node import HEARS as PLANT_HEARS
from ...plant.truth import TRUTH_DTYPE
from ...port import Port
from ...tcu.node import consumed_frames
from .canbus import open_log
from .driver import ConstantDriver
from ..faults.layer import InProcessFaults
from .lockstep import VirtualBuses, exchange_sessions, run_lockstep
from ..logs.metrics import ShiftEnd, shift_metrics
from .scenario import RunFiles, Scenario, Setup, make_setup

__all__ = ["SimulationResult", "simulate", "send_shift_request", "wire_nodes"]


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
    injected: dict = dataclasses.field(default_factory=dict)   # (FaultKind, frame ID) -> frames injected
    injections: list = dataclasses.field(default_factory=list)   # (FaultKind, frame ID, cycle, count, detail)
    applied: np.ndarray | None = None   # (cycles, 2) P_d1, P_d2 the plant integrated each cycle with
    fresh: np.ndarray | None = None     # (cycles,) the plant had a valid command for the cycle
    rejects: dict = dataclasses.field(default_factory=dict)    # node -> message -> reason -> frames rejected
    tcu_gear: int = 1                   # the gear the TCU reports at the end
    safe_state: int = 0                 # its SafeState at the end
    request_refused: bool = False       # it refused the shift request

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


def wire_nodes(setup: Setup, buses: VirtualBuses, logger, secoc_key: bytes | None, faults: InProcessFaults,
               files: RunFiles, plant_options=None, tcu_options=None) -> tuple:
    """(plant node, TCU node, the bench's port) of ``setup`` on ``buses``, every one attached before anyone sends;
    each node's frames handed to ``logger`` (None: no log), through the fault layer of ``faults`` and with its
    SecOC layer when the setup has SecOC on (``secoc_key``).  ``plant_options``, ``tcu_options``: the keywords a
    run adds to :meth:`~.scenario.Setup.plant_node` and :meth:`~.scenario.Setup.tcu_node`."""
    from ...dbc.secoc import SecOC
    from ...dbc.spec import contract
    c, sc = contract(), setup.scenario

    def secoc(node):
        return SecOC(secoc_key, c, node, setup.secoc) if setup.secoc.enabled else None

    consumed = consumed_frames(sc.estimator)
    # receive filters on the plain path: a frame a node does not consume is never queued for it.  With
    # faults or SecOC every attachment hears everything (their layers read frames beside the node's own).
    plain = faults.plan is None and not setup.secoc.enabled
    ids = (lambda names: [c.spec(n).frame_id for n in names]) if plain else (lambda names: None)
    truth_out = buses.bus("truth", consumes=ids(()))
    truth_in = buses.bus("truth", consumes=ids(consumed)) if sc.estimator == "true" else None
    plant_bus, tcu_bus, bench_bus = (buses.bus(consumes=ids(PLANT_HEARS)), buses.bus(consumes=ids(consumed)),
                                     buses.bus(consumes=ids(())))
    faults.add_intruder(buses.bus, files.replay, setup.secoc.enabled)
    plant = setup.plant_node(Port(faults.attach(plant_bus, "PLANT"), PLANT_CONSUMES, truth_bus=truth_out,
                                  tap=logger, secoc=secoc("PLANT")), **(plant_options or {}))
    tcu = setup.tcu_node(Port(faults.attach(tcu_bus, "TCU"), consumed, tap=logger, secoc=secoc("TCU")),
                         files=files, truth_source=truth_in, **(tcu_options or {}))
    bench = Port(faults.attach(bench_bus, "BENCH"), (), tap=logger, secoc=secoc("BENCH"))
    if setup.secoc.enabled:
        exchange_sessions([plant.port, tcu.port, bench])   # the request (and cycle 0) carry the sessions
    return plant, tcu, bench


def simulate(scenario: Scenario | Setup = Scenario(), plant_params=None, calibration=None, sensors=None,
             log: str | os.PathLike | None = None, progress=None, secoc_key: bytes | None = None,
             interface: str = "shared", stop_after_shift: bool = False, files: RunFiles | None = None) -> SimulationResult:
    """Run one scenario in lockstep; write the CAN log to ``log`` when given (any python-can format).

    ``scenario`` is a :class:`Scenario` (with the parameter sets given apart, each
    defaulting to Table 4.1) or a whole :class:`Setup`; the plant's true fill time
    follows :func:`.scenario.true_fill_time`.  ``secoc_key``: the 16-byte key when
    the setup has SecOC on.  ``interface``: the in-process bus, ``"shared"`` or
    python-can's ``"virtual"`` (the same frames either way).
    ``stop_after_shift``: end the run, before its duration, at the first cycle
    by which the on-coming clutch has held its lock for 0.4 s (every metric
    window is covered, :class:`.metrics.ShiftEnd`) and the TCU's shift has ended
    (DONE or FAULT), so a supervisor abort is never cut off.  ``files``: what the setup's
    :meth:`~.scenario.Setup.read_files` read (default: read here, before the log is opened).
    """
    from ...dbc.spec import contract
    setup = scenario if isinstance(scenario, Setup) else make_setup(scenario, plant_params, sensors, calibration)
    sc, plan = setup.scenario, setup.faults
    if sc.shifts > 1:
        raise ParameterError(f"Scenario.shifts = {sc.shifts}: simulate runs one shift (shiftbench series runs a series)")
    c = contract()
    dt, _, cycles, k_shift = sc.timing(c)
    if setup.secoc.enabled and secoc_key is None:
        raise UsageError("SecOC is on: give the key (--secoc-key FILE or --secoc-key-env NAME)")
    files = files or setup.read_files()   # every file the run reads, before its log is opened
    logger = open_log(log) if log is not None else None
    faults = InProcessFaults(plan, c, dt, tap=logger)

    try:
        with VirtualBuses("sim", interface) as buses:
            plant, tcu, bench = wire_nodes(setup, buses, logger, secoc_key, faults, files)
            bench.describe("BenchProvenance", setup.provenance())
            send_shift_request(bench, k_shift, gear=sc.gears[1])
            driver = ConstantDriver(bench, lambda: plant.cycle, pedal=sc.pedal)
            rows = [plant.last_truth.tobytes()]   # joined once at the end: one copy, not one per cycle
            phase, commands, measured, applied, fresh = [], [], [], [], []
            end = ShiftEnd(k_shift * dt)
            measurable = False

            def record():
                nonlocal measurable
                applied.append(plant.command)
                fresh.append(plant.watch.stale == 0)
                if tcu.last is None:   # the TCU has not run yet (its first frames lost): what the plant applied
                    phase.append(0)
                    commands.append(plant.command)
                    measured.append((math.nan,) * 3)
                else:
                    meas, cmd, status = tcu.last
                    phase.append(int(status.phase))
                    commands.append((cmd.P_d1, cmd.P_d2))
                    measured.append((meas.w_1, meas.w_2, meas.w_wf))
                rows.append(plant.last_truth.tobytes())
                if stop_after_shift and not measurable:
                    measurable = end.update(plant.last_truth)

            until = (lambda: measurable and not tcu.phase.active) if stop_after_shift else None
            plant_summary = run_lockstep(plant, [driver, *faults.controllers(tcu)], cycles, record, progress, until)
            truth = np.frombuffer(bytearray(b"".join(rows)), dtype=TRUTH_DTYPE)
    finally:
        faults.shutdown()
        if logger is not None:
            logger.stop()
    metrics = shift_metrics(truth, k_shift * dt, *setup.shift_ratios())
    injected, injections = faults.injected, faults.records
    rejects = {node: {name: {str(r): n for r, n in reasons.items()} for name, reasons in port.receiver.rejects.items()}
               for node, port in (("plant", plant.port), ("tcu", tcu.port))}
    status = tcu.last[2] if tcu.last is not None else None
    return SimulationResult(setup, truth, np.array(phase), np.arange(len(phase)) * dt, np.array(commands),
                            np.array(measured), metrics, plant_summary, tcu.finish(),
                            None if log is None else os.fspath(log), dt, dict(injected), injections, np.array(applied),
                            np.array(fresh, dtype=bool), rejects, status.gear if status else 1,
                            status.safe_state if status else 0, tcu.refused > 0)
