"""How well each sensor kind measures the shafts: the TCU's speeds over CAN against the plant's truth.

:func:`sensor_run` runs the plant node with an open-loop commander in lockstep
over python-can's ``virtual`` bus (as the estimation examples do) and reruns the
TCU's speed front end (:func:`~.estimation.log_speeds`) on the frames that went
over the bus, so every value has passed the DBC's resolution; the truth is the
plant's own state at each cycle instant, in double precision (the truth frames'
0.02 rad/s would hide the edge-time errors).  Two cases: ``constant`` -- first
gear at constant speed (the engine torque balances the road load at 8 m/s) --
and ``shift`` -- the open-loop 1-2 upshift of ``plant-run`` from 8 m/s.

:func:`accuracy` scores a run per shaft (w_1, w_2, w_wf):

* speed: measured - true, where "true" is what the kind measures -- the mean
  over the cycle ``(theta(k dt) - theta((k-1) dt)) / dt`` for pulse counts and edge
  periods (an edge period ends at the cycle's last edge, so it sits within one
  tooth period of the cycle), the speed at the cycle instant for noisy speed;
* acceleration: the direct difference of the measured speeds, ``(w_k - w_(k-1)) / dt``,
  against the true cycle-mean acceleration ``(w(k dt) - w((k-1) dt)) / dt`` (the
  reference of the estimation examples; ``accel``) and against the direct
  difference of the true speeds the kind measures (``accel_sensor``: the sensor's
  own error, without the half-cycle lag every mean-speed measurement has).

``python -m shiftbench.tools.thesis.sensing`` prints the accuracy table of docs/running.md;
``--closed-loop`` instead the shift metrics of the 3 strategies x 3 fill cases
(true acceleration) under each sensor kind (:func:`closed_loop_table`).
"""
from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from ...plant import PlantParams
from ...plant.node import CONSUMES as PLANT_CONSUMES
from ...plant.node import PlantNode
from ...plant.openloop import OpenLoopSchedule
from ...plant.sensors import SensorParams
from ...port import Port
from ..logs.decode import FrameTable, decode_frames
from .estimation import OpenLoopCommander, log_speeds
from ..running.lockstep import VirtualBuses, run_lockstep

__all__ = ["SensorRun", "sensor_run", "accuracy", "cruise_torque", "accuracy_table", "closed_loop_table", "CASES"]

CASES = ("constant", "shift")
SPEED = 8.0       # m/s, the runs' initial vehicle speed
DURATION = 2.5    # s: the open-loop shift locks at about 1.7 s


@dataclasses.dataclass
class SensorRun:
    """The TCU's speeds over CAN and the plant's truth at each cycle instant k dt, k = 0 .. n-1."""

    kind: str
    dt: float
    measured: np.ndarray   # (n, 3) rad/s, w_1, w_2, w_wf as the TCU's front end gives them (NaN: none yet)
    angles: np.ndarray     # (n, 3) rad, true shaft angles
    speeds: np.ndarray     # (n, 3) rad/s, true shaft speeds


def cruise_torque(params: PlantParams, V: float) -> float:
    """Engine torque (N m) that holds first gear at constant speed V (m/s): the road load at the wheel."""
    F_a = params.k_3 * V * abs(V) + params.k_4 * V / np.sqrt(V**2 + params.v_reg**2)
    return float(params.R_1 * params.R_d * params.h_f * F_a)


def sensor_run(sensors: SensorParams, case: str = "shift", duration: float = DURATION) -> SensorRun:
    """Run ``case`` (:data:`CASES`) with the plant's ``sensors``; the front end's teeth are the plant's."""
    if case not in CASES:
        raise ValueError(f"case {case!r}: choose from {', '.join(CASES)}")
    params = PlantParams()
    if case == "constant":
        params = params.replace(T_e=cruise_torque(params, SPEED))
        schedule = OpenLoopSchedule(t_shift=duration + 1.0)
    else:
        schedule = OpenLoopSchedule()
    table = FrameTable()
    angles, speeds = [], []
    with VirtualBuses("sensing") as buses:
        plant = PlantNode(Port(buses.bus(), PLANT_CONSUMES, tap=table), params, sensors, speed=SPEED,
                          P_hold=schedule.P_hold, truth=False)
        commander = OpenLoopCommander(Port(buses.bus(), (OpenLoopCommander.FRAME,)), schedule, plant.loop_time)

        def record():
            angles.append(plant.state.shaft_angles.copy())
            speeds.append(plant.state.y[1:4].copy())

        record()
        run_lockstep(plant, [commander], int(round(duration / plant.loop_time)), record)
    cycles, measured, _ = log_speeds(decode_frames(table), sensors.teeth)
    assert np.array_equal(cycles, np.arange(len(angles))), "every cycle's frames went over the bus"
    return SensorRun(sensors.kind, plant.loop_time, measured, np.array(angles), np.array(speeds))


def accuracy(run: SensorRun) -> dict:
    """Max and RMS errors per shaft, {"w_1"|"w_2"|"w_wf": {"speed"|"accel"|"accel_sensor": {max, rms}}}.

    Speeds in rad/s, accelerations in rad/s^2, scored from the second cycle with a
    measured speed on (the first difference needs two).
    """
    dt = run.dt
    ideal = run.speeds[1:] if run.kind == "noisy-speed" else np.diff(run.angles, axis=0) / dt
    measured = run.measured[1:]
    errors = {"speed": measured - ideal,
              "accel": np.diff(measured, axis=0) / dt - np.diff(run.speeds[1:], axis=0) / dt,
              "accel_sensor": np.diff(measured, axis=0) / dt - np.diff(ideal, axis=0) / dt}
    errors["speed"] = errors["speed"][1:]
    return {shaft: {what: _stats(err[:, i]) for what, err in errors.items()}
            for i, shaft in enumerate(("w_1", "w_2", "w_wf"))}


def _stats(err):
    err = err[np.isfinite(err)]
    return {"max": float(np.max(np.abs(err))), "rms": float(np.sqrt(np.mean(err**2)))}


#: the table's rows: (kind, teeth, pitch error); noisy speed has no wheel.  A pitch error of 2 % of a
#: pitch (std) is 0.1 deg on a 69-tooth wheel, a plain stamped tone ring
TABLE_ROWS = tuple((kind, teeth, pitch) for kind in ("edge-time", "pulse-count") for teeth in (16, 69)
                   for pitch in (0.0, 0.02)) + (("noisy-speed", None, None),)


def accuracy_table(shaft: str = "w_2") -> str:
    """The accuracy table of docs/running.md: max / RMS errors of ``shaft`` per sensor kind, wheel and case (markdown)."""
    head = ("| sensor kind | teeth | pitch error | case | speed max / RMS (rad/s) | accel max / RMS (rad/s²) "
            "| of which the sensor: accel max / RMS |\n|---|---|---|---|---|---|---|")
    lines = [head]
    for kind, teeth, pitch in TABLE_ROWS:
        sensors = SensorParams(kind=kind) if teeth is None else SensorParams(
            kind=kind, teeth_input=teeth, teeth_output=teeth, teeth_wheel=teeth, pitch_error=pitch)
        for case in CASES:
            r = accuracy(sensor_run(sensors, case))[shaft]
            wheel = ("–", "–") if teeth is None else (str(teeth), f"{pitch:g}")
            cells = " | ".join(f"{r[what]['max']:.3g} / {r[what]['rms']:.3g}"
                               for what in ("speed", "accel", "accel_sensor"))
            lines.append(f"| {kind} | {wheel[0]} | {wheel[1]} | {case} | {cells} |")
    return "\n".join(lines)


def closed_loop_table(kinds=("edge-time", "pulse-count", "noisy-speed")) -> str:
    """Dip / overshoot ratio and shift time of the 3 strategies x 3 fill cases (true A_o) per sensor kind."""
    from ...tcu.strategies import STRATEGIES
    from ..running.scenario import load_setup
    from ..running.simulation import simulate
    lines = ["| strategy | fill-time error | " + " | ".join(f"{k}: dip / overshoot / shift s" for k in kinds) + " |",
             "|---|---|" + "---|" * len(kinds)]
    for strategy in STRATEGIES:
        for e in (-0.1, 0.0, 0.1):
            cells = []
            for kind in kinds:
                m = simulate(load_setup(strategy=strategy, fill_time_error=e, sensor_kind=kind)).metrics
                cells.append(f"{m['torque_phase_dip_ratio']:.3f} / {m['overshoot_ratio']:.3f} / {m['shift_time_s']:.3f}"
                             if m["complete"] else m["reason"])
            lines.append(f"| {strategy} | {e:+.1f} s | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="the sensor tables of docs/running.md")
    ap.add_argument("--closed-loop", action="store_true", help="the shift metrics per sensor kind instead")
    print(closed_loop_table() if ap.parse_args().closed_loop else accuracy_table())
