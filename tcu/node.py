"""The TCU node: strategies and estimators behind a python-can ``Bus``, frames only.

Each plant cycle k arrives as the protected sensor frames of the calibration's
sensor kind (``Contract.sensor_frames``), each stamped ``PlantCycle`` = k; a
frame of another kind is refused with a :class:`~shiftbench.errors.ParameterError`
naming both kinds (the plant and the calibration disagree).  When all of the
cycle's frames are in (and, in the ideal mode, the truth sample of the same
instant), the node turns the sensor signals into speeds and shaft angles
(:class:`~.speed.ShaftSpeeds`), forms
the quality indicator from its :class:`~.quality.QualitySource`, runs the
strategy and answers ``TcuPressureCmd`` echoing k, then its status frames.
Shift requests (``BenchShiftRequest``) take effect at their ``AtCycle``.  The
node never reads truth except for ``--estimator true`` (the thesis's "known
true acceleration/torque").  Right after its first command it describes itself
on ``TcuProvenance`` (calibration, strategy, quality source, adaptation).

A cycle whose frames do not all come is answered with what came, the missing
frames' last values standing in for them: when a frame of a later cycle
arrives, or ``partial_wait`` s after the cycle's first frame (in-process
lockstep: as soon as nothing more is queued; docs/time.md).  A frame of a cycle already
answered is late and dropped (counted in ``late``).  What each cycle showed goes
to the fault memory (:class:`~.safety.Safety`); its changes are sent as
``TcuFaultMemory`` frames and the strategy reacts while an entry is active.

Shift-to-shift adaptation (:mod:`.adaptation`): the node feeds every cycle to its
:class:`~.adaptation.Adaptation`, runs each shift on the calibration it gives
(the learned fill time and friction with ``--adapt``) and reports it on
``TcuAdaptation``.  A test-cell reset (``BenchReset``) restarts the shift state
(a new strategy in first gear) at its ``AtCycle`` and keeps the memory.
"""
from __future__ import annotations

import dataclasses
import time

from ..dbc.counters import Unwrapper, counter_delta
from ..dbc.enums import SENSOR_KINDS, FaultFlag, QualityKind, RejectReason
from ..dbc.spec import contract
from ..errors import ParameterError
from ..port import NodeSummary, Port, percentiles_ms
from .adaptation import Adaptation
from .calibration import Calibration
from .quality import make_source
from .safety import Safety
from .signals import Measurements, ShiftPhase
from .speed import ShaftSpeeds
from .strategies import make_strategy

__all__ = ["TcuNode", "TcuSummary", "consumed_frames", "plant_frames", "TRUTH_FRAMES"]

TRUTH_FRAMES = ("TruthAcceleration", "TruthShaftTorques")
#: reject reasons of a frame that arrived corrupt (not merely repeated or out of sequence)
CORRUPT = frozenset({RejectReason.WRONGCRC, RejectReason.DLC, RejectReason.RANGE, RejectReason.DECODE,
                     RejectReason.SECOC_MAC, RejectReason.SECOC_FRESHNESS, RejectReason.SECOC_UNSECURED})


def plant_frames(c) -> tuple:
    """The plant's cyclic frames of every sensor kind in contract ``c`` (a TCU hears them all, to refuse
    another kind's)."""
    return tuple(dict.fromkeys(n for kind in SENSOR_KINDS for n in c.sensor_frames(kind)))


def consumed_frames(estimator):
    """The frames a TCU with this quality source listens to (truth only in the ideal mode)."""
    return plant_frames(contract()) + ("BenchShiftRequest", "BenchReset") + (TRUTH_FRAMES if estimator == "true" else ())


@dataclasses.dataclass
class TcuSummary(NodeSummary):
    deadline_misses: int = 0
    compute_ms: dict = dataclasses.field(default_factory=dict)   # strategy + estimator per cycle
    latency_ms: dict = dataclasses.field(default_factory=dict)   # last plant frame in -> command out
    lost: dict = dataclasses.field(default_factory=dict)      # plant frame -> cycles answered or skipped without it
    late: dict = dataclasses.field(default_factory=dict)      # plant frame -> frames of a cycle already answered
    faults: dict = dataclasses.field(default_factory=dict)    # fault code -> (count, first cycle, last cycle, active)

    def line(self):
        text = self.head("tcu", self.deadline_misses)
        if any(self.lost.values()) or any(self.late.values()):
            text += f", {sum(self.lost.values())} plant frames lost, {sum(self.late.values())} late"
        if self.faults:
            text += f", fault memory {len(self.faults)} entries ({sum(a for *_, a in self.faults.values())} active)"
        if self.compute_ms:
            text += ", compute p50/p99/max {p50:.3f}/{p99:.3f}/{max:.3f} ms".format(**self.compute_ms)
        if self.latency_ms:
            text += ", rx->tx p50/p99/max {p50:.3f}/{p99:.3f}/{max:.3f} ms".format(**self.latency_ms)
        return text


class TcuNode:
    """The TCU behind a :class:`Port`; ``handle`` each accepted frame, or ``service`` the bus.

    ``truth_source``: where the ideal mode (``estimator='true'``) reads the truth
    frames when they travel apart from the control frames (a second bus, or a
    ``can.BufferedReader`` fed from one); ``loop_time`` and ``truth_per_cycle``
    default to the contract's cycle times; ``adaptation``: its
    :class:`~.adaptation.Adaptation` (default: off, detecting only).
    """

    def __init__(self, port: Port, strategy: str = "hybrid", quality: str = "accel", estimator: str = "true",
                 calibration: Calibration | None = None, loop_time: float | None = None,
                 truth_per_cycle: int | None = None, log=print, nn_weights=None, truth_source=None,
                 adaptation: Adaptation | None = None, partial_wait: float = 0.0):
        self.port = port
        self.cal = calibration or Calibration()
        c = port.contract
        self.loop_time = loop_time = loop_time or c.loop_time
        self.truth_per_cycle = truth_per_cycle or max(1, round(loop_time / c.truth_sample_time))
        self.quality = quality
        self.source = make_source(estimator, quality, loop_time, nn_weights, self.cal.sensor_kind)
        self.strategy = make_strategy(strategy, quality, self.cal, loop_time)
        self.adaptation = adaptation or Adaptation(self.cal, loop_time)
        self._reset = None         # raw plant cycle of a pending test-cell reset
        self.truth_source = truth_source
        self.log = log
        self.kind = self.cal.sensor_kind
        self.plant_frames = tuple(c.sensor_frames(self.kind))
        self._foreign = {n: " or ".join(c.spec(n).sensor_kinds) for n in plant_frames(c) if n not in self.plant_frames}
        self.speeds = ShaftSpeeds(self.kind, self.cal.teeth, loop_time)
        self.cycles = Unwrapper(16)
        self.partial_wait = partial_wait
        self._frames = {}          # plant frame name -> signals of the cycle being collected
        self._pending = None       # raw cycle being collected (None: none)
        self._pending_since = 0.0  # monotonic time its first frame came
        self._repeat = set()       # frames of the answered cycle heard again (a plant re-publishing it)
        self._valid = {}           # plant frame name -> its newest valid signals (they stand in for a missing one)
        self._truth = {}           # truth frame name -> (unwrapped sample index, signals)
        self._request = None       # (target gear, request counter, at cycle)
        self._request_echo = 0
        self._answered = None      # raw cycle last answered
        self._faults = FaultFlag(0)
        self._rejected_before = {}    # (plant frame, reject reason) -> count at the last cycle
        self._compute = []
        self._latency = []
        self.summary = TcuSummary(lost=dict.fromkeys(self.plant_frames, 0), late=dict.fromkeys(self.plant_frames, 0))
        self.last = None           # (Measurements, Commands, ShiftStatus) of the last cycle
        spec = c.spec
        self.safety = Safety(self.cal, loop_time, {n: (spec(n).frame_id, spec(n).cycle_time) for n in self.plant_frames},
                             {n: spec(n).frame_id for n in consumed_frames(estimator) if n not in TRUTH_FRAMES})
        self.refused = 0           # shift requests refused
        port.announce()            # the SecOC session shift requests must carry (SecOC on)

    # --- frames -----------------------------------------------------------------------------------
    def handle(self, frame) -> bool:
        """Take one accepted frame; True when it completed a cycle (the command was sent)."""
        name, s = frame.name, frame.signals
        if name == "BenchShiftRequest":
            self._request = (int(s["TargetGear"]), int(s["RequestCounter"]), int(s["AtCycle"]))
            return False
        if name == "BenchReset":
            self._reset = int(s["AtCycle"])
            return False
        if name in TRUTH_FRAMES:
            self._truth[name] = (s["SampleIndex"], s)
            return self._try_cycle()
        if name in self._foreign:
            raise ParameterError(f"{name} frames are {self._foreign[name]} sensors, but the TCU's calibration "
                                 f"expects {self.kind} (Calibration.sensor_kind; --sensors sets plant and TCU alike)")
        raw = int(s["PlantCycle"])
        done = False
        if self._answered is not None and counter_delta(raw, self._answered) <= 0:
            if raw != self._answered:
                self.summary.late[name] += 1            # a frame of a cycle long answered
                return False
            self._repeat.add(name)
            if len(self._repeat) == len(self.plant_frames):
                # the plant re-published a cycle it is still waiting on (start-up): answer it again, unchanged
                self.port.send("TcuPressureCmd", {"P_d1": self.last[1].P_d1, "P_d2": self.last[1].P_d2,
                                                  "CycleEcho": raw})
                self._repeat = set()
            return False
        if self._pending is not None and raw != self._pending:
            done = self._complete()                      # a later cycle began: answer this one with what came
            if not done:                                 # nothing yet to stand in for a lost frame (the first
                for n in self.plant_frames:              # cycles): that cycle goes unanswered, its frames lost
                    self.summary.lost[n] += n not in self._frames
                self._frames, self._pending = {}, None
        if self._pending is None:
            self._pending, self._pending_since = raw, time.monotonic()
            self.summary.late.update({n: self.summary.late[n] + 1 for n in self._repeat})
            self._repeat = set()
        self._frames[name] = s
        self._valid[name] = s
        return self._try_cycle() or done

    def _try_cycle(self):
        """Answer the cycle being collected once all its frames (and its truth, in the ideal mode) are in."""
        if self._pending is None or len(self._frames) < len(self.plant_frames):
            return False
        if self.source.reads_truth:
            want = (self._pending * self.truth_per_cycle) % 65536
            if any(self._truth.get(n, (None,))[0] != want for n in TRUTH_FRAMES):
                return False
        return self._complete()

    def _complete(self):
        """Run the control cycle of the cycle being collected (frames missing: their last valid values)."""
        raw = self._pending
        if any(n not in self._valid for n in self.plant_frames) or (
                self.source.reads_truth and any(n not in self._truth for n in TRUTH_FRAMES)):
            return False   # nothing yet to stand in for a frame that never came: wait for it
        t_rx = time.perf_counter()
        self._control(raw)
        self._latency.append(time.perf_counter() - t_rx)
        self._frames = {}
        self._pending = None
        self._answered = raw
        return True

    def service(self, timeout: float = 0.0) -> int:
        """Handle frames until none arrives within ``timeout`` s; returns the cycles completed.

        With a separate truth source, its frames are taken first and the control
        bus is polled in short slices, so neither waits on the other.
        """
        done = 0
        if self.truth_source is None:
            return self._drain(timeout)
        while True:
            done += self._drain(0.0, self.truth_source)
            got = self._drain(min(timeout, 0.25 * self.loop_time))
            done += got
            timeout -= 0.25 * self.loop_time
            if not got and timeout <= 0:
                return done + self._drain(0.0, self.truth_source)

    def _drain(self, timeout, bus=None):
        """Handle frames until none comes within ``timeout`` s; a cycle missing frames is answered
        ``partial_wait`` s after its first frame (at once with nothing more queued, for 0)."""
        done = 0
        while True:
            wait = timeout
            if self._pending is not None and bus is None:
                wait = min(timeout, max(0.0, self._pending_since + self.partial_wait - time.monotonic()))
            frame = self.port.recv(wait, bus)
            if frame is not None:
                done += self.handle(frame)
                continue
            if self._pending is not None and bus is None and \
                    time.monotonic() >= self._pending_since + self.partial_wait and self._complete():
                done += 1
                continue
            return done

    # --- one control cycle ------------------------------------------------------------------------
    def _measurements(self, raw_cycle):
        s, fresh = {}, set()
        for name in self.plant_frames:   # the kind's frames of one cycle: no signal name twice but PlantCycle
            frame = self._frames.get(name)
            if frame is not None:
                fresh.update(frame)
            s.update(frame if frame is not None else self._valid[name])   # a missing frame: its last values
        k = self.cycles.update(raw_cycle)
        # a pick-up whose frame is missing keeps its speed, its angle runs on at it (ShaftSpeeds.update)
        w = [0.0 if v is None else v for v in self.speeds.update(s, raw_cycle, fresh)]   # None: no speed known yet
        theta = self.speeds.angles
        meas = Measurements(
            cycle=k, t=k * self.loop_time, w_1=w[0], w_2=w[1], w_wf=w[2],
            theta_1=theta[0], theta_2=theta[1], theta_wf=theta[2], T_e=s["EngineTorque"],
            P_c1=s["PressureC1"], P_c2=s["PressureC2"],
            T_s=s["OutputShaftTorque"] if s["TorqueSensorValid"] else None)
        if self.source.reads_truth:
            meas.truth_A_o = self._truth["TruthAcceleration"][1]["A_o"]
            meas.truth_T_s = self._truth["TruthShaftTorques"][1]["T_s"]
        return meas

    def provenance(self) -> dict:
        """What this TCU runs with, for ``TcuProvenance``."""
        from .. import __version__
        return {"node": "tcu", "shiftbench": __version__, "Calibration": self.cal.summary(),
                "strategy": self.strategy.name, **self.source.describe(), "adaptation": self.adaptation.describe(),
                "run": {"loop_time": self.loop_time, "truth_per_cycle": self.truth_per_cycle}}

    def _control(self, raw_cycle):
        t0 = time.perf_counter()
        skipped = counter_delta(raw_cycle, self._answered) - 1 if self._answered is not None else 0
        meas = self._measurements(raw_cycle)
        quality = self.source.value(meas, self.speeds.ready)
        reset = self._reset is not None and counter_delta(raw_cycle, self._reset) >= 0
        if reset:
            # the test cell put the powertrain back in first gear: a new shift state, the same memory; the
            # fault monitors start afresh (the step is the test cell's, not a fault)
            self._reset = None
            self.adaptation.interrupt()
            self.strategy = make_strategy(self.strategy.name, self.quality, self.cal, self.loop_time)
            self.safety.restart()
        faults = self._monitor(meas, skipped, reset)
        if self._request is not None and counter_delta(raw_cycle, self._request[2]) >= 0:
            target, counter, _ = self._request
            self._request = None
            self.strategy.cal = self.adaptation.calibration()   # the learned values, for the shift it may start
            accepted, reason = self.strategy.request_shift(target, meas, faults)
            self._request_echo = counter
            if accepted:
                self._faults &= ~FaultFlag.RequestRejected
            else:
                self.refused += 1
                self._faults |= FaultFlag.RequestRejected
                self.log(f"tcu: shift request {counter} to gear {target} rejected at cycle {meas.cycle}: {reason}")
        timeouts_before = self.strategy.status.fault & FaultFlag.ShiftTimeout
        commands, status = self.strategy.update(meas, quality, faults)
        self.adaptation.observe(meas, commands, status)
        if status.fault & FaultFlag.ShiftTimeout and not timeouts_before:
            self._report(self.safety.supervisor_timeout(meas.cycle))
        self._compute.append(time.perf_counter() - t0)
        self.port.send("TcuPressureCmd", {"P_d1": commands.P_d1, "P_d2": commands.P_d2, "CycleEcho": raw_cycle})
        self._send_status(raw_cycle, status)
        if self.last is None:   # after the first command, which a real-time plant awaits within its cycle
            self.port.describe("TcuProvenance", self.provenance())
        self.last = (meas, commands, status)
        self.summary.cycles += 1

    def _monitor(self, meas, skipped, reset=False):
        """Feed this cycle to the fault memory; the codes of the active entries (the strategy reacts to them).

        ``reset``: a test-cell reset took effect this cycle (the commands before it do not explain the
        pressures after it)."""
        fresh = {n: n in self._frames for n in self.plant_frames}
        for n, f in fresh.items():
            self.summary.lost[n] += skipped + (not f)
        corrupt = self._check_faults()
        ready = all(fresh.values()) and self.speeds.sensors[0].speed is not None
        applied = (self.last[1].P_d1, self.last[1].P_d2) if self.last is not None and not reset else None
        self._report(self.safety.update(meas.cycle, fresh, corrupt, meas, applied, ready, all(fresh.values()),
                                        skipped))
        if self.safety.pressure_off():
            self._faults |= FaultFlag.PressureImplausible
        else:
            self._faults &= ~FaultFlag.PressureImplausible
        if self.safety.speed_off():
            self._faults |= FaultFlag.SpeedImplausible
        else:
            self._faults &= ~FaultFlag.SpeedImplausible
        return self.safety.active

    def _report(self, changed):
        """A TcuFaultMemory frame for each fault-memory entry that changed (its newest state)."""
        for code in changed:
            e = self.safety.memory.entries[code]
            self.summary.faults[code] = (e.count, e.first, e.last, e.active)
            self.port.send("TcuFaultMemory", {"Code": code, "Count": min(e.count, 255), "FirstCycle": e.first,
                                              "LastCycle": e.last, "Active": int(e.active)})

    def _check_faults(self):
        """The plant-frame fault bits of this cycle: what the plant's own frames showed since the last one.

        Frames of other IDs (unknown, not read here, or a flood of them) are counted by the
        receiver and are no fault of the plant's frames.  Returns the corrupt frames of each
        consumed message since the last cycle (the fault memory's frame-error monitor).
        """
        receiver = self.port.receiver
        watched = self.safety.watched
        counts = {(name, reason): n for name in watched for reason, n in receiver.rejects.get(name, {}).items()}
        new = {key: n - self._rejected_before.get(key, 0) for key, n in counts.items()
               if n > self._rejected_before.get(key, 0)}
        self._rejected_before = counts
        self._faults &= ~FaultFlag.plant_frame()
        plant = [RejectReason(r) for (name, r) in new if name in self.plant_frames]
        if any(r.e2e for r in plant):
            self._faults |= FaultFlag.PlantFrameE2E
        if any(not r.e2e for r in plant):
            self._faults |= FaultFlag.PlantFrameInvalid
        receiver.end_cycle()
        if any(receiver.timed_out(n) for n in self.plant_frames):
            self._faults |= FaultFlag.PlantFrameTimeout
            self.summary.deadline_misses += 1
        corrupt = dict.fromkeys(watched, 0)
        for (name, reason), n in new.items():
            if RejectReason(reason) in CORRUPT:
                corrupt[name] += n
        return corrupt

    def _send_status(self, raw_cycle, st):
        send = self.port.send
        send("TcuStatus", {"CycleEcho": raw_cycle, "Gear": st.gear, "TargetGear": st.target_gear,
                           "ShiftPhase": int(st.phase), "Trigger1": int(st.trigger_1), "Trigger2": int(st.trigger_2),
                           "Trigger3": int(st.trigger_3), "FaultFlags": int(self._faults | FaultFlag(st.fault)),
                           "RequestEcho": self._request_echo, "w_2d": st.w_2d, "SafeState": int(st.safe_state)})
        send("TcuAdaptation", self.adaptation.signals())
        if self.quality == "accel":
            send("TcuControl", {"QualityKind": int(QualityKind.OutputAcceleration), "S_2": st.S_2,
                                "QualityAccel": st.quality, "DesiredAccel": st.desired, "S_1Accel": st.S_1})
        else:
            send("TcuControl", {"QualityKind": int(QualityKind.OutputShaftTorque), "S_2": st.S_2,
                                "QualityTorque": st.quality, "DesiredTorque": st.desired, "S_1Torque": st.S_1})
        for name, signals in self.source.status_frames():
            send(name, signals)

    def finish(self):
        s = self.summary.take_counts(self.port)
        s.compute_ms = percentiles_ms(self._compute)
        s.latency_ms = percentiles_ms(self._latency)
        return s

    @property
    def phase(self):
        return self.last[2].phase if self.last else ShiftPhase.IDLE

