"""The plant node: the powertrain model as a CAN node (a thin adapter to a python-can ``Bus``).

Per cycle k (loop time dt) the node publishes the sensor frames of the state
at t = k dt (those of its sensor kind, ``Contract.sensor_frames``: e.g.
``PlantEdges*``, ``PlantTorqueSensor`` and ``PlantPressures`` for
``edge-time``, each stamped ``PlantCycle`` = k), and the engine controller it runs
(:class:`~.ecm_node.EcmNode`, a node of its own on this process's bus attachment) its
``EcmEngineStatus`` (the engine torque and the mean engine speed of the cycle before) and
``EcmTorqueStatus``; the node takes the TCU's ``TcuPressureCmd`` that echoes k, integrates
[k dt, (k+1) dt] with it at the engine torque the engine controller sets and
publishes the truth samples of that interval (``SampleIndex`` n, t = n dt /
truth_per_cycle; with the fuel burnt so far, ``TruthFuel``, and the gearbox's state, ``TruthGearbox``).  The sensors are read once per cycle from the kernel's samples
of the interval (angles and speeds at most every truth sample time of the
contract, 4 ms), so a cycle published again (start-up) repeats its values.

Before cycle 0 the node describes itself on ``PlantProvenance`` (its parameter
sets, loop time, initial speed; see :mod:`shiftbench.dbc.provenance`).

A series of shifts (``BenchReset``, a test-cell reset): from the cycle the frame
names, the node integrates from the quasi-steady first-gear state at its initial
speed with the parameters of the shift it names (``PlantParams.for_shift``: the
drifting fill time and friction); the shaft angles (the sensors' wheels), time
and the energy and mode-switch counters carry on.

* **lockstep** (:meth:`PlantNode.run_lockstep`): waits for the command that
  echoes k (cycle 0 and its truth sample are published again every 0.2 s until
  the first one); a silent TCU is a :class:`~shiftbench.errors.PeerLost` naming the cycle
  (with ``miss_after``, a command that has not come within it is lost: the cycle
  runs without it, and only ``timeout`` s without any ends the run).
* **real time** (:meth:`PlantNode.run_realtime`): cycles on the monotonic
  clock and applies the latest valid command; late and missing commands are
  counted, three missing in a row flag the TCU as lost (the node keeps running).

An N-speed gearbox (``gearbox``; default the two-speed of the parameters): the command's
``ActivePair`` names the lower gear g of the pair (g, g+1) whose elements P_d1 / P_d2 command; the
node loads that pair into the model's slots (:func:`.powertrain.set_pair`, in a gear of both pairs, or
in neutral; 15 is the reverse pair, R with its partner gear; a pair it cannot load is refused as out of
range and the slots stay), 0 exhausts both slots (neutral).  The
pressure sensors report the two slots' pressures.

A cycle without a valid command runs on what the hydraulics do then
(:class:`~.failsafe.CommandWatch`: the last valid command held for
``PlantParams.command_hold``, then a ramp to the fail-safe state); each change of
that state is a ``PlantCommandState`` frame.
"""
from __future__ import annotations

import collections
import dataclasses
import math
import time

import numpy as np

from ..dbc.counters import counter_delta
from ..dbc.enums import RejectReason, gear_code, pair_code, pair_from_code
from ..errors import ParameterError, PeerLost
from ..port import NodeSummary, Port, percentiles_ms
from .failsafe import CommandWatch, Outages
from .ecm_node import CONSUMES as ECM_CONSUMES
from .ecm_node import EcmNode
from .engine import RPM, EngineParams
from .truth import N_TRUTH, TRUTH_FIELDS
from .params import PlantParams
from . import model as m
from .powertrain import initial_state, set_brake, set_pair, step
from .sensors import SensorParams, make_sensors

__all__ = ["PlantNode", "PlantSummary", "CONSUMES", "HEARS"]

# Truth frames and their signals (all but SampleIndex come from the truth row of the same name).
_TRUTH_FAST = ("TruthSpeeds1", "TruthSpeeds2", "TruthShaftTorques", "TruthClutchTorques",
               "TruthPressures", "TruthCommandsModes", "TruthAcceleration")
_ENERGIES = ("W_engine", "E_kinetic", "E_spring", "E_damper", "E_clutch_1", "E_clutch_2", "E_tire", "E_aero")
CONSUMES = ("TcuPressureCmd", "BenchReset")
_GEARBOX_SIGNALS = ("ActivePair", "Gear", "Slot1Element", "Slot2Element", "BrakeTorque", "Grade")
#: what the plant process's bus attachment takes: the plant's frames and its engine controller's
HEARS = CONSUMES + ECM_CONSUMES
#: state that carries on through a test-cell reset: the energy terms and the shaft angles (model.Y_*)
_CARRIED = slice(m.Y_WENG, m.Y_THE + 1)
# columns of the matrix the truth frames are cut from: the truth row, then the sample index
_TRUTH_SOURCES = TRUTH_FIELDS + ("SampleIndex",)
#: truth columns of the shaft speeds the sensors read (w_1, w_2, w_wf)
_SPEED_COLUMNS = slice(TRUTH_FIELDS.index("w_1"), TRUTH_FIELDS.index("w_wf") + 1)
assert TRUTH_FIELDS[_SPEED_COLUMNS] == ("w_1", "w_2", "w_wf")   # adjacent: a slice, not a fancy index, per cycle


@dataclasses.dataclass
class PlantSummary(NodeSummary):
    late_commands: int = 0        # real time: commands that arrived after their cycle was integrated
    missed_commands: int = 0      # cycles integrated without the command that echoes them
    missed_cycles: list = dataclasses.field(default_factory=list)   # the first few of them
    overrun_misses: int = 0       # real time: of them, cycles whose sensor frames it sent after their deadline
    tcu_lost: bool = False
    jitter_ms: dict = dataclasses.field(default_factory=dict)   # p50/p99/max of cycle start lateness
    watchdog: Outages = dataclasses.field(default_factory=Outages)   # its command outages (failsafe.Outages)

    def line(self):
        text = self.head("plant", self.missed_commands)
        if self.missed_cycles:
            text += f" (cycles {', '.join(map(str, self.missed_cycles))}{', ...' if self.missed_commands > 10 else ''})"
        if self.overrun_misses:
            text += f", {self.overrun_misses} of them in cycles it overran (sensor frames sent after the deadline)"
        if self.late_commands:
            text += f", {self.late_commands} late commands"
        if self.watchdog.outages:
            text += f", {self.watchdog.text()}"
        if self.jitter_ms:
            text += ", cycle jitter p50/p99/max {p50:.2f}/{p99:.2f}/{max:.2f} ms".format(**self.jitter_ms)
        if self.tcu_lost:
            text += ", TCU LOST"
        return text


class PlantNode:
    """The plant model behind a :class:`Port`.

    ``torque_sensor=False`` marks the output-shaft torque sensor as switched off;
    ``truth=False`` sends no truth frames (a plant that only has production sensors).
    ``loop_time`` and ``truth_per_cycle`` default to the contract's cycle times.
    ``tip_in`` > 0: the engine torque is ``(1 - tip_in) T_e`` (and the start quasi-steady
    there) until the first cycle from ``tip_in_time`` s on, then ``T_e``: a first-gear
    transient that twists the driveline.  ``engine``: the engine (default: Table 4.1's constant T_e),
    run by the engine controller with the accelerator at ``pedal`` (0 .. 1) until ``BenchDriver`` says.
    ``gearbox`` (a :class:`~shiftbench.gearbox.Gearbox`; None: the two-speed of ``params``) starts
    quasi-steady in ``gear``, its engaged slot element at ``P_hold``; the road load ``grade`` (per cent)
    and ``brake`` (wheel brake torque, N m; :meth:`set_brake` changes it).  ``speed`` 0 is a standstill start
    (:func:`.powertrain.standstill_state`: first gear's element open, the engine idling; the map engine only).
    ``brake_max``: the wheel brake torque (N m) at full brake pedal, added to ``brake`` with ``BenchDriver.Brake``
    as the driver's inputs stand (0: no brake pedal, the test cell's).
    """

    def __init__(self, port: Port, params: PlantParams | None = None, sensors: SensorParams | None = None,
                 loop_time: float | None = None, truth_per_cycle: int | None = None, speed: float = 8.0,
                 P_hold: float = 250.0, torque_sensor: bool = True, truth: bool = True, tip_in: float = 0.0,
                 tip_in_time: float = 0.1, gearbox=None, gear: int = 1, grade: float = 0.0, brake: float = 0.0,
                 engine: EngineParams | None = None, pedal: float = 1.0, brake_max: float = 0.0):
        self.port = port
        self.params = params or PlantParams()
        self.sensor_params = sensors or SensorParams()
        c = port.contract
        self.loop_time = loop_time or c.loop_time
        self.truth_per_cycle = truth_per_cycle or max(1, round(self.loop_time / c.truth_sample_time))
        self.speed = speed
        self.P_hold = P_hold
        self.torque_sensor = torque_sensor
        self.truth = truth
        self.tip_in, self.tip_in_time = tip_in, tip_in_time
        self.gearbox, self.gear, self.grade, self.brake = gearbox, gear, grade, brake
        self.brake_max = brake_max
        self.cycle = 0
        self.engine = engine or EngineParams()
        if self.standstill and not self.engine.is_map:
            raise ParameterError("a standstill start (speed 0) needs the map engine: Table 4.1's constant engine has no "
                                 "idle-speed controller to idle on (--engine map)")
        self.ecm = EcmNode(Port(port.bus, ECM_CONSUMES), self.engine, self.loop_time,
                           self.engine_torque(), pedal)
        port.host(self.ecm.port)
        self.state = self.start_state(self.params.for_shift(0))
        self._reset = None          # (at cycle, PlantParams of the shift) of a pending BenchReset
        # kernel samples per cycle: the truth samples, or more so that the sensors see the shafts at
        # least every truth sample time of the contract
        self._every = max(1, math.ceil(self.loop_time / self.truth_per_cycle / c.truth_sample_time - 1e-9))
        self._fractions = np.arange(self.truth_per_cycle * self._every + 1) / (self.truth_per_cycle * self._every)
        self.sensors = make_sensors(self.sensor_params, 0.0, self.state.shaft_angles, self.state.y[1:4],
                                    m.hermite_time_compiled)
        self.sensor_frames = [(name, c.spec(name).payload) for name in c.sensor_frames(self.sensor_params.kind)
                              if c.spec(name).sender == "PLANT"]
        # the command the current cycle is integrated with: the engaged slot at P_hold (at standstill none: open)
        self.command = (0.0, 0.0) if self.standstill else (P_hold, 0.0) if self.state.lock_1 else (0.0, P_hold)
        self._received = None          # the valid command echoing the current cycle, once it came
        self.active_pair = self.state.pair   # of the last valid command (0: neutral)
        p = self.params
        self.watch = CommandWatch(p.command_hold, p.failsafe_rate, p.P_failsafe, self.loop_time, self.command)
        self.summary = PlantSummary()
        self._changes = []              # (cycle, CommandState) of each change of the command watchdog
        self._rejected_then = collections.Counter()   # TcuPressureCmd rejects at the last accepted command
        self._fast = port.group(_TRUTH_FAST, _TRUTH_SOURCES)
        self._energy = port.group([f"TruthEnergy_{name}" for name in _ENERGIES], _TRUTH_SOURCES)
        self._fuel = port.group(["TruthFuel"], ("SampleIndex", "m_fuel"))
        self._gearbox = port.group(["TruthGearbox"], ("SampleIndex",) + _GEARBOX_SIGNALS)
        self.last_truth = step(self.state, *self.command, 0.0, 1, T_e=self.start_torque())   # dt = 0: the initial truth
        self.engine_speed = float(self.state.y[m.Y_WE])   # rad/s, the engine controller's: at cycle 0 the instant's
        self._read = self.sensors.read(np.zeros(1), self.state.shaft_angles[None, :], self.state.y[None, 1:4])

    def start_state(self, truth: PlantParams):
        """The quasi-steady start in the initial gear at the initial speed, with ``truth``."""
        return initial_state(truth, V=self.speed, P_c1=self.P_hold, T_e=self.start_torque(), gearbox=self.gearbox,
                             gear=self.gear, grade=self.grade, T_brake=self.brake,
                             w_idle=self.engine.idle_speed * RPM if self.standstill else None)

    @property
    def standstill(self) -> bool:
        """A standstill start (initial speed 0): the car at rest, the engine idling, the launch element open."""
        return self.speed == 0

    def set_brake(self, brake: float):
        """The wheel brake torque (N m) from the next cycle on: the driver's brake pedal."""
        self.brake = float(brake)
        set_brake(self.state, self.brake)

    def engine_torque(self) -> float:
        """T_e (N m) over the current cycle: lower by the tip-in until ``tip_in_time``."""
        before = self.tip_in > 0 and self.cycle * self.loop_time < self.tip_in_time - 1e-9
        return self.params.T_e * (1.0 - self.tip_in) if before else self.params.T_e

    def start_torque(self) -> float:
        """The engine torque of a quasi-steady start (N m): the constant engine's, or the map engine's at the
        pedal and the initial gear's engine speed at the initial vehicle speed."""
        if not self.engine.is_map:
            return self.engine_torque()
        if self.standstill:   # idling with nothing to drive: the idle-speed controller holds it at zero brake torque
            self.ecm.ecm.T_air = self.ecm.ecm.T_e = 0.0
            return 0.0
        p, gearbox = self.params, self.gearbox or self.params.gearbox()
        w_e = self.speed / (p.h_f * gearbox.final_drive * gearbox.ratio(self.gear))
        T_e = min(max(self.engine.torque(self.ecm.pedal, w_e), -self.engine.friction(w_e)), self.engine.full_load(w_e))
        self.ecm.ecm.T_air = self.ecm.ecm.T_e = T_e
        return T_e

    # --- frames -----------------------------------------------------------------------------------
    def publish_sensors(self):
        """The sensor frames of the current cycle (state at t = cycle * loop_time), in frame-ID order."""
        row = self.last_truth[-1]
        values = {**self._read, "PlantCycle": self.cycle,
                  "OutputShaftTorque": row["T_s"] if self.torque_sensor else 0.0,
                  "TorqueSensorValid": int(self.torque_sensor),
                  "PressureC1": max(row["P_c1"], 0.0), "PressureC2": max(row["P_c2"], 0.0)}
        for name, payload in self.sensor_frames:
            self.port.send(name, {sig: values[sig] for sig in payload})
        self.ecm.publish(self.cycle, self.engine_speed, row["T_e"])

    def publish_truth(self, truth, first_index):
        """Truth frames of rows ``truth`` whose first sample index is ``first_index``."""
        if not self.truth:
            return
        n = len(truth)
        matrix = np.empty((n, N_TRUTH + 1))
        matrix[:, :N_TRUTH] = truth.view(np.float64).reshape(n, N_TRUTH)
        matrix[:, N_TRUTH] = np.arange(first_index, first_index + n)
        self.port.send_group(self._fast, matrix)
        # energies change slowly: one frame each per cycle, stamped with the cycle's last sample
        self.port.send_group(self._energy, matrix[-1:])
        self.port.send_group(self._fuel, np.array([[first_index + n - 1, 1e3 * self.ecm.fuel]]))
        self.port.send_group(self._gearbox, np.array([[first_index + n - 1, *self.gearbox_truth()]]))

    def gearbox_truth(self) -> tuple:
        """The values of ``TruthGearbox`` (but its sample index): pair, gear, the slots' elements (1-based positions
        in the sorted names of the gearbox's elements), brake torque N m, grade per cent."""
        st = self.state
        names = sorted(e.name for e in st.gearbox.elements)
        off, on = st.slots
        pair = st.pair if self.active_pair else 0
        return (pair_code(pair), gear_code(st.gear) if pair else 0, names.index(off) + 1, names.index(on) + 1,
                st.T_brake, self.grade)

    def provenance(self) -> dict:
        """What this plant runs with, for ``PlantProvenance``."""
        from .. import __version__
        return {"node": "plant", "shiftbench": __version__, "PlantParams": self.params.summary(),
                "SensorParams": self.sensor_params.summary(),
                "run": {"loop_time": self.loop_time, "truth_per_cycle": self.truth_per_cycle, "speed": self.speed,
                        "P_hold": self.P_hold, "torque_sensor": self.torque_sensor, "truth": self.truth,
                        "tip_in": self.tip_in, "tip_in_time": self.tip_in_time},
                **({} if self.gearbox is None else {"Gearbox": self.gearbox.summary()}),
                **({"road": {"gear": self.gear, "grade": self.grade, "brake": self.brake,
                             **({"brake_max": self.brake_max} if self.brake_max else {})}}
                   if (self.gear, self.grade, self.brake, self.brake_max) != (1, 0.0, 0.0, 0.0) else {}),
                # the thesis's constant engine is not named (its provenance as before)
                **({"EngineParams": self.engine.summary(), "pedal": self.ecm.pedal}
                   if self.engine != EngineParams() else {})}

    def start(self):
        """Describe the plant (provenance), publish the initial truth sample and the sensor frames of cycle 0."""
        self.port.announce()   # the SecOC session the TCU's commands must carry (SecOC on)
        self.port.describe("PlantProvenance", self.provenance())
        self.publish_truth(self.last_truth, 0)
        self.publish_sensors()

    def reset(self, truth: PlantParams):
        """Test-cell reset: quasi-steady first gear at the initial speed with ``truth``, the parameters of the
        shift it prepares (``PlantParams.for_shift``).

        The physical state is replaced; the shaft angles (what the speed sensors count), the time and the
        energy and mode-switch counters continue, so the sensors and the truth stay continuous counters.
        """
        old = self.state
        new = self.start_state(truth)
        new.y[_CARRIED] = old.y[_CARRIED]
        new.z[m.Z_SWITCHES], new.z[m.Z_T] = old.z[m.Z_SWITCHES], old.z[m.Z_T]
        self.state = new

    def load_pair(self):
        """Load the pair of the last valid command into the slots; (P_d1, P_d2) forced to 0 in neutral.

        A pair the model cannot load now (not holding the engaged gear, or mid-shift) is counted as an
        out-of-range TcuPressureCmd and the slots stay.
        """
        if self.active_pair and self.active_pair != self.state.pair:
            try:
                set_pair(self.state, self.active_pair)
            except ParameterError:
                self.port.receiver.rejects["TcuPressureCmd"][RejectReason.RANGE] += 1
                self.active_pair = self.state.pair

    def integrate(self, P_d1, P_d2):
        """Integrate the current cycle under (P_d1, P_d2), publish the next cycle's sensors and this one's truth."""
        if self._reset is not None and counter_delta(self.cycle % 65536, self._reset[0]) >= 0:
            self.reset(self._reset[1])
            self._reset = None
        self.load_pair()
        if not self.active_pair:
            P_d1 = P_d2 = 0.0
        n = self.truth_per_cycle * self._every
        angles, speeds = np.empty((n + 1, 3)), np.empty((n + 1, 3))
        angles[0], speeds[0] = self.state.shaft_angles, self.state.y[1:4]
        crank = self.state.engine_angle
        T_e = self.ecm.torque(self.cycle, self.engine_speed, self.engine_torque())
        if self.brake_max:
            T_brake = self.brake + self.brake_max * self.ecm.brake
            if T_brake != self.state.T_brake:
                set_brake(self.state, T_brake)
        rows = step(self.state, P_d1, P_d2, self.loop_time, n, T_e=T_e, angles=angles[1:])
        self.ecm.burn(self.engine_speed, self.state.engine_angle - crank)
        # an engine controller's speed from its crank wheel: the mean over the cycle
        self.engine_speed = (self.state.engine_angle - crank) / self.loop_time
        speeds[1:] = rows.view(np.float64).reshape(n, N_TRUTH)[:, _SPEED_COLUMNS]
        self._read = self.sensors.read((self.cycle + self._fractions) * self.loop_time, angles, speeds)
        truth = np.ascontiguousarray(rows[self._every - 1::self._every])   # rows of one buffer: packed as one matrix
        self.last_truth = truth
        first = self.cycle * self.truth_per_cycle + 1
        self.cycle += 1
        self.summary.cycles = self.cycle
        self.publish_truth(truth, first)
        self.publish_sensors()

    def command_for(self, frame):
        """(P_d1, P_d2, echoed cycle, active pair) of an accepted TcuPressureCmd frame; None for a BenchReset
        (noted).

        A reset to a shift this plant has no truth for (``PlantParams.for_shift`` refuses it: beyond its
        list, or drifted out of range) is rejected as out of range, counted, and changes nothing.
        """
        s = frame.signals
        if frame.name in ECM_CONSUMES:
            self.ecm.handle(frame)
            return None
        if frame.name == "BenchReset":
            try:
                self._reset = (int(s["AtCycle"]), self.params.for_shift(int(s["ShiftIndex"])))
            except ParameterError:
                self.port.receiver.rejects[frame.name][RejectReason.RANGE] += 1
            return None
        return s["P_d1"], s["P_d2"], int(s["CycleEcho"]), pair_from_code(int(s["ActivePair"]))

    def poll(self, timeout):
        """Consume frames until the command echoing the current cycle arrives; True when it did."""
        want = self.cycle % 65536
        while True:
            frame = self.port.recv(timeout)
            if frame is None:
                return False
            command = self.command_for(frame)
            if command is None:
                continue
            P_d1, P_d2, echo, pair = command
            if echo == want:
                self._received = (P_d1, P_d2)
                self.active_pair = pair
                self._heard()
                # what else is queued already (the engine controller's request of the cycle): taken now
                while (frame := self.port.recv(0.0)) is not None:
                    self.command_for(frame)
                return True

    def apply_command(self):
        """The command to integrate the current cycle with: the valid one received for it, else the watchdog's."""
        before, stale = self.watch.state, self.watch.stale
        self.port.receiver.end_cycle()   # one E2E check per cycle: a command that did not come is NONEWDATA
        self.command = self.watch.update(self._received)
        got, self._received = self._received is not None, None
        if not got:
            self.summary.missed_commands += 1
            if len(self.summary.missed_cycles) < 10:
                self.summary.missed_cycles.append(self.cycle)
        state = self.watch.state
        if state != before:
            self._changes.append((self.cycle, state))
            rejected = sum(self.port.receiver.rejects.get("TcuPressureCmd", {}).values())
            self.port.send("PlantCommandState", {"PlantCycle": self.cycle, "State": int(state),
                                                 "StaleCycles": stale if got else self.watch.stale,
                                                 "Rejected": rejected})
        return self.command

    def _heard(self):
        """Note the TCU's rejected commands so far (an accepted command just came)."""
        self._rejected_then = collections.Counter(self.port.receiver.rejects.get("TcuPressureCmd", {}))

    def silence(self) -> str:
        """Why no command came: 'TCU silent', the TCU's commands rejected since the last accepted one, or (SecOC)
        its session announcements refused, so that it withholds its commands."""
        rejects = self.port.receiver.rejects
        since = collections.Counter(rejects.get("TcuPressureCmd", {})) - self._rejected_then
        if since:
            reasons = ", ".join(f"{n} {reason}" for reason, n in since.most_common())
            return f"the TCU is sending, but its TcuPressureCmd frames are rejected ({reasons})"
        announced = self.port.contract.announcements.get("TCU")
        refused = collections.Counter(rejects.get(announced.name, {})) if announced is not None else None
        if refused:
            reasons = ", ".join(f"{n} {reason}" for reason, n in refused.most_common())
            return (f"the TCU is on the bus, but its {announced.name} announcements are refused ({reasons}: "
                    f"another SecOC key?), so it cannot secure a command")
        return "TCU silent"

    def finish(self):
        self.summary.watchdog = Outages.from_changes(self._changes, self.cycle)   # as analyze counts the frames
        return self.summary.take_counts(self.port)

    # --- run loops --------------------------------------------------------------------------------
    def run_lockstep(self, cycles: int, timeout: float = 2.0, stop=lambda: False, first_timeout=None,
                     miss_after: float | None = None):
        """Run ``cycles`` cycles in lockstep with the TCU; returns the :class:`PlantSummary`.

        Until the first command arrives, cycle 0 is re-published every 0.2 s (the
        TCU may have missed it); a command missing for ``timeout`` s is a
        :class:`PeerLost`, the first one after ``first_timeout`` s (default: ``timeout``).
        With ``miss_after`` (s; faults injected on the bus) a command that has not come
        within it is taken as lost, and the cycle runs without it (:meth:`apply_command`);
        only ``timeout`` s without any command end the run.
        """
        first_timeout = timeout if first_timeout is None else first_timeout
        self.start()
        waited = 0.0
        while not self.poll(min(0.2, first_timeout)):
            waited += 0.2
            if stop():
                return self.finish()
            if waited >= first_timeout:
                self.finish()
                why = self.silence()
                raise PeerLost(f"plant: no TcuPressureCmd for cycle 0 within {first_timeout:g} s "
                               f"({'is the TCU running on this bus?' if why == 'TCU silent' else why})")
            # cycle 0 again, its truth sample too: a TCU in the ideal mode that joined late needs both
            self.publish_truth(self.last_truth, 0)
            self.publish_sensors()
        wait = timeout if miss_after is None else min(miss_after, timeout)
        silent = 0.0
        while self.cycle < cycles and not stop():
            self.integrate(*self.apply_command())
            if self.cycle >= cycles:
                break
            if self.poll(wait):
                silent = 0.0
                continue
            silent += wait
            if silent >= timeout - 1e-9:
                self.finish()
                raise PeerLost(f"plant: no TcuPressureCmd echoing cycle {self.cycle} within {timeout:g} s "
                               f"({self.silence()}; {self.cycle} cycles done)")
        return self.finish()

    def run_realtime(self, cycles: int, stop=lambda: False, lost_after: int = 3, on_lost=None):
        """Run ``cycles`` cycles on the monotonic clock; returns the :class:`PlantSummary`.

        A cycle whose sensor frames the plant itself sent after its deadline (it overran: a stall of its
        own, or of the machine, and the cycles it then catches up on) is missed without the TCU's doing:
        counted apart (``overrun_misses``) and not towards losing the TCU.
        """
        dt = self.loop_time
        lateness = []
        missing = 0
        self.start()
        t0 = sent = time.monotonic()   # cycle 0 begins with its sensor frames on the bus, after the provenance
        while self.cycle < cycles and not stop():
            self.port.maintain()   # a transport that went down: reconnect, or TransportLost after its bound
            deadline = t0 + (self.cycle + 1) * dt
            overran = sent >= deadline
            got = False
            want = self.cycle % 65536
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                frame = self.port.recv(left)
                command = None if frame is None else self.command_for(frame)
                if command is None:
                    continue
                P_d1, P_d2, echo, pair = command
                if echo == want:
                    self._received = (P_d1, P_d2)
                    self.active_pair = pair
                    got = True
                    self._heard()
                else:
                    self.summary.late_commands += 1
            if got:
                missing = 0
            elif overran:
                self.summary.overrun_misses += 1
            else:
                missing += 1
                if missing >= lost_after and not self.summary.tcu_lost:
                    self.summary.tcu_lost = True
                    if on_lost is not None:
                        on_lost(self.cycle, self.silence() if self.port.lost is None else
                                f"the transport is down: {self.port.lost}")
            lateness.append(max(0.0, time.monotonic() - deadline))
            self.integrate(*self.apply_command())
            sent = time.monotonic()
        self.summary.jitter_ms = percentiles_ms(lateness)
        return self.finish()
