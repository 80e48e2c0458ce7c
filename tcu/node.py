"""The TCU node: strategies and estimators behind a python-can ``Bus``, frames only.

Each plant cycle k arrives as three protected sensor frames stamped
``PlantCycle`` = k.  When all three are in (and, in the ideal mode, the truth
sample of the same instant), the node turns pulse counts into speeds, forms
the quality indicator from the selected source, runs the strategy and answers
``TcuPressureCmd`` echoing k, then its status frames.  Shift requests
(``BenchShiftRequest``) take effect at their ``AtCycle``.  The node never
reads truth except for ``--estimator true`` (the thesis's "known true
acceleration/torque").
"""
from __future__ import annotations

import dataclasses
import time

from ..dbc import FaultFlag, QualityKind, Unwrapper, counter_delta
from ..dbc.params import ParameterError
from ..dbc.port import NodeSummary, Port, percentiles_ms
from .acceleration import ESTIMATOR_NAMES, make_estimator
from .calibration import Calibration
from .nn import NNTorqueEstimator, TorqueNetworks, load_weights
from .signals import Measurements, ShiftPhase
from .speed import PulseSpeed
from .strategies import make_strategy

__all__ = ["TcuNode", "TcuSummary", "QUALITY_SOURCES", "consumed_frames"]

PLANT_FRAMES = ("PlantPulses", "PlantWheelTorque", "PlantEngineHydraulics")
TRUTH_FRAMES = ("TruthAcceleration", "TruthShaftTorques")
# Quality-indicator sources per quality kind (the TCU's --estimator).
QUALITY_SOURCES = {
    "accel": ("true",) + tuple(ESTIMATOR_NAMES),
    "torque": ("true", "sensor", "nn"),
}


def consumed_frames(estimator):
    """The frames a TCU with this quality source listens to (truth only in the ideal mode)."""
    return PLANT_FRAMES + ("BenchShiftRequest",) + (TRUTH_FRAMES if estimator == "true" else ())


@dataclasses.dataclass
class TcuSummary(NodeSummary):
    deadline_misses: int = 0
    compute_ms: dict = dataclasses.field(default_factory=dict)   # strategy + estimator per cycle
    latency_ms: dict = dataclasses.field(default_factory=dict)   # last plant frame in -> command out

    def line(self):
        text = self.head("tcu", self.deadline_misses)
        if self.compute_ms:
            text += ", compute p50/p99/max {p50:.3f}/{p99:.3f}/{max:.3f} ms".format(**self.compute_ms)
        if self.latency_ms:
            text += ", rx->tx p50/p99/max {p50:.3f}/{p99:.3f}/{max:.3f} ms".format(**self.latency_ms)
        return text


class TcuNode:
    """The TCU behind a :class:`Port`; ``handle`` each accepted frame, or ``service`` the bus."""

    def __init__(self, port: Port, strategy: str = "hybrid", quality: str = "accel", estimator: str = "true",
                 calibration: Calibration | None = None, loop_time: float = 0.016, truth_per_cycle: int = 4,
                 log=print, nn_weights=None):
        if quality not in QUALITY_SOURCES:
            raise ParameterError(f"quality indicator {quality!r}: choose accel or torque")
        if estimator not in QUALITY_SOURCES[quality]:
            raise ParameterError(f"estimator {estimator!r} does not give the {quality} quality indicator "
                                 f"(choose from {', '.join(QUALITY_SOURCES[quality])})")
        self.port = port
        self.cal = calibration or Calibration()
        self.loop_time = loop_time
        self.truth_per_cycle = truth_per_cycle
        self.quality = quality
        self.estimator_name = estimator
        self.strategy = make_strategy(strategy, quality, self.cal, loop_time)
        self.estimator = make_estimator(estimator, loop_time) if estimator in ESTIMATOR_NAMES else None
        self.nn = None
        if estimator == "nn":
            if nn_weights is None:
                raise ParameterError("estimator 'nn' needs trained weights (--nn-weights FILE, see shiftbench nn-train)")
            nets = nn_weights if isinstance(nn_weights, TorqueNetworks) else load_weights(nn_weights)
            self.nn = NNTorqueEstimator(nets, loop_time)
        self.log = log
        self.speeds = (PulseSpeed(self.cal.teeth_input, loop_time), PulseSpeed(self.cal.teeth_output, loop_time),
                       PulseSpeed(self.cal.teeth_wheel, loop_time))
        self.cycles = Unwrapper(16)
        self._frames = {}          # plant frame name -> signals of the newest cycle
        self._truth = {}           # truth frame name -> (unwrapped sample index, signals)
        self._request = None       # (target gear, request counter, at cycle)
        self._request_echo = 0
        self._answered = None      # raw cycle last answered
        self._faults = FaultFlag(0)
        self._rejected_before = 0
        self._compute = []
        self._latency = []
        self.summary = TcuSummary()
        self.last = None           # (Measurements, Commands, ShiftStatus) of the last cycle

    # --- frames -----------------------------------------------------------------------------------
    def handle(self, frame) -> bool:
        """Take one accepted frame; True when it completed a cycle (the command was sent)."""
        name, s = frame.name, frame.signals
        if name == "BenchShiftRequest":
            self._request = (int(s["TargetGear"]), int(s["RequestCounter"]), int(s["AtCycle"]))
            return False
        if name in TRUTH_FRAMES:
            self._truth[name] = (s["SampleIndex"], s)
        else:
            self._frames[name] = s
        return self._try_cycle()

    def _try_cycle(self):
        frames = self._frames
        if len(frames) < len(PLANT_FRAMES):
            return False
        cycle = {int(f["PlantCycle"]) for f in frames.values()}
        if len(cycle) != 1:
            return False
        (raw,) = cycle
        if raw == self._answered:
            # the plant re-published a cycle it is still waiting on (start-up): answer it again, unchanged
            self.port.send("TcuPressureCmd", {"P_d1": self.last[1].P_d1, "P_d2": self.last[1].P_d2, "CycleEcho": raw})
            self._frames = {}
            return False
        if self.estimator_name == "true":
            want = (raw * self.truth_per_cycle) % 65536
            if any(self._truth.get(n, (None,))[0] != want for n in TRUTH_FRAMES):
                return False
        t_rx = time.perf_counter()
        self._control(raw)
        self._latency.append(time.perf_counter() - t_rx)
        self._frames = {}
        self._answered = raw
        return True

    def service(self, timeout: float = 0.0, bus=None) -> int:
        """Handle frames until none arrives within ``timeout`` s; returns the cycles completed."""
        done = 0
        while True:
            frame = self.port.recv(timeout, bus)
            if frame is None:
                return done
            done += self.handle(frame)

    # --- one control cycle ------------------------------------------------------------------------
    def _measurements(self, raw_cycle):
        pulses, wheel, engine = (self._frames[n] for n in PLANT_FRAMES)
        k = self.cycles.update(raw_cycle)
        raw = [int(c) for c in (pulses["PulsesInputShaft"], pulses["PulsesOutputShaft"], wheel["PulsesDrivenWheel"])]
        w = [sp.update(c, raw_cycle) for sp, c in zip(self.speeds, raw)]
        if w[0] is None:   # first cycle: no counter difference yet
            w = [0.0, 0.0, 0.0]
        theta = [sp.angle for sp in self.speeds]
        meas = Measurements(
            cycle=k, t=k * self.loop_time, w_1=w[0], w_2=w[1], w_wf=w[2],
            theta_1=theta[0], theta_2=theta[1], theta_wf=theta[2], T_e=engine["EngineTorque"],
            P_c1=engine["PressureC1"], P_c2=engine["PressureC2"],
            T_s=wheel["OutputShaftTorque"] if wheel["TorqueSensorValid"] else None)
        if self.estimator_name == "true":
            meas.truth_A_o = self._truth["TruthAcceleration"][1]["A_o"]
            meas.truth_T_s = self._truth["TruthShaftTorques"][1]["T_s"]
        return meas

    def _quality(self, meas):
        if self.estimator_name == "true":
            return meas.truth_A_o if self.quality == "accel" else meas.truth_T_s
        if self.estimator_name == "sensor":
            return meas.T_s
        if self.speeds[1].speed is None:
            return None   # no counter difference yet: a speed of 0 would start the estimator with a huge step
        if self.nn is not None:
            # omega_e is not on the bus: with the converter locked the TCU uses w_1 (see tcu/nn.py)
            return self.nn.update(meas.w_1, meas.w_1, meas.w_2, meas.w_wf, meas.P_c1, meas.P_c2, meas.T_e)["T_s"]
        return self.estimator.update(meas.w_2)

    def _control(self, raw_cycle):
        t0 = time.perf_counter()
        meas = self._measurements(raw_cycle)
        quality = self._quality(meas)
        if self._request is not None and counter_delta(raw_cycle, self._request[2]) >= 0:
            target, counter, _ = self._request
            self._request = None
            accepted, reason = self.strategy.request_shift(target, meas)
            self._request_echo = counter
            if accepted:
                self._faults &= ~FaultFlag.RequestRejected
            else:
                self._faults |= FaultFlag.RequestRejected
                self.log(f"tcu: shift request {counter} to gear {target} rejected at cycle {meas.cycle}: {reason}")
        commands, status = self.strategy.update(meas, quality)
        self._check_faults()
        self._compute.append(time.perf_counter() - t0)
        self.port.send("TcuPressureCmd", {"P_d1": commands.P_d1, "P_d2": commands.P_d2, "CycleEcho": raw_cycle})
        self._send_status(raw_cycle, status)
        self.last = (meas, commands, status)
        self.summary.cycles += 1

    def _check_faults(self):
        rejected = self.port.rejected()
        if rejected > self._rejected_before:
            self._faults |= FaultFlag.PlantFrameE2E
        self._rejected_before = rejected
        receiver = self.port.receiver
        receiver.end_cycle()
        if any(receiver.timed_out(n) for n in PLANT_FRAMES):
            self._faults |= FaultFlag.PlantFrameTimeout
            self.summary.deadline_misses += 1

    def _send_status(self, raw_cycle, st):
        send = self.port.send
        send("TcuStatus", {"CycleEcho": raw_cycle, "Gear": st.gear, "TargetGear": st.target_gear,
                           "ShiftPhase": int(st.phase), "Trigger1": int(st.trigger_1), "Trigger2": int(st.trigger_2),
                           "Trigger3": int(st.trigger_3), "FaultFlags": int(self._faults | FaultFlag(st.fault)),
                           "RequestEcho": self._request_echo, "w_2d": st.w_2d})
        if self.quality == "accel":
            send("TcuControl", {"QualityKind": int(QualityKind.OutputAcceleration), "S_2": st.S_2,
                                "QualityAccel": st.quality, "DesiredAccel": st.desired, "S_1Accel": st.S_1})
        else:
            send("TcuControl", {"QualityKind": int(QualityKind.OutputShaftTorque), "S_2": st.S_2,
                                "QualityTorque": st.quality, "DesiredTorque": st.desired, "S_1Torque": st.S_1})
        if self.estimator is not None:
            r = self.estimator.record
            send("TcuEstimator", {"AccelBaseline": r.A_tilde, "AccelEstimate": r.A_hat,
                                  "EstimatorControl": r.u, "EstimatorError": r.e})
            send("TcuFuzzy", {"MembershipSmall": r.mem_S, "MembershipMedium": r.mem_M,
                              "MembershipBig": r.mem_B, "FilterBandwidth": r.c})
        if self.nn is not None:
            T = self.nn.torques
            send("TcuTorqueEstimate", {"T_s_est": T["T_s"], "T_i_est": T["T_i"], "T_c1_est": T["T_c1"],
                                       "T_c2_est": T["T_c2"]})

    def finish(self):
        s = self.summary.take_counts(self.port)
        s.compute_ms = percentiles_ms(self._compute)
        s.latency_ms = percentiles_ms(self._latency)
        return s

    @property
    def phase(self):
        return self.last[2].phase if self.last else ShiftPhase.IDLE

