"""The TCU node: strategies and estimators behind a python-can ``Bus``, frames only.

Each plant cycle k arrives as the protected sensor frames of the calibration's
sensor kind and the engine controller's status (``Contract.sensor_frames``), each
stamped ``PlantCycle`` = k; a frame of another kind is refused with a
:class:`~shiftbench.errors.ParameterError` naming both kinds (the plant and the calibration disagree).  When all of the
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

Torque intervention (``Calibration.torque_cut`` > 0; once the contract has the frames): the
strategy's request goes out as ``TcuTorqueRequest`` every cycle (type None between requests); an
``EcmTorqueStatus`` saying Denied or TimedOut while one is active ends the intervention for the
rest of the shift, logged, and the shift goes on on clutch pressure alone.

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
from ..dbc.enums import (SENSOR_KINDS, CommandState, FaultFlag, InterventionState, Lever, QualityKind, RejectReason,
                         TorqueRequestType, gear_code, pair_code)
from ..dbc.spec import contract
from ..errors import ParameterError
from ..gearbox import NEUTRAL, REVERSE
from ..port import NodeSummary, Port, percentiles_ms
from .adaptation import Adaptation
from .calibration import Calibration
from .quality import make_source
from .safety import Safety
from .signals import Measurements, ShiftPhase
from .speed import ShaftSpeeds
from .schedule import GearSelector
from .transmission import Transmission

__all__ = ["TcuNode", "TcuSummary", "consumed_frames", "plant_frames", "TRUTH_FRAMES"]

TRUTH_FRAMES = ("TruthAcceleration", "TruthShaftTorques")
#: the plant's command watchdog: which cycles it ran without the TCU's command (the adaptation's missed cycles)
PLANT_COMMAND_STATE = "PlantCommandState"
#: the engine controller's answer to the TCU's torque requests (TcuTorqueRequest)
ECM_TORQUE_STATUS = "EcmTorqueStatus"
#: lever positions in which first gear's element is opened (the launch control's NEUTRAL): P and N, and R (reverse
#: engages from there, at standstill, on a gearbox with a reverse: :class:`~.transmission.Transmission`)
NEUTRAL_LEVERS = (Lever.P, Lever.N, Lever.R)
#: reject reasons of a frame that arrived corrupt (not merely repeated or out of sequence)
CORRUPT = frozenset({RejectReason.WRONGCRC, RejectReason.DLC, RejectReason.FORMAT, RejectReason.RANGE,
                     RejectReason.DECODE, RejectReason.SECOC_MAC, RejectReason.SECOC_FRESHNESS,
                     RejectReason.SECOC_UNSECURED})


def plant_frames(c) -> tuple:
    """The plant's cyclic frames of every sensor kind in contract ``c`` (a TCU hears them all, to refuse
    another kind's)."""
    return tuple(dict.fromkeys(n for kind in SENSOR_KINDS for n in c.sensor_frames(kind)))


def consumed_frames(estimator):
    """The frames a TCU with this quality source listens to (truth only in the ideal mode)."""
    c = contract()
    plant = plant_frames(c)
    # the frames of issue 22's engine controller and driver, once the contract has them
    extra = tuple(n for n in ("BenchDriver", ECM_TORQUE_STATUS) if n in c.by_name and n not in plant)
    return plant + ("BenchShiftRequest", "BenchReset", PLANT_COMMAND_STATE) + extra + (
        TRUTH_FRAMES if estimator == "true" else ())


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
    :class:`~.adaptation.Adaptation` (default: off, detecting only); ``gap_after`` (s, real time): a gap
    between two answered cycles longer than this is a deadline miss, counted and said when the plant is
    back (a plant that has stopped is not one).  ``gearbox`` (the TCU's belief), ``gear``, ``shift_types``:
    its :class:`~.transmission.Transmission`'s (default: the thesis's two-speed in first gear, its one 1-2 upshift).
    ``schedule``: a :class:`~.schedule.ShiftSchedule` the TCU runs (every shift type on): each cycle without a
    shift under way its :class:`~.schedule.GearSelector` picks the gear from :attr:`driver` (``BenchDriver``:
    pedal, brake, lever, tiptronic counters) and the output speed, and requests the single step towards it
    (the lever's neutral and reverse are the transmission's garage shifts, not requested shifts); with a
    schedule a requested gear that the output speed forbids is refused.  ``launch``: first gear's element is the
    launch clutch (:mod:`.launch`: the car starts from standstill and stops again on it, the pedal from
    ``BenchDriver``; no shift while it launches); off by default (the thesis's runs hold first gear);
    ``standing``: its start is from standstill (the element open), not on the move.
    """

    def __init__(self, port: Port, strategy: str = "hybrid", quality: str = "accel", estimator: str = "true",
                 calibration: Calibration | None = None, loop_time: float | None = None,
                 truth_per_cycle: int | None = None, log=print, nn_weights=None, truth_source=None,
                 adaptation: Adaptation | None = None, partial_wait: float = 0.0, gap_after: float | None = None,
                 gearbox=None, gear: int = 1, shift_types: bool = False, schedule=None, launch: bool = False,
                 standing: bool = False):
        self.port = port
        self.cal = calibration or Calibration()
        c = port.contract
        self.loop_time = loop_time = loop_time or c.loop_time
        self.truth_per_cycle = truth_per_cycle or max(1, round(loop_time / c.truth_sample_time))
        self.quality = quality
        self.source = make_source(estimator, quality, loop_time, nn_weights, self.cal.sensor_kind)
        self._transmission = dict(gearbox=gearbox, gear=gear, shift_types=shift_types or schedule is not None,
                                  launch=launch, standing=standing,
                                  **({} if schedule is None else {"reverse_speed": schedule.reverse_speed}))
        self.gearbox, self.schedule = gearbox, schedule
        self.selector = None
        if schedule is not None:
            ratios = gearbox.ratios if gearbox is not None else (self.cal.R_1, self.cal.R_2)
            self.selector = GearSelector(schedule, ratios)
        #: the driver's inputs, the signals of the last BenchDriver frame (until one comes: pedal released, D)
        self.driver = {"Pedal": 0.0, "Brake": 0.0, "Lever": int(Lever.D), "TipUp": 0, "TipDown": 0}
        self.adaptation = adaptation or Adaptation(self.cal, loop_time, gearbox=gearbox)
        if self.adaptation.gearbox != gearbox:   # its cells are the elements of the gearbox the TCU shifts
            raise ParameterError("the TCU's adaptation was made for another gearbox than the TCU's")
        # each shift starts on its pair's calibration with the learned values of its elements
        self._transmission["calibrate"] = self.adaptation.calibration
        self.strategy = Transmission(strategy, quality, self.cal, loop_time, **self._transmission)
        # the contract's command names the pair its pressures are for (N-speed gearboxes)
        self._names_pair = "ActivePair" in c.spec("TcuPressureCmd").payload
        self._sent_pair = self.strategy.active_pair   # the pair of the last command sent
        # torque intervention: the request goes out every cycle once the contract has the frame
        self._requests_torque = "TcuTorqueRequest" in c.by_name
        self._torque_counter = 0
        self._intervention_state = InterventionState.None_   # EcmTorqueStatus.InterventionState, last heard
        self._request_type = TorqueRequestType.None_   # of the last TcuTorqueRequest
        self._reset = None         # raw plant cycle of a pending test-cell reset
        self.truth_source = truth_source
        self.log = log
        self.kind = self.cal.sensor_kind
        self.plant_frames = tuple(c.sensor_frames(self.kind))
        self._foreign = {n: " or ".join(c.spec(n).sensor_kinds) for n in plant_frames(c) if n not in self.plant_frames}
        self.speeds = ShaftSpeeds(self.kind, self.cal.teeth, loop_time)
        self.cycles = Unwrapper(16)
        self.partial_wait = partial_wait
        self.gap_after = gap_after
        self.answered_at = None    # monotonic time the last cycle was answered
        self._frames = {}          # plant frame name -> signals of the cycle being collected
        self._pending = None       # raw cycle being collected (None: none)
        self._pending_since = 0.0  # monotonic time its first frame came
        self._repeat = set()       # frames of the answered cycle heard again (a plant re-publishing it)
        self._valid = {}           # plant frame name -> its newest valid signals (they stand in for a missing one)
        self._truth = {}           # truth frame name -> (unwrapped sample index, signals)
        self._standing = False     # every frame has a stand-in (_stand_ins)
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
        # corrupt frames count against the TCU's inputs, the plant's frames; a refused request or reset changes
        # nothing here, and must not make a forger's three frames abort a shift
        self.safety = Safety(self.cal, loop_time, {n: (spec(n).frame_id, spec(n).cycle_time) for n in self.plant_frames},
                             {n: spec(n).frame_id for n in self.plant_frames},
                             refill=gearbox is not None and gearbox.refill)
        self.refused = 0           # shift requests refused
        self.diagnostics = None    # a UDS endpoint (tcu/uds.py): told the end of each cycle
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
        if name == "BenchDriver":
            self.driver = {k: s[k] for k in self.driver}
            return False
        if name == ECM_TORQUE_STATUS and name not in self.plant_frames:
            self._intervention_state = InterventionState(int(s["InterventionState"]))
            return False
        if name == PLANT_COMMAND_STATE:
            raw = int(s["PlantCycle"])
            cycle = raw if self.cycles.value is None else self.cycles.value + counter_delta(raw, self.cycles.raw)
            self.adaptation.plant_commands(cycle, int(s["State"]) == CommandState.Fresh, int(s["StaleCycles"]))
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
                self._send_command(self.last[1], raw)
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

    def _stand_ins(self) -> bool:
        """Whether every frame of a cycle has a value to stand in for it if it does not come (its last valid one).

        Once true it stays true (values are replaced, never removed): asked for every frame, it is checked only
        until then."""
        if not self._standing:
            self._standing = all(n in self._valid for n in self.plant_frames) and (
                not self.source.reads_truth or all(n in self._truth for n in TRUTH_FRAMES))
        return self._standing

    def _complete(self):
        """Run the control cycle of the cycle being collected (frames missing: their last valid values)."""
        raw = self._pending
        if not self._stand_ins():
            return False   # nothing yet to stand in for a frame that never came: wait for it
        now = time.monotonic()
        if self.gap_after is not None and self.answered_at is not None and now - self.answered_at > self.gap_after:
            # the plant came back after a gap (one that has stopped is not a miss): a deadline miss
            self.summary.deadline_misses += 1
            self.log(f"tcu: no plant cycle for {1e3 * (now - self.answered_at):.0f} ms before cycle "
                     f"{self.summary.cycles}")
        self.answered_at = now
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
        ``partial_wait`` s after its first frame (at once with nothing more queued, for 0) -- when its
        missing frames have values to stand in for them: until then it waits for frames, ``timeout`` s."""
        done = 0
        while True:
            partial = self._pending is not None and bus is None and self._stand_ins()
            wait = timeout
            if partial:
                wait = min(timeout, max(0.0, self._pending_since + self.partial_wait - time.monotonic()))
            frame = self.port.recv(wait, bus)
            if frame is not None:
                done += self.handle(frame)
                continue
            if partial and time.monotonic() >= self._pending_since + self.partial_wait and self._complete():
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
            theta_1=theta[0], theta_2=theta[1], theta_wf=theta[2], T_e=s["EngineTorque"], w_e=s["EngineSpeed"],
            P_c1=s["PressureC1"], P_c2=s["PressureC2"],
            T_s=s["OutputShaftTorque"] if s["TorqueSensorValid"] else None)
        if self.source.reads_truth:
            meas.truth_A_o = self._truth["TruthAcceleration"][1]["A_o"]
            meas.truth_T_s = self._truth["TruthShaftTorques"][1]["T_s"]
        return meas

    def provenance(self) -> dict:
        """What this TCU runs with, for ``TcuProvenance``."""
        from .. import __version__
        extra = {}
        if self.gearbox is not None:
            extra["Gearbox"] = self.gearbox.summary()
        if self.schedule is not None:
            extra["ShiftSchedule"] = self.schedule.summary()
        return {"node": "tcu", "shiftbench": __version__, "Calibration": self.cal.summary(), **extra,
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
            self.strategy = Transmission(self.strategy.name, self.quality, self.cal, self.loop_time,
                                         **self._transmission)
            self._sent_pair = self.strategy.active_pair
            self.safety.restart()
        faults = self._monitor(meas, skipped, reset)
        if self._request is not None and counter_delta(raw_cycle, self._request[2]) >= 0:
            target, counter, _ = self._request
            self._request = None
            if self.selector is not None and 1 <= target <= self.schedule.gears and \
                    not self.selector.allowed(target, meas.w_2):
                accepted, reason = False, f"gear {target} would take the input above {self.schedule.overspeed} rad/s"
            else:
                accepted, reason = self.strategy.request_shift(target, meas, faults)
            self._request_echo = counter
            if accepted:
                self._faults &= ~FaultFlag.RequestRejected
            else:
                self.refused += 1
                self._faults |= FaultFlag.RequestRejected
                self.log(f"tcu: shift request {counter} to gear {target} rejected at cycle {meas.cycle}: {reason}")
        elif self.selector is not None and not self.strategy.status.phase.active and not faults and \
                self.speeds.ready and not self.strategy.launching and not self.strategy.rolling_neutral:
            # (before the speeds are measured the output would read 0: the engine-speed floor's downshift)
            self._schedule(meas, faults)
        timeouts_before = self.strategy.status.fault & FaultFlag.ShiftTimeout
        lever = int(self.driver["Lever"])
        # back from rolling neutral the gear of the schedule's lines at this speed engages (without a schedule: the
        # gear it left)
        drive_gear = (self.selector.scheduled_gear(meas.w_2, self.driver["Pedal"])
                      if self.selector is not None and self.strategy.rolling_neutral else None)
        commands, status = self.strategy.update(meas, quality, faults, self.driver["Pedal"],
                                                 self.speeds.sensors[0].speed is not None, lever in NEUTRAL_LEVERS,
                                                 lever == Lever.R, drive_gear)
        status = self._torque_intervention(meas, status)
        self.adaptation.observe(meas, commands, status, complete=len(self._frames) == len(self.plant_frames),
                                shift=self.strategy.current)
        if status.fault & FaultFlag.ShiftTimeout and not timeouts_before:
            self._report(self.safety.supervisor_timeout(meas.cycle))
        self._compute.append(time.perf_counter() - t0)
        self._send_command(commands, raw_cycle)
        if self._requests_torque:
            self._send_torque_request(status, raw_cycle)
        self._send_status(raw_cycle, status)
        if self.last is None:   # after the first command, which a real-time plant awaits within its cycle
            self.port.describe("TcuProvenance", self.provenance())
        self.last = (meas, commands, status)
        self.summary.cycles += 1
        if self.diagnostics is not None:
            self.diagnostics.after_cycle()

    def _schedule(self, meas, faults):
        """The shift schedule's step, if one is due: requested as a request of the TCU's own."""
        d = self.driver
        gear = self.strategy.gear
        target = self.selector.select(gear, meas.w_2, d["Pedal"], d["Brake"], int(d["Lever"]), int(d["TipUp"]),
                                      int(d["TipDown"]))
        if target != gear and target >= 1:
            accepted, reason = self.strategy.request_shift(target, meas, faults)
            if not accepted:
                self.log(f"tcu: scheduled shift {gear}-{target} not started at cycle {meas.cycle}: {reason}")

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

    def _torque_intervention(self, meas, status):
        """A denied or timed-out torque request: clutch pressure alone for the rest of the shift, logged."""
        state = self._intervention_state
        if ECM_TORQUE_STATUS in self._valid:   # one of the cycle's frames
            state = InterventionState(int(self._valid[ECM_TORQUE_STATUS]["InterventionState"]))
        if status.request_type and state in (InterventionState.Denied, InterventionState.TimedOut):
            self.strategy.current.refuse_intervention()
            self.log(f"tcu: torque request {'denied' if state == InterventionState.Denied else 'timed out'} at "
                     f"cycle {meas.cycle}: the shift goes on on clutch pressure alone")
            status.intervention_lost, status.request_type, status.torque_request = True, 0, 0.0
        return status

    def _send_command(self, commands, raw_cycle):
        signals = {"P_d1": commands.P_d1, "P_d2": commands.P_d2, "CycleEcho": raw_cycle}
        if self._names_pair:
            pair = self.strategy.active_pair
            signals["ActivePair"] = pair_code(pair)
            if pair != self._sent_pair and self.gearbox is not None:
                neutral = REVERSE in (pair, self._sent_pair) or self.strategy.current.status.gear == NEUTRAL
                self.safety.pressure.reseat(*self._slot_pressures(self._sent_pair, pair, neutral))
            self._sent_pair = pair
        self.port.send("TcuPressureCmd", signals)

    def _slot_pressures(self, old: int, new: int, neutral: bool = False) -> tuple:
        """The pressures (kPa) the elements of pair ``new``'s slots hold as the command that loads it goes out: a
        slot element of pair ``old`` keeps its modelled pressure, an element held in ``old`` enters at line
        pressure, any other one exhausted (as the plant moves them, docs/gearbox.md "Pair switching"; ``neutral``:
        the switch with no gear engaged, to and from reverse or from rolling neutral, a held one exhausted too);
        neutral (0) exhausts both."""
        if not old or not new:
            return 0.0, 0.0
        box, model = self.gearbox, self.safety.pressure
        modelled = (model.P_c1, model.P_c2)
        return tuple(modelled[source] if source in (0, 1) else box.line_pressure if source == "held" else 0.0
                     for source in box.slot_sources(old, new, neutral))

    def _send_torque_request(self, st, raw_cycle):
        """``TcuTorqueRequest`` of this cycle; ``RequestCounter`` counts the requests (a new one: a new type)."""
        if st.request_type and st.request_type != self._request_type:
            top = int(self.port.contract.spec("TcuTorqueRequest").ranges["RequestCounter"][1])
            self._torque_counter = (self._torque_counter + 1) % (top + 1)
        self._request_type = st.request_type
        self.port.send("TcuTorqueRequest", {"RequestedTorque": st.torque_request, "RequestType": st.request_type,
                                            "RequestCounter": self._torque_counter, "CycleEcho": raw_cycle})

    def _send_status(self, raw_cycle, st):
        send = self.port.send
        send("TcuStatus", {"CycleEcho": raw_cycle, "Gear": gear_code(st.gear), "TargetGear": gear_code(st.target_gear),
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

    def test_shift(self, target: int):
        """A shift request to ``target`` at the next plant cycle (UDS RoutineControl; the request echo kept)."""
        self._request = (target, self._request_echo, (self._answered + 1) % 65536)

    def finish(self):
        s = self.summary.take_counts(self.port)
        s.compute_ms = percentiles_ms(self._compute)
        s.latency_ms = percentiles_ms(self._latency)
        return s

    @property
    def phase(self):
        return self.last[2].phase if self.last else ShiftPhase.IDLE

