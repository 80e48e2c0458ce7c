"""Toothed-wheel sensors (plant) and pulse-count speeds (TCU)."""
import math

import numpy as np
import pytest

from shiftbench.dbc import Unwrapper, contract
from shiftbench.params import ParameterError
from shiftbench.plant import PlantParams, initial_state, step
from shiftbench.plant.sensors import SensorParams, ShaftSensors, ToothedWheel
from shiftbench.tcu.speed import PulseSpeed

DT = contract().loop_time
TEN_MINUTES = int(600 / DT)


@pytest.mark.parametrize("teeth, omega, pitch_error, jitter", [
    (16, 41.7, 0.0, 0.0),          # Example 5.2 wheel, ~400 rpm
    (69, 523.6, 0.0, 0.0),         # Example 5.3 wheel, 5000 rpm: the counter wraps ~50 times
    (69, 311.3, 0.1, 20e-6),       # with tooth-pitch error and edge jitter
])
def test_ten_minutes_at_constant_speed(teeth, omega, pitch_error, jitter):
    theta0 = 1.234
    wheel = ToothedWheel(teeth, theta0, pitch_error=pitch_error, jitter=jitter, seed=7)
    speed = PulseSpeed(teeth, DT)
    unwrap = Unwrapper()
    quantum = 2 * math.pi / (teeth * DT)      # one pulse per cycle, rad/s
    worst = 0.0
    for k in range(1, TEN_MINUTES + 1):
        counter = wheel.read(theta0 + omega * k * DT, omega)
        total = unwrap.update(counter)
        w = speed.update(counter, k % 65536)
        if w is not None:
            worst = max(worst, abs(w - omega))
    revolutions = omega * TEN_MINUTES * DT / (2 * math.pi)
    assert total > 65536 or teeth == 16
    assert abs(total - teeth * revolutions) <= 1.0
    # wrap-around is invisible: every cycle's speed is within the quantisation of the pick-up
    # (one pulse; two with pitch error and jitter moving edges across the latch instant)
    assert worst <= (1 if pitch_error == 0 and jitter == 0 else 2) * quantum + 1e-9


def test_counts_follow_the_plant_shaft_angles():
    p = PlantParams()
    state = initial_state(p, V=8.0)
    sensors = ShaftSensors(SensorParams(teeth_input=69, teeth_output=16, teeth_wheel=48), state.shaft_angles)
    speeds = [PulseSpeed(n, DT) for n in (69, 16, 48)]
    start = state.shaft_angles.copy()
    unwraps = [Unwrapper() for _ in range(3)]
    cycles = int(120 / DT)       # two minutes of first gear under constant throttle
    for k in range(1, cycles + 1):
        before = state.shaft_angles.copy()
        step(state, P_d1=250.0, P_d2=0.0, dt=DT)
        angles = state.shaft_angles
        counters = sensors.read(angles, state.y[[1, 2, 3]])
        for j, (n, counter) in enumerate(zip((69, 16, 48), counters)):
            unwraps[j].update(counter)
            w = speeds[j].update(counter, k)
            if w is not None:
                true_mean = (angles[j] - before[j]) / DT
                assert abs(w - true_mean) <= 2 * math.pi / (n * DT) + 1e-9
    for j, n in enumerate((69, 16, 48)):
        expected = n * (state.shaft_angles[j] - start[j]) / (2 * math.pi)
        assert abs(unwraps[j].value - expected) <= 1.0


def test_missed_frames_and_cycle_wrap():
    speed = PulseSpeed(16, DT)
    omega = 100.0
    pulses = lambda k: int(16 * omega * k * DT / (2 * math.pi))  # noqa: E731
    speed.update(pulses(65530) % 65536, 65530)
    # three frames lost and the cycle counter wraps meanwhile
    w = speed.update(pulses(65539) % 65536, 65539 % 65536)
    assert w == pytest.approx(2 * math.pi * (pulses(65539) - pulses(65530)) / (16 * 9 * DT))
    assert abs(w - omega) <= 2 * math.pi / (16 * 9 * DT)


def test_sensor_parameters_are_validated():
    with pytest.raises(ParameterError, match="teeth"):
        ToothedWheel(0)
    with pytest.raises(ParameterError, match="whole number"):
        SensorParams(teeth_output=16.5)
    with pytest.raises(ParameterError, match="jitter"):
        SensorParams(jitter=-1.0)


def test_pitch_error_is_seeded_and_periodic():
    a = ToothedWheel(16, pitch_error=0.2, seed=3)
    b = ToothedWheel(16, pitch_error=0.2, seed=3)
    angles = np.linspace(0, 40 * math.pi, 997)
    counts_a = [a.pulses(x) for x in angles]
    assert counts_a == [b.pulses(x) for x in angles]
    # a whole revolution always holds exactly `teeth` edges
    assert all(a.pulses(x + 2 * math.pi) - a.pulses(x) == 16 for x in angles)
