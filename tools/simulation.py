"""``simulate``: plant and TCU nodes in one process over python-can's ``virtual`` bus, in lockstep.

The fast, deterministic path used by tests, figures and sweeps.  The nodes are
the same classes the separate processes run; only the scheduling differs: the
plant publishes cycle k, the TCU answers from the frames it received, the plant
takes the command that echoes k and integrates.  Truth frames travel on a
second virtual channel (heard by the TCU only in the ideal mode).  Every frame
a node sends is also handed to the log writer (python-can ``Logger``, format by
file extension).
"""
from __future__ import annotations

import dataclasses
import itertools
import os

import can
import numpy as np

from ..dbc.params import ParameterError, ParameterSet, from_mapping, param, read_toml
from ..dbc.port import Port
from ..plant import PlantParams
from ..plant.node import CONSUMES as PLANT_CONSUMES
from ..plant.node import NodeTimeout, PlantNode
from ..plant.sensors import SensorParams
from ..tcu.calibration import Calibration
from ..tcu.node import TcuNode, consumed_frames
from ..tcu.strategies import STRATEGIES
from .canbus import open_log
from .metrics import shift_metrics

__all__ = ["Scenario", "SimulationResult", "simulate", "load_scenario"]

_channels = itertools.count()


@dataclasses.dataclass(frozen=True)
class Scenario(ParameterSet):
    """One simulated 1-2 upshift (table ``[simulate]`` of a scenario TOML)."""

    strategy: str = param("hybrid", check=None, doc="hybrid, scheme1 or scheme2")
    quality: str = param("accel", check=None, doc="quality indicator: accel or torque")
    estimator: str = param("true", check=None, doc="quality-indicator source (see TCU --estimator)")
    fill_time_error: float = param(0.0, "s", "finite", "plant's true fill time minus the TCU's calibrated one")
    duration: float = param(2.6, "s", "positive", "simulated time")
    t_shift: float = param(0.5, "s", "nonnegative", "time of the shift request")
    loop_time: float = param(0.016, "s", "positive", "TCU loop time and plant cycle")
    truth_per_cycle: int = param(4, "", "positive", "truth samples per plant cycle (4 ms at 16 ms)")
    speed: float = param(8.0, "m/s", "positive", "initial vehicle speed")
    truth: bool = param(True, check=None, doc="send the truth/instrumentation frames")
    torque_sensor: bool = param(True, check=None, doc="output-shaft torque sensor fitted")
    nn_weights: str = param("", check=None, doc="NN weights file (.npz from nn-train) for estimator 'nn'")

    TOML_TABLE = "simulate"

    def check(self):
        if self.strategy not in STRATEGIES:
            raise ParameterError(f"strategy {self.strategy!r}: choose from {', '.join(STRATEGIES)}")
        if self.duration <= self.t_shift:
            raise ParameterError(f"duration {self.duration} s must exceed the shift request time {self.t_shift} s")


def load_scenario(path=None, **overrides):
    """A :class:`Scenario` from ``[simulate]`` of a TOML file (optional) with keyword overrides."""
    values = dict(read_toml(path).get("simulate", {})) if path else {}
    values.update({k: v for k, v in overrides.items() if v is not None})
    return from_mapping(Scenario, values, where=f"{path or 'scenario'} [simulate]")


@dataclasses.dataclass
class SimulationResult:
    scenario: Scenario
    truth: np.ndarray            # plant truth rows (structured, TRUTH_FIELDS), every sample
    phase: np.ndarray            # TCU shift phase per cycle
    t_cycle: np.ndarray          # s, time of each TCU cycle
    commands: np.ndarray         # (cycles, 2) P_d1, P_d2 sent
    metrics: dict                # shift_metrics of the run (complete False with a reason otherwise)
    plant_summary: object
    tcu_summary: object
    log: str | None


def _virtual(channel):
    return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)


def simulate(scenario: Scenario = Scenario(), plant_params: PlantParams | None = None,
             calibration: Calibration | None = None, sensors: SensorParams | None = None,
             log: str | os.PathLike | None = None, progress=None) -> SimulationResult:
    """Run one scenario in lockstep; write the CAN log to ``log`` when given (any python-can format)."""
    plant_params = (plant_params or PlantParams())
    cal = calibration or Calibration()
    plant_params = plant_params.replace(dt_c2=cal.fill_time + scenario.fill_time_error)
    if not plant_params.dt_c2 >= 0:
        raise ParameterError(f"fill-time error {scenario.fill_time_error} s makes the true fill time negative")
    sc = scenario
    name = f"shiftbench-sim-{os.getpid()}-{next(_channels)}"
    buses = []
    logger = None
    try:
        ideal = sc.estimator == "true"
        if ideal and not sc.truth:
            raise ParameterError("estimator 'true' reads the truth frames: the scenario needs truth = true")
        plant_bus, tcu_bus, bench_bus = (_virtual(name) for _ in range(3))
        truth_out = _virtual(name + "-truth")
        truth_in = _virtual(name + "-truth") if ideal else None
        buses = [b for b in (plant_bus, tcu_bus, bench_bus, truth_out, truth_in) if b is not None]
        if log is not None:
            logger = open_log(log)
        plant = PlantNode(Port(plant_bus, PLANT_CONSUMES, truth_bus=truth_out, tap=logger), plant_params,
                          sensors, sc.loop_time, sc.truth_per_cycle, sc.speed, cal.P_hold,
                          torque_sensor=sc.torque_sensor, truth=sc.truth)
        tcu = TcuNode(Port(tcu_bus, consumed_frames(sc.estimator), tap=logger), sc.strategy, sc.quality,
                      sc.estimator, cal, sc.loop_time, sc.truth_per_cycle, log=lambda *_: None,
                      nn_weights=sc.nn_weights or None)
        k_shift = int(round(sc.t_shift / sc.loop_time))
        Port(bench_bus, (), tap=logger).send("BenchShiftRequest", {"TargetGear": 2, "RequestCounter": 1,
                                                                   "AtCycle": k_shift})
        bench_bus.shutdown()   # the bench only schedules the shift; it must not queue every frame after
        buses.remove(bench_bus)
        cycles = int(round(sc.duration / sc.loop_time))
        truth, phase, commands = [plant.last_truth], [], []
        plant.start()
        for _ in range(cycles):
            if ideal:
                tcu.service(0.0, truth_in)
            tcu.service(0.0)
            if not plant.poll(0.0):
                raise NodeTimeout(f"simulate: the TCU did not answer cycle {plant.cycle}")
            _, cmd, status = tcu.last
            phase.append(int(status.phase))
            commands.append((cmd.P_d1, cmd.P_d2))
            plant.integrate(*plant.command)
            truth.append(plant.last_truth)
            if progress is not None:
                progress(1)
        truth = np.concatenate(truth)
        t_cycle = np.arange(len(phase)) * sc.loop_time
        phase = np.array(phase)
        metrics = shift_metrics(truth, k_shift * sc.loop_time, cal.R_1, cal.R_2)
        return SimulationResult(sc, truth, phase, t_cycle, np.array(commands), metrics,
                                plant.finish(), tcu.finish(), None if log is None else os.fspath(log))
    finally:
        if logger is not None:
            logger.stop()
        for bus in buses:
            bus.shutdown()
