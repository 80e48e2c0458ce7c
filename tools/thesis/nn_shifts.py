"""The neural-network estimator's shifts (chapter 4): its test shifts, their training, its closed-loop run.

One definition for ``shiftbench figures`` (Figs. 4.6-4.9) and ``shiftbench reproduce``
(the Fig. 4.9 claim): the same test-shift logs, trained the same way, give the same
networks.  Light to import (the simulation and the training load on use): the
figures' table of runs is built from it.
"""
from __future__ import annotations

from ...dbc.enums import DEFAULT_SENSOR_KIND

__all__ = ["NN_TEST_SHIFT", "NN_TEST_FILLS", "NN_DURATION", "nn_test_shift", "nn_test_shift_name",
           "train_nn_on_test_shifts"]

#: The NN's test shift (§4.2.3: "test shifts are conducted and the measured speed signals are used as
#: training signals"): the torque-sensor hybrid with a first-gear tip-in, the engine torque stepping from
#: 0.7 T_e to T_e at 0.1 s.  Its transient twists the driveline, from which stage 1 identifies the
#: output-shaft stiffness (NN2); a steady first gear does not twist the shafts (measured on edge-time
#: speeds, two test shifts at fill errors 0 and +0.1 s, nn-train's training: NN2 at 554 N m/rad from
#: steady first gears, 6211 from the tip-ins, against the plant's 6221).  A tip-in of 0.15 T_e twists
#: the shafts half as much against the same timer noise of the input-shaft speed: NN2 at 6859, and the
#: NN hybrid of Fig. 4.9 does not lock by itself (docs/nn.md).
NN_TEST_SHIFT = {"quality": "torque", "estimator": "sensor", "tip_in": 0.3, "tip_in_time": 0.1}
#: The fill-time errors (s) of the test shifts: the networks are trained on the first and retrained on each
#: further one, keeping the better weights per stage (§4.2.3).
NN_TEST_FILLS = (0.0, 0.1)
#: Duration (s) of the NN's closed-loop shift and of the runs drawn with it (Fig. 4.9): the request at 0.5 s
#: + the 2.5 s shift timeout + the forced lock's t_lock + 0.4 s, so that the supervisor's abort shows.
NN_DURATION = 3.5


def nn_test_shift_name(sensor_kind: str | None = None, fill_time_error: float = 0.0, tip_in: bool = True) -> str:
    """File stem of the CAN log of one test shift, e.g. ``nn-test-shift-edge-time-fill+0.00``
    (``-steady``: without its tip-in, a steady first gear)."""
    return f"nn-test-shift-{sensor_kind or DEFAULT_SENSOR_KIND}-fill{fill_time_error:+.2f}{'' if tip_in else '-steady'}"


def nn_test_shift(log, sensor_kind: str | None = None, **overrides):
    """Simulate the NN's test shift (:data:`NN_TEST_SHIFT`, Scenario ``overrides`` over it) into CAN log ``log``."""
    from ..running.scenario import load_setup
    from ..running.simulation import simulate
    return simulate(load_setup(sensor_kind=sensor_kind, **{**NN_TEST_SHIFT, **overrides}), log=log)


def train_nn_on_test_shifts(logs, sensor_kind: str | None = None):
    """NN1-NN6 for a TCU of ``sensor_kind``, trained on the CAN logs of the test shifts of :data:`NN_TEST_FILLS`
    (in that order) as ``nn-train`` does (its epochs, :func:`.estimation.train_nn_on_logs`)."""
    from ...tcu.calibration import Calibration
    from .estimation import train_nn_on_logs
    return train_nn_on_logs(logs, Calibration.for_kind(sensor_kind))[0]
