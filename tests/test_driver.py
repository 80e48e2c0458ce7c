"""The driver model: the legal trace band, the preview PI driver against a car it can follow (and one it
cannot), and its inputs on the bus as BenchDriver frames."""
import numpy as np
import pytest

from shiftbench.dbc.spec import contract
from shiftbench.port import Port
from shiftbench.tools.running.cycles import CYCLES, load_cycle, tolerance_band, trace_error
from shiftbench.tools.running.driver import CycleDriver, PreviewDriver
from shiftbench.tools.running.lockstep import VirtualBuses

KMH = 1 / 3.6


def _drive(cycle, power=120e3, force=7000.0, lag=0.3, dt=0.01, **gains):
    """A point-mass car (Table 4.1's 1644 kg, its aerodynamic k_3, rolling resistance 0.012) with a pedal that
    asks ``force`` N up to ``power`` W through a first-order lag of ``lag`` s, and 15 kN of brakes."""
    driver, mass = PreviewDriver(cycle, **gains), 1644.0
    times = np.arange(int(cycle.duration / dt) + 1) * dt
    speeds, v, f = np.empty_like(times), 0.0, 0.0
    for i, t in enumerate(times):
        speeds[i] = v
        pedal, brake = driver.step(t, v, dt)
        f += (pedal * min(force, power / max(v, 0.1)) - brake * 15e3 * np.tanh(v / 0.2) - f) * dt / lag
        road = 0.38079 * v * v + 0.012 * mass * 9.81 * np.tanh(v / 0.1)
        v = max(v + (f - road) / mass * dt, 0.0)
    return times, speeds


def test_the_band_is_two_kmh_about_the_cycle_within_one_second():
    cycle = load_cycle("wltc3b")
    t = np.arange(0, 1800, 0.1)
    lower, upper = tolerance_band(cycle, t)
    second = int(np.argmax(np.abs(np.diff(cycle.speed))))   # the steepest second: the window widens the band most
    i = np.searchsorted(t, second + 0.5)
    window = cycle.speed_at(np.linspace(second - 0.5, second + 1.5, 201))
    assert upper[i] == pytest.approx(window.max() + 2 * KMH) and lower[i] == pytest.approx(window.min() - 2 * KMH)
    assert window.max() - window.min() > 3.0   # m/s: 11 km/h more band than a steady stretch has
    moving = lower > 0
    assert np.all(lower >= 0) and np.all(upper[moving] - lower[moving] >= 4 * KMH - 1e-9)


@pytest.mark.parametrize("shift_s, offset_kmh, inside", [(0.0, 1.9, True), (0.0, -1.9, True), (0.9, 0.0, True),
                                                          (-0.9, 0.0, True), (0.0, 2.1, False), (1.5, 0.0, False)])
def test_a_trace_off_in_speed_or_time_is_judged_by_the_band(shift_s, offset_kmh, inside):
    cycle = load_cycle("wltc3b")
    t = np.arange(0, 1800, 0.1)
    v = np.maximum(cycle.speed_at(t - shift_s) + offset_kmh * KMH, 0.0)
    error = trace_error(cycle, t, v)
    assert (error.outside == 0.0) == inside, error
    if offset_kmh > 0 and shift_s == 0:
        assert error.rms == pytest.approx(offset_kmh * KMH)


@pytest.mark.parametrize("name", CYCLES)
def test_the_driver_keeps_a_capable_car_within_the_legal_band(name):
    """Measured: 0 s outside on every cycle, RMS 0.7 (WLTC 3b), 1.2 (US06), 0.8 (UDDS) km/h."""
    cycle = load_cycle(name)
    t, v = _drive(cycle)
    error = trace_error(cycle, t, v)
    assert error.outside == 0.0, error
    assert error.rms < 1.5 * KMH, error


def test_a_car_too_weak_for_the_cycle_is_outside_the_band():
    """40 kW cannot follow US06's hardest accelerations: the metric says so (measured 11.9 s outside, 4.6 km/h
    below the band at worst)."""
    cycle = load_cycle("us06")
    t, v = _drive(cycle, power=40e3)
    error = trace_error(cycle, t, v)
    assert error.outside > 5.0 and error.worst > 3 * KMH, error


def test_standing_the_driver_holds_the_brake_and_winds_nothing_up():
    driver = PreviewDriver(load_cycle("wltc3b"))
    assert driver.step(0.0, 0.0, 0.01) == (0.0, driver.brake_hold)
    assert driver.integral == 0.0
    pedal, brake = driver.step(12.0, 0.0, 0.01)   # the trace starts moving at 11 s, the car has not
    assert pedal > 0.1 and brake == 0.0


def test_the_driver_brakes_when_the_car_is_too_fast_and_coasts_a_little_fast():
    driver = PreviewDriver(load_cycle("hwfet"))
    v = float(driver.cycle.speed_at(300.5))
    assert driver.step(300.0, v + 10 * KMH, 0.01)[1] > 0.2
    driver = PreviewDriver(load_cycle("hwfet"), k_ff=0.0)
    assert driver.step(300.0, v + 0.05 * KMH, 0.01) == (0.0, 0.0)


def test_the_cycle_driver_puts_the_models_inputs_in_benchdriver_frames():
    cycle, loop_time = load_cycle("wltc3b"), 0.016
    speeds = {"v": 0.0}
    with VirtualBuses("driver") as buses:
        bench = Port(buses.bus(consumes=()), ())
        ecm_id = contract().spec("BenchDriver").frame_id
        listener = Port(buses.bus(consumes=[ecm_id]), ["BenchDriver"])
        k = {"k": 0}
        driver = CycleDriver(bench, lambda: k["k"], PreviewDriver(cycle), lambda: speeds["v"], loop_time)
        seen, driver_inputs = [], []
        for cycle_k, v in ((0, 0.0), (750, 0.0), (751, 1.0)):   # 12.0 s: the trace moves, the car stands
            k["k"], speeds["v"] = cycle_k, v
            driver.service(0.0)
            driver_inputs.append(driver.pedal_brake)
            frame = listener.recv(0.0)
            seen.append((frame.signals["AtCycle"], frame.signals["Pedal"], frame.signals["Brake"]))
    assert seen[0] == (0, 0.0, pytest.approx(0.3, abs=1e-3))
    assert seen[1][0] == 750 and seen[1][1] == pytest.approx(round(driver_inputs[1][0], 3))
    assert seen[1][1] > 0.1 and seen[1][2] == 0.0
    assert seen[2][1] < seen[1][1] + 0.01   # the car moving at 1 m/s asks less than standing did
