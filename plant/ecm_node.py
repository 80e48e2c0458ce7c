"""The engine controller as a CAN node (a thin adapter around :class:`~.ecm.Ecm`), run in the plant's process.

The ECM has a :class:`~shiftbench.port.Port` of its own (sender ``ECM``: its
own E2E counters, its own receiver with its deadline monitor and reject
counts) on the bus attachment of the process that runs it; that process's port
hosts it (:meth:`Port.host`) and hands it ``TcuTorqueRequest`` and
``BenchDriver`` (verified by that process's SecOC layer when SecOC is on: the
secured PDUs for the ECM name the plant's session).  In step with the plant's
cycle k:

* :meth:`EcmNode.publish` sends ``EcmEngineStatus`` (the engine torque and the
  mean engine speed of the cycle before, as issue 21 defined it) and
  ``EcmTorqueStatus`` (the last decision) stamped ``PlantCycle`` = k;
* :meth:`EcmNode.torque` takes the TCU's request that echoes k (any earlier one
  if it did not come) and the driver's inputs that hold at k, runs the ECM and
  returns the engine torque the plant integrates [k dt, (k+1) dt] with.
"""
from __future__ import annotations

from ..dbc.counters import counter_delta
from ..dbc.enums import TorqueRequestType
from ..port import Port
from .ecm import Ecm, EcmStatus, TorqueRequest
from .engine import EngineParams

__all__ = ["EcmNode", "CONSUMES"]

CONSUMES = ("TcuTorqueRequest", "BenchDriver")


class EcmNode:
    """The ECM of ``engine`` behind ``port``; ``pedal``: the pedal before the first ``BenchDriver`` frame (0 .. 1);
    ``T_e0``: the torque it starts at (N m)."""

    def __init__(self, port: Port, engine: EngineParams, loop_time: float, T_e0: float, pedal: float = 1.0):
        self.port = port
        self.ecm = Ecm(engine, loop_time, T_e0)
        self.pedal = pedal
        self.brake = 0.0          # the brake pedal (0 .. 1) of the driver's inputs in effect: the plant's brakes
        self._drivers = []        # (AtCycle raw, pedal, brake) of BenchDriver frames not yet in effect
        self._request = None      # (CycleEcho raw, TorqueRequest) of the newest request frame not yet taken
        self.status = EcmStatus(T_e0, T_e0, pedal, self.ecm.state, 0, T_e0, T_e0)
        self.fuel = 0.0           # kg, the fuel burnt so far (Willans line, EngineParams.fuel_mass)

    def handle(self, frame):
        """Take one accepted frame of :data:`CONSUMES`."""
        s = frame.signals
        if frame.name == "BenchDriver":
            self._drivers.append((int(s["AtCycle"]), float(s["Pedal"]), float(s["Brake"])))
        else:
            self._request = (int(s["CycleEcho"]), TorqueRequest(TorqueRequestType(int(s["RequestType"])),
                                                                float(s["RequestedTorque"]), int(s["RequestCounter"])))

    def publish(self, cycle: int, engine_speed: float, engine_torque: float):
        """``EcmEngineStatus`` and ``EcmTorqueStatus`` of plant cycle ``cycle`` (speed rad/s, torque N m of the
        cycle before)."""
        st = self.status
        self.port.send("EcmEngineStatus", {"EngineTorque": engine_torque, "EngineSpeed": engine_speed,
                                           "PlantCycle": cycle})
        self.port.send("EcmTorqueStatus", {"InterventionState": int(st.state), "AckCounter": st.ack % 16,
                                           "PedalPosition": st.pedal, "DriverDemandTorque": st.demand,
                                           "MinTorque": st.T_min, "MaxTorque": st.T_max, "PlantCycle": cycle})

    def torque(self, cycle: int, engine_speed: float, T_constant: float) -> float:
        """The engine torque (N m) of the cycle from plant cycle ``cycle`` at ``engine_speed`` (rad/s);
        ``T_constant``: the constant engine's torque."""
        raw = cycle % 65536
        due = [d for d in self._drivers if counter_delta(raw, d[0]) >= 0]
        if due:
            self.pedal, self.brake = due[-1][1:]
            self._drivers = [d for d in self._drivers if counter_delta(raw, d[0]) < 0]
        request = None
        if self._request is not None and counter_delta(raw, self._request[0]) >= 0:
            request, self._request = self._request[1], None
        self.port.receiver.end_cycle()
        self.status = self.ecm.update(engine_speed, self.pedal, request, T_constant)
        return self.status.T_e

    def burn(self, engine_speed: float, crank_angle: float):
        """Add the fuel of a cycle that turned the crank by ``crank_angle`` rad at the torque :meth:`torque` set."""
        self.fuel += self.ecm.engine.fuel_mass(self.status.T_e, engine_speed, crank_angle)
