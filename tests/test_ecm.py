"""The engine and its controller (ECM): each request type against its bound, timeout, denial, the acknowledgement,
the fuel integral against the Willans line by hand, and the thesis's constant engine unchanged on the bus."""
import math

import numpy as np
import pytest

from shiftbench.dbc import contract
from shiftbench.dbc.enums import InterventionState, Lever, TorqueRequestType
from shiftbench.errors import ParameterError
from shiftbench.plant import PlantParams
from shiftbench.plant.ecm import Ecm, TorqueRequest
from shiftbench.plant.engine import RPM, EngineParams
from shiftbench.plant.node import HEARS, PlantNode
from shiftbench.port import Port
from shiftbench.tools.running.driver import ConstantDriver
from shiftbench.tools.running.lockstep import VirtualBuses, run_lockstep

C = contract()
DT = C.loop_time
MAP = EngineParams(mode="map")
W = 3000 * RPM            # rad/s, the operating point of the request tests
FAST, SLOW, LIMIT, NONE = (TorqueRequestType.FastReduction, TorqueRequestType.SlowReduction, TorqueRequestType.Limit,
                           TorqueRequestType.None_)


def settled(pedal=0.8, w=W, engine=MAP, cycles=200):
    """An ECM that has held ``pedal`` at speed ``w`` long enough to sit at the driver's demand."""
    ecm = Ecm(engine, DT, 0.0)
    for _ in range(cycles):
        ecm.update(w, pedal, TorqueRequest())
    return ecm


def run(ecm, request, cycles, pedal=0.8, w=W):
    return [ecm.update(w, pedal, request) for _ in range(cycles)]


def test_the_map_engine_is_a_typical_two_litre_petrol_engine():
    """docs/engine.md's numbers: ~196 N m at 4500 rpm, ~110 kW at 6000 rpm, the Barnes-Moss friction law
    (0.97 + 0.15 N + 0.05 N^2 bar, N in 1000 rpm) as friction torque, and a part-load BSFC of the Willans line
    in the range of such engines."""
    assert MAP.full_load(4500 * RPM) == 196.0 and 105e3 < MAP.full_load(6000 * RPM) * 6000 * RPM < 115e3
    # fmep(3000 rpm) = 0.97 + 0.45 + 0.45 = 1.87 bar; T_f = fmep V_d / (4 pi)
    assert MAP.friction(W) == pytest.approx(1.87e5 * 2.0e-3 / (4 * math.pi), rel=1e-12)
    assert MAP.torque(0.0, W) == -MAP.friction(W) and MAP.torque(1.0, W) == pytest.approx(MAP.full_load(W))
    bsfc = MAP.fuel_rate(100.0, W) / (100.0 * W) * 3.6e9   # g/kWh
    assert 250 < bsfc < 320
    with pytest.raises(ParameterError, match="mode = 'diesel'"):
        EngineParams(mode="diesel")
    with pytest.raises(ParameterError, match="must increase"):
        EngineParams(full_load_speed=(1000.0, 900.0), full_load_torque=(100.0, 100.0))


def test_fast_reduction_is_complete_within_one_combustion_cycle_and_comes_back_as_fast():
    ecm = settled()
    demand = ecm.T_e
    assert demand == pytest.approx(MAP.torque(0.8, W), rel=1e-6)
    target = 40.0
    n = math.ceil(MAP.combustion_cycle(W) / DT)   # 40 ms at 3000 rpm: 3 cycles of 16 ms
    out = run(ecm, TorqueRequest(FAST, target, 1), n)
    assert out[-1].state == InterventionState.Fast and out[-1].ack == 1
    assert abs(out[-1].T_e - target) <= 0.02 * (demand - target)
    assert out[0].T_e < demand - 0.5 * (demand - target)   # most of it in the first cycle already
    assert ecm.T_air == pytest.approx(demand)            # the air charge held: the torque comes back at once
    back = run(ecm, TorqueRequest(NONE, 0.0, 2), n)
    assert back[-1].state == InterventionState.None_ and abs(back[-1].T_e - demand) <= 0.02 * (demand - target)


def test_slow_reduction_follows_the_air_path_time_constant():
    ecm = settled()
    demand, target = ecm.T_e, 60.0
    n = round(MAP.tau_air / DT)
    out = run(ecm, TorqueRequest(SLOW, target, 1), 3 * n)
    air = [demand - (demand - target) * (1 - math.exp(-(k + 1) * DT / MAP.tau_air)) for k in range(3 * n)]
    assert [o.state for o in out] == [InterventionState.Slow] * (3 * n)
    # the delivered torque lags the air path's first-order response by the spark path's (a firing interval)
    lag = (demand - target) * (1 - math.exp(-MAP.firing_interval(W) / MAP.tau_air)) + 1e-9
    assert all(a <= o.T_e <= a + lag for a, o in zip(air, out))
    # about 3 tau later the reduction is 95 % done: slow, as the air path is
    assert 0.04 < (out[-1].T_e - target) / (demand - target) < 0.07
    assert (out[n - 1].T_e - target) / (demand - target) > 0.3   # after one tau still a third to go


def test_a_limit_caps_the_torque_and_one_above_the_demand_changes_nothing():
    ecm = settled()
    demand = ecm.T_e
    n = math.ceil(MAP.combustion_cycle(W) / DT)
    out = run(ecm, TorqueRequest(LIMIT, 100.0, 1), n)
    assert out[-1].state == InterventionState.Limit and 100.0 - 1e-9 <= out[-1].T_e <= 100.0 + 0.02 * (demand - 100)
    above = run(ecm, TorqueRequest(LIMIT, demand + 50.0, 2), 60)
    assert above[-1].state == InterventionState.Limit and above[-1].T_e == pytest.approx(demand, rel=1e-3)


def test_requests_are_held_to_what_the_engine_can_do():
    """A reduction below the floor ends at -T_f (every cylinder's fuel cut); the rev limiter leaves only -T_f."""
    ecm = settled()
    out = run(ecm, TorqueRequest(FAST, -100.0, 1), 10)
    assert out[-1].T_min == -MAP.friction(W) and out[-1].T_e == pytest.approx(-MAP.friction(W), abs=1e-3)
    assert out[-1].T_max == MAP.full_load(W)
    over = 6600 * RPM
    assert Ecm(MAP, DT).limits(over) == (-MAP.friction(over), -MAP.friction(over))


def test_a_request_that_stops_coming_times_out_back_to_the_demand():
    ecm = settled()
    demand = ecm.T_e
    run(ecm, TorqueRequest(FAST, 40.0, 5), 5)
    states = [ecm.update(W, 0.8, None).state for _ in range(MAP.request_timeout + 8)]
    # the last request holds for request_timeout - 1 silent cycles, then the ECM goes back to the demand
    assert states[:MAP.request_timeout - 1] == [InterventionState.Fast] * (MAP.request_timeout - 1)
    assert set(states[MAP.request_timeout - 1:]) == {InterventionState.TimedOut}
    assert ecm.T_e == pytest.approx(demand, rel=1e-3)
    # the same request coming again late is not taken again; a new one is, and so is "none"
    assert ecm.update(W, 0.8, TorqueRequest(FAST, 40.0, 5)).state == InterventionState.TimedOut
    assert ecm.update(W, 0.8, TorqueRequest(FAST, 40.0, 6)).state == InterventionState.Fast
    run(ecm, None, MAP.request_timeout)
    assert ecm.update(W, 0.8, TorqueRequest(NONE, 0.0, 6)).state == InterventionState.None_


def test_denials_the_constant_engine_and_a_reduction_at_idle():
    """The thesis's constant engine has nothing to control its torque with: every request is denied, the torque
    stays T_e.  At idle (pedal released, low speed) a reduction would stall the engine: denied."""
    T_e = PlantParams().T_e
    ecm = Ecm(EngineParams(), DT, T_e)
    for kind in (LIMIT, FAST, SLOW):
        st = ecm.update(W, 1.0, TorqueRequest(kind, 10.0, int(kind)), T_constant=T_e)
        assert (st.state, st.T_e, st.ack, st.T_min, st.T_max) == (InterventionState.Denied, T_e, int(kind), T_e, T_e)
    assert ecm.update(W, 1.0, TorqueRequest(), T_constant=T_e).state == InterventionState.None_
    w_idle = (MAP.idle_speed - 50) * RPM
    idle = settled(pedal=0.0, w=w_idle, cycles=20)
    st = idle.update(w_idle, 0.0, TorqueRequest(FAST, -20.0, 3))
    assert st.state == InterventionState.Denied and st.ack == 3 and st.T_e > 0


def test_the_idle_speed_controller_holds_idle_and_the_overrun_cuts_the_fuel():
    w_low = (MAP.idle_speed - 100) * RPM
    ecm = Ecm(MAP, DT)
    demands = [ecm.update(w_low, 0.0, TorqueRequest()).demand for _ in range(20)]
    assert 0 < demands[0] < demands[-1] <= MAP.idle_torque_max          # P, then the integral builds up
    high = (MAP.idle_speed + MAP.idle_band + 100) * RPM
    assert ecm.update(high, 0.0, TorqueRequest()).demand == -MAP.friction(high)


def test_fuel_by_the_willans_line_by_hand():
    """3000 rpm, 100 N m for 1 s: T_f = 1.87 bar * 2 l / (4 pi) = 29.76 N m, indicated power
    129.76 N m * 314.16 rad/s = 40.77 kW, fuel 40.77 kW / (0.38 * 43 MJ/kg) = 2.495 g."""
    angle = W * 1.0
    assert 1e3 * MAP.fuel_mass(100.0, W, angle) == pytest.approx(2.495, abs=0.001)
    assert MAP.fuel_mass(-MAP.friction(W) - 5.0, W, angle) == 0.0   # fuel cut


def _plant(buses, engine, pedal=1.0, speed=10.0, log=None):
    bus = buses.bus(consumes=[C.spec(n).frame_id for n in HEARS])
    return PlantNode(Port(bus, ("TcuPressureCmd", "BenchReset"), truth_bus=buses.bus("truth"), tap=log),
                     PlantParams(), speed=speed, engine=engine, pedal=pedal)


class RequestingTcu:
    """A TCU stand-in: answers every plant cycle with a holding command and, from cycle ``start``, a fast
    reduction to ``target`` N m, which it stops sending at cycle ``stop``; it records EcmTorqueStatus."""

    def __init__(self, port, start, stop, target):
        self.port, self.start, self.stop, self.target = port, start, stop, target
        self.status = {}

    def service(self, timeout):
        while (frame := self.port.recv(0.0)) is not None:
            k = int(frame.signals["PlantCycle"])
            if frame.name == "EcmTorqueStatus":
                self.status[k] = frame.signals
            elif frame.name == "PlantPressures":
                self.port.send("TcuPressureCmd", {"P_d1": 250.0, "P_d2": 0.0, "ActivePair": 1, "CycleEcho": k})
                if k < self.stop:
                    kind = FAST if k >= self.start else NONE
                    self.port.send("TcuTorqueRequest", {"RequestType": int(kind), "RequestedTorque": self.target,
                                                        "RequestCounter": int(k >= self.start), "CycleEcho": k})


def test_the_ecm_node_over_the_shared_bus_applies_acknowledges_and_times_out():
    """Plant (map engine) and a requesting TCU in lockstep: the request of cycle k shapes the torque the plant
    integrates from k, EcmTorqueStatus of k + 1 reports it; when the requests stop, TimedOut after
    request_timeout cycles and the torque back at the demand; the fuel is the Willans integral of the truth."""
    with VirtualBuses("ecm") as buses:
        plant = _plant(buses, MAP, pedal=0.6)
        tcu = RequestingTcu(Port(buses.bus(consumes=[C.spec(n).frame_id for n in ("PlantPressures", "EcmTorqueStatus")]),
                                 ("PlantPressures", "EcmTorqueStatus")), start=20, stop=40, target=30.0)
        truth = [plant.last_truth.copy()]
        run_lockstep(plant, [tcu], 60, lambda: truth.append(plant.last_truth.copy()))
        fuel = plant.ecm.fuel
    st = tcu.status
    assert [int(st[k]["InterventionState"]) for k in (20, 21, 39, 40)] == [0] + [InterventionState.Fast] * 3
    assert int(st[21]["AckCounter"]) == 1 and int(st[20]["AckCounter"]) == 0
    timeout = 40 + MAP.request_timeout   # cycle 40 is the first integrated without a request
    assert int(st[timeout - 1]["InterventionState"]) == InterventionState.Fast
    assert {int(st[k]["InterventionState"]) for k in range(timeout, 60)} == {InterventionState.TimedOut}
    rows = np.concatenate(truth)
    T_e = np.array([r["T_e"][-1] for r in truth[1:]])   # of the cycle integrated from k
    assert abs(T_e[23] - 30.0) < 2.0 and T_e[timeout + 3] > 60.0 and T_e[10] > 60.0
    # fuel: sum over cycles of (T_e + T_f(w_e)) w_e dt / (e Q), trapezoidal in the 4 ms truth samples
    t, w_e = rows["t"], rows["w_e"]
    T_i = np.maximum(rows["T_e"] + np.array([MAP.friction(w) for w in w_e]), 0.0)
    by_hand = np.sum(0.5 * (T_i[1:] * w_e[1:] + T_i[:-1] * w_e[:-1]) * np.diff(t)) / (MAP.willans_efficiency * MAP.fuel_lhv)
    assert fuel == pytest.approx(by_hand, rel=0.01) and fuel > 0


def test_the_bench_pedal_reaches_the_ecm_at_its_cycle():
    with VirtualBuses("ecm-pedal") as buses:
        plant = _plant(buses, MAP, pedal=1.0)
        bench = Port(buses.bus(consumes=()), ())
        driver = ConstantDriver(bench, lambda: plant.cycle, pedal=0.3, lever=Lever.D)
        tcu = RequestingTcu(Port(buses.bus(consumes=[C.spec("PlantPressures").frame_id]), ("PlantPressures",)),
                            start=10 ** 6, stop=10 ** 6, target=0.0)
        run_lockstep(plant, [driver, tcu], 30)
    assert plant.ecm.pedal == pytest.approx(0.3, abs=1e-3)
    assert plant.ecm.status.demand == pytest.approx(MAP.torque(plant.ecm.pedal, plant.engine_speed), rel=0.02)


def test_the_thesis_run_keeps_its_constant_engine_with_the_ecm_on_the_bus(tmp_path):
    """simulate's defaults: the ECM passes Table 4.1's T_e through every cycle, reports no intervention (the
    TCU asks none), and the pedal the bench sends is 1."""
    from shiftbench.tools.logs.reading import read_log
    from shiftbench.tools.running.simulation import simulate
    res = simulate(log=tmp_path / "run.blf")
    assert np.all(res.truth["T_e"] == PlantParams().T_e) and res.metrics["complete"]
    m = read_log(tmp_path / "run.blf").messages
    status = m["EcmTorqueStatus"]
    assert set(status["InterventionState"]) == {0} and set(status["AckCounter"]) == {0}
    assert np.allclose(status["DriverDemandTorque"], 102.0) and np.allclose(status["PedalPosition"], 1.0)
    assert len(m["TcuTorqueRequest"]["RequestType"]) == len(m["TcuPressureCmd"]["P_d1"])
    assert set(m["TcuTorqueRequest"]["RequestType"]) == {0} and set(m["TcuPressureCmd"]["ActivePair"]) == {1}
    assert set(m["BenchDriver"]["Lever"]) == {int(Lever.D)} and np.allclose(m["BenchDriver"]["Pedal"], 1.0)
    assert np.all(np.diff(m["TruthFuel"]["m_fuel"]) >= 0) and m["TruthFuel"]["m_fuel"][-1] > 0


def test_with_secoc_the_plant_process_verifies_the_ecm_frames():
    """SecOC on: the TCU's request and the bench's driver frame reach the ECM as their secured PDUs, verified by
    the plant process's layer (the ECM's verifier); a bare BenchDriver is refused as unsecured."""
    from shiftbench.dbc.enums import RejectReason
    from shiftbench.dbc.secoc import SecOC
    from shiftbench.tools.running.lockstep import exchange_sessions
    key = bytes(range(16))
    with VirtualBuses("ecm-secoc") as buses:
        plant = PlantNode(Port(buses.bus(), ("TcuPressureCmd", "BenchReset"), truth_bus=buses.bus("truth"),
                               secoc=SecOC(key, C, "PLANT")), PlantParams(), speed=10.0, engine=MAP, pedal=1.0)
        tcu = RequestingTcu(Port(buses.bus(), ("PlantPressures", "EcmTorqueStatus"), secoc=SecOC(key, C, "TCU")),
                            start=20, stop=40, target=30.0)
        bench = Port(buses.bus(), (), secoc=SecOC(key, C, "BENCH"))
        exchange_sessions([plant.port, tcu.port, bench])
        driver = ConstantDriver(bench, lambda: plant.cycle, pedal=0.6)
        intruder = Port(buses.bus(consumes=()), ())
        intruder.send("BenchDriver", {"Pedal": 0.0, "Brake": 0.0, "Lever": int(Lever.D), "TipUp": 0, "TipDown": 0,
                                      "AtCycle": 0})
        run_lockstep(plant, [driver, tcu], 30)
    assert plant.ecm.pedal == pytest.approx(0.6, abs=1e-3)
    assert int(tcu.status[25]["InterventionState"]) == InterventionState.Fast and int(tcu.status[25]["AckCounter"]) == 1
    assert plant.port.receiver.rejects["BenchDriver"] == {RejectReason.SECOC_UNSECURED: 1}
    assert sum(plant.port.receiver.rejects["TcuTorqueRequest"].values()) == 0
