"""The quality-indicator sources of the TCU (its ``--estimator``), behind one interface.

The hybrid controller acts on a *quality indicator*: the transmission output
acceleration A_o (rad/s^2, ``quality='accel'``, §3.2.3) or the output-shaft
torque T_s (N m, ``'torque'``, §3.2.2).  A :class:`QualitySource` forms it each
cycle from the cycle's :class:`~.signals.Measurements`:

* ``true``: the plant's own A_o or T_s from the truth frames -- the thesis's
  ideal case ("known true acceleration/torque"), the only source that reads truth;
* ``sensor``: the output-shaft torque sensor (torque only);
* ``direct``, ``baseline-a``, ``baseline-b``, ``scheme-a``, ``scheme-b``: an
  acceleration estimator of chapter 5 on the measured output speed (accel only);
* ``nn``: the chapter-4 neural-network torque estimator (torque only).

Each source also says which extra status frames it fills (the estimator
internals for the figures) and describes itself for the provenance.
"""
from __future__ import annotations

from .acceleration import ESTIMATOR_NAMES, ESTIMATOR_PRESETS, make_estimator
from ..dbc.enums import DEFAULT_SENSOR_KIND
from ..errors import ParameterError

__all__ = ["QualitySource", "QUALITY_SOURCES", "QUALITIES", "make_source", "check_source", "nn_networks"]

QUALITIES = ("accel", "torque")
#: source names per quality indicator
QUALITY_SOURCES = {
    "accel": ("true",) + tuple(ESTIMATOR_NAMES),
    "torque": ("true", "sensor", "nn"),
}


class QualitySource:
    """Where the quality indicator of one TCU comes from; :meth:`value` once per control cycle."""

    reads_truth = False

    def __init__(self, name: str, quality: str):
        self.name, self.quality = name, quality

    def value(self, meas, speeds_ready: bool):
        """The indicator for this cycle (rad/s^2 or N m), or None when there is none yet.

        ``speeds_ready`` is False until the counters have given a first speed
        (a speed of 0 would start an estimator with a huge step).
        """
        raise NotImplementedError

    def status_frames(self):
        """(message name, signals) of the status frames this source fills, for this cycle."""
        return ()

    def describe(self) -> dict:
        return {"source": self.name, "quality": self.quality}


class TrueQuality(QualitySource):
    """The ideal case: the plant's true A_o or T_s, read from the truth frames."""

    reads_truth = True

    def value(self, meas, speeds_ready):
        return meas.truth_A_o if self.quality == "accel" else meas.truth_T_s


class TorqueSensor(QualitySource):
    """The output-shaft torque sensor on ``PlantWheelTorque`` (None while it reports invalid)."""

    def value(self, meas, speeds_ready):
        return meas.T_s


class AccelerationEstimate(QualitySource):
    """A chapter-5 estimator of the output acceleration on the measured output speed w_2.

    Its preset is the one of the TCU's sensor kind (:data:`~.acceleration.ESTIMATOR_PRESETS`).
    """

    def __init__(self, name, quality, loop_time, kind):
        super().__init__(name, quality)
        self.kind = kind
        self.estimator = make_estimator(name, loop_time, kind=kind)

    def value(self, meas, speeds_ready):
        return self.estimator.update(meas.w_2) if speeds_ready else None

    def status_frames(self):
        r = self.estimator.record
        return (("TcuEstimator", {"AccelBaseline": r.A_tilde, "AccelEstimate": r.A_hat,
                                  "EstimatorControl": r.u, "EstimatorError": r.e}),
                ("TcuFuzzy", {"MembershipSmall": r.mem_S, "MembershipMedium": r.mem_M,
                              "MembershipBig": r.mem_B, "FilterBandwidth": r.c}))

    def describe(self):
        return {**super().describe(), "preset": ESTIMATOR_PRESETS[self.kind][self.name],
                "EstimatorParams": self.estimator.params.summary()}


class NNTorque(QualitySource):
    """The chapter-4 NN torque estimator (T̂_s) on the cycle's mean shaft speeds (from the shaft angles at its
    ends, :func:`~.nn.mean_speeds`) and the engine controller's engine speed."""

    def __init__(self, name, quality, loop_time, weights):
        super().__init__(name, quality)
        from .nn import NNTorqueEstimator
        self.networks = nn_networks(weights)
        self.nn = NNTorqueEstimator(self.networks, loop_time)
        self._angles = None      # the shaft angles of the last cycle with speeds

    def value(self, meas, speeds_ready):
        from .nn import mean_speeds
        before, self._angles = self._angles, (meas.theta_1, meas.theta_2, meas.theta_wf) if speeds_ready else None
        if before is None or self._angles is None:
            return None
        w_1, w_2, w_wf = mean_speeds(self._angles, before, self.nn.dt)
        return self.nn.update(meas.w_e, w_1, w_2, w_wf, meas.P_c1, meas.P_c2, meas.T_e)["T_s"]

    def status_frames(self):
        T = self.nn.torques
        return (("TcuTorqueEstimate", {"T_s_est": T["T_s"], "T_i_est": T["T_i"], "T_c1_est": T["T_c1"],
                                       "T_c2_est": T["T_c2"]}),)

    def describe(self):
        return {**super().describe(), "weights_sha256": self.networks.digest()}


def nn_networks(weights):
    """The trained networks of estimator 'nn': ``weights`` as read (a path) or as given (TorqueNetworks)."""
    from .nn import TorqueNetworks, load_weights
    if weights is None:
        raise ParameterError("estimator 'nn' needs trained weights (--nn-weights FILE, see shiftbench nn-train)")
    return weights if isinstance(weights, TorqueNetworks) else load_weights(weights)


def check_source(name: str, quality: str):
    """ParameterError saying what is wrong unless ``name`` is a source of the ``quality`` indicator."""
    if quality not in QUALITY_SOURCES:
        raise ParameterError(f"quality indicator {quality!r}: choose {' or '.join(QUALITIES)}")
    if name not in QUALITY_SOURCES[quality]:
        other = next((q for q, names in QUALITY_SOURCES.items() if name in names), None)
        why = (f"gives the {other} quality indicator, not {quality} (use --quality {other})" if other
               else "is not a quality-indicator source")
        raise ParameterError(f"estimator {name!r} {why}; the {quality} sources are "
                             f"{', '.join(QUALITY_SOURCES[quality])}")


def make_source(name: str, quality: str, loop_time: float, nn_weights=None,
                kind: str = DEFAULT_SENSOR_KIND) -> QualitySource:
    """The source ``name`` of quality indicator ``quality`` (see :data:`QUALITY_SOURCES`).

    ``kind``: the TCU's sensor kind (it selects the acceleration estimators' presets).
    """
    check_source(name, quality)
    if name == "true":
        return TrueQuality(name, quality)
    if name == "sensor":
        return TorqueSensor(name, quality)
    if name == "nn":
        return NNTorque(name, quality, loop_time, nn_weights)
    return AccelerationEstimate(name, quality, loop_time, kind)
