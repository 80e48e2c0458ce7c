"""Speed sensors of every kind (plant) and the TCU's speeds and angles from them, against the plant's truth."""
import math

import numpy as np
import pytest

from shiftbench.dbc import Unwrapper, contract
from shiftbench.dbc.enums import CAPTURE_BITS, CAPTURE_LSB, PICKUPS, SENSOR_KINDS, SENSOR_SIGNALS
from shiftbench.params import ParameterError
from shiftbench.plant import PlantParams, initial_state, step
from shiftbench.plant.sensors import (EdgeCapture, EdgeTimeSensors, SensorParams, ToothedWheel, hermite_time,
                                      make_sensors)
from shiftbench.tcu.speed import EdgeSpeed, PulseSpeed
from shiftbench.tools.thesis.sensing import CASES, TABLE_ROWS, accuracy, sensor_run

C = contract()
DT = C.loop_time
TEN_MINUTES = int(600 / DT)


# --- pulse counts ---------------------------------------------------------------------------------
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


def _cycle_rows(state, P_d1, P_d2, k, samples=4):
    """(t, angles, speeds) rows of plant cycle k -> k+1 as the plant node hands them to its sensors."""
    angles = np.empty((samples + 1, 3))
    angles[0], w0 = state.shaft_angles, state.y[1:4].copy()
    rows = step(state, P_d1, P_d2, DT, samples, angles=angles[1:])
    t = (k + np.arange(samples + 1) / samples) * DT
    return t, angles, np.vstack([w0, np.column_stack([rows["w_1"], rows["w_2"], rows["w_wf"]])])


def test_counts_follow_the_plant_shaft_angles():
    p = PlantParams()
    state = initial_state(p, V=8.0)
    teeth = (69, 16, 48)
    sensors = make_sensors(SensorParams(kind="pulse-count", teeth_input=69, teeth_output=16, teeth_wheel=48), 0.0,
                           state.shaft_angles, state.y[1:4])
    speeds = [PulseSpeed(n, DT) for n in teeth]
    start = state.shaft_angles.copy()
    unwraps = [Unwrapper() for _ in range(3)]
    cycles = int(120 / DT)       # two minutes of first gear under constant throttle
    for k in range(1, cycles + 1):
        before = state.shaft_angles.copy()
        signals = sensors.read(*_cycle_rows(state, 250.0, 0.0, k - 1, samples=1))
        angles = state.shaft_angles
        for j, (n, name) in enumerate(zip(teeth, PICKUPS)):
            unwraps[j].update(signals[f"Pulses{name}"])
            w = speeds[j].update(signals[f"Pulses{name}"], k)
            if w is not None:
                true_mean = (angles[j] - before[j]) / DT
                assert abs(w - true_mean) <= 2 * math.pi / (n * DT) + 1e-9
    for j, n in enumerate(teeth):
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
    with pytest.raises(ParameterError, match="SensorParams.kind = 'hall'"):
        SensorParams(kind="hall")
    with pytest.raises(ParameterError, match="timer_resolution.*whole multiple"):
        SensorParams(timer_resolution=1.5e-6)
    assert SensorParams(timer_resolution=4e-6).timer_resolution == 4e-6


def test_pitch_error_is_seeded_and_periodic():
    a = ToothedWheel(16, pitch_error=0.2, seed=3)
    b = ToothedWheel(16, pitch_error=0.2, seed=3)
    angles = np.linspace(0, 40 * math.pi, 997)
    counts_a = [a.pulses(x) for x in angles]
    assert counts_a == [b.pulses(x) for x in angles]
    # a whole revolution always holds exactly `teeth` edges, and edge_angle is the inverse of pulses
    assert all(a.pulses(x + 2 * math.pi) - a.pulses(x) == 16 for x in angles)
    assert all(a.pulses(a.edge_angle(n) + 1e-9) == n and a.pulses(a.edge_angle(n) - 1e-9) == n - 1
               for n in range(-40, 40))


def test_each_kind_sends_the_signals_its_frames_carry():
    """The plant's sensors give exactly the pick-up signals of their kind's DBC frames, and the TCU reads those."""
    for kind in SENSOR_KINDS:
        frames = [C.spec(n) for n in C.sensor_frames(kind)]
        carried = {s for spec in frames for s in spec.payload if spec.sensor_kinds}
        expected = {prefix + p for prefix in SENSOR_SIGNALS[kind] for p in PICKUPS}
        state = initial_state(PlantParams(), V=8.0)
        sensors = make_sensors(SensorParams(kind=kind), 0.0, state.shaft_angles, state.y[1:4])
        assert set(sensors.read(*_cycle_rows(state, 250.0, 0.0, 0))) == expected
        assert carried - {"OutputShaftTorque", "TorqueSensorValid", "PlantCycle"} == expected
    for spec in C.messages:
        for name, bits in spec.wrap_bits.items():
            if name.startswith("EdgeTime"):
                assert bits == CAPTURE_BITS and spec.message.get_signal_by_name(name).scale * 1e-6 == CAPTURE_LSB


# --- edge times -----------------------------------------------------------------------------------
def _constant_speed_edges(teeth, omega, cycles, theta0=0.4321, pitch_error=0.0, jitter=0.0, lost=()):
    """Latch an EdgeCapture on a shaft turning at omega for ``cycles`` cycles; (speeds, angles) of an EdgeSpeed.

    ``lost``: cycles whose frame the TCU never gets.
    """
    wheel = ToothedWheel(teeth, 0.0, pitch_error=pitch_error, jitter=jitter, seed=5)
    pickup = EdgeCapture(wheel, 1e-6, 0.0, theta0, omega)
    speed = EdgeSpeed(teeth, DT)
    out = []
    for k in range(cycles):
        t = (k - 1 + np.arange(5) / 4) * DT
        counter, capture = pickup.latch(t, theta0 + omega * t, np.full(5, omega)) if k else pickup.latch(
            t[-1:], np.array([theta0]), np.array([omega]))
        if k not in lost:
            speed.update(counter, capture, k % 65536)
            out.append((k, speed.speed, speed.angle))
    return out


@pytest.mark.parametrize("teeth, omega", [(16, 41.7), (69, 523.6), (69, 89.6)])
def test_edge_periods_at_constant_speed_for_ten_minutes(teeth, omega):
    """Counter and capture timer wrap (16 bit, 20 bit of 1 us), frames go missing: the speed stays exact to the
    timer."""
    lost = set(range(1000, 1003)) | {20_000}
    rows = _constant_speed_edges(teeth, omega, TEN_MINUTES, lost=lost)
    pitch_time = 2 * math.pi / (teeth * omega)
    # a period of about one cycle measured with 1-us captures: |error| <= omega * 1 us / (dt - one tooth period)
    bound = omega * 1e-6 / (DT - pitch_time)
    errors = [abs(w - omega) for _, w, _ in rows if w is not None]
    assert len(errors) == TEN_MINUTES - len(lost) - 1
    assert max(errors) <= bound
    # the angle at the cycle instant, extrapolated from the last edge: the shaft's own to the timer too
    (k1, _, a1), *rest = [r for r in rows if r[1] is not None]
    assert max(abs((a - a1) - omega * (k - k1) * DT) for k, _, a in rest) <= 2 * omega * 1e-6 + 1e-9


@pytest.mark.parametrize("teeth", [16, 69])
@pytest.mark.parametrize("omega", [0.5, 1.0, 2.0, 5.0, 20.0])
def test_edge_periods_from_half_a_radian_per_second(teeth, omega):
    """Low speed: cycles without a new edge keep the period open; a constant speed is read exactly throughout.

    At 0.5 rad/s a 16-tooth wheel gives one edge every 0.79 s (49 cycles).
    """
    pitch_time = 2 * math.pi / (teeth * omega)
    cycles = int(3.2 * pitch_time / DT) + 5
    rows = _constant_speed_edges(teeth, omega, cycles)
    known = [w for _, w, _ in rows if w is not None]
    assert len(known) >= cycles - 2.1 * pitch_time / DT - 1    # from the second edge on
    assert max(abs(w - omega) for w in known) <= omega * 1e-6 / (pitch_time - 1e-6) + 1e-12


@pytest.mark.parametrize("teeth, omega", [(16, -41.7), (69, -89.6)])
def test_a_shaft_turning_backwards_reads_its_negative_speed_to_the_timer(teeth, omega):
    """Reverse: the counter counts down (and wraps downwards), the edges passed backwards are timed, so the period
    gives the negative speed to the timer as forwards (from the second edge on), and the pulse count its mean."""
    rows = _constant_speed_edges(teeth, omega, 5000, lost={1000, 1001, 1002})
    pitch_time = 2 * math.pi / (teeth * abs(omega))
    bound = abs(omega) * 1e-6 / (DT - pitch_time)
    errors = [abs(w - omega) for k, w, _ in rows if w is not None and k * DT > 2 * pitch_time]
    assert len(errors) > 4900 and max(errors) <= bound
    wheel, speed = ToothedWheel(teeth, 0.0), PulseSpeed(teeth, DT)
    readings = [speed.update(wheel.read(omega * k * DT, omega), k % 65536) for k in range(5000)]
    assert np.mean(readings[1:]) == pytest.approx(omega, rel=1e-3) and max(readings[1:]) < 0


def test_a_stopping_shaft_reads_a_speed_falling_to_zero():
    """Braking to standstill: the speed is the last period until the missing edge bounds it, then 1/t to zero."""
    teeth, w0, decel = 69, 5.0, 10.0          # stops after 0.5 s
    wheel = ToothedWheel(teeth)
    t_stop = w0 / decel

    def shaft(t):
        t = np.minimum(t, t_stop)
        return w0 * t - 0.5 * decel * t**2, np.maximum(w0 - decel * t, 0.0)

    pickup = EdgeCapture(wheel, 1e-6, 0.0, 0.0, w0)
    speed = EdgeSpeed(teeth, DT)
    pitch = 2 * math.pi / teeth
    readings = []
    for k in range(int(2.5 / DT)):
        t = (k - 1 + np.arange(5) / 4) * DT if k else np.zeros(1)
        theta, omega = shaft(t)
        speed.update(*pickup.latch(t, theta, omega), k)
        readings.append((k * DT, speed.speed, shaft(np.array(k * DT))[1], speed.edge_t))
    for t, w, true, _ in readings[2:]:
        if t < t_stop - 0.1:
            # a period ending at the last edge of a decelerating shaft: within the speed change over the window
            assert true <= w <= true + decel * (2 * DT + pitch / true)
    tail = [(t, w, last) for t, w, true, last in readings if t > t_stop + 0.2]
    assert all(b[1] <= a[1] for a, b in zip(tail, tail[1:]))                     # falling ...
    assert all(w == pytest.approx(pitch / (t - last), rel=1e-9) for t, w, last in tail)   # ... as one pitch / time
    assert 0 < tail[-1][1] < pitch / 1.9                                          # 2 s after the stop


def test_hermite_edge_times_are_exact_to_a_fraction_of_the_timer(open_loop_shift):
    """Edge times from the kernel's 4 ms samples against the same trajectory sampled every 0.25 ms.

    Measured over the open-loop shift (clutch events, the 65 Hz output-shaft ringing): 0.045 us
    at 16 teeth, 0.0006 us at 69 -- far below the 1 us capture resolution.
    """
    params, schedule, _ = open_loop_shift
    for teeth in (16, 69):
        state = initial_state(params, V=8.0, P_c1=schedule.P_hold)
        sp = SensorParams(teeth_input=teeth, teeth_output=teeth, teeth_wheel=teeth)
        coarse, fine = (EdgeTimeSensors(sp, 0.0, state.shaft_angles, state.y[1:4]) for _ in range(2))
        worst = 0.0
        for k in range(int(2.5 / DT)):
            t, angles, speeds = _cycle_rows(state, *schedule.commands(k * DT), k, samples=64)
            fine.read(t, angles, speeds)
            coarse.read(t[::16], angles[::16], speeds[::16])
            for a, b in zip(coarse.pickups, fine.pickups):
                assert a.count == b.count
                worst = max(worst, abs(a.capture - b.capture))
        assert worst < 0.2e-6, (teeth, worst)


def test_hermite_inversion_of_a_cubic():
    """The interpolant through a cubic angle is the cubic: its time is found to machine precision."""
    def theta(t):
        return 3.0 + 40.0 * t + 900.0 * t**2 - 5e4 * t**3

    def omega(t):
        return 40.0 + 1800.0 * t - 1.5e5 * t**2

    t0, t1 = 0.002, 0.006
    for s in np.linspace(0.01, 1.0, 25):
        t = t0 + s * (t1 - t0)
        assert hermite_time(theta(t), t0, t1, theta(t0), theta(t1), omega(t0), omega(t1)) == pytest.approx(t, abs=1e-15)


def test_the_compiled_edge_search_finds_the_same_times_bit_for_bit():
    """The plant node's edge search is hermite_time compiled: on 5,000 edges of random 4 ms intervals (speeds
    1-700 rad/s, angles up to 1e4 rad, the chord 10 % off either way) every time is the Python one exactly,
    and the node's edge-time pick-ups use it."""
    from shiftbench.plant.model import hermite_time_compiled
    from shiftbench.plant.node import PlantNode
    from shiftbench.port import Port
    from shiftbench.tools.running.lockstep import VirtualBuses
    rng = np.random.default_rng(23)
    for _ in range(5000):
        t0, (w0, w1) = rng.uniform(0, 100), rng.uniform(1, 700, 2)
        theta0 = rng.uniform(0, 1e4)
        theta1 = theta0 + 0.004 * (w0 + w1) / 2 * rng.uniform(0.9, 1.1)
        args = (theta0 + (theta1 - theta0) * rng.uniform(1e-6, 1), t0, t0 + 0.004, theta0, theta1, w0, w1)
        assert hermite_time_compiled(*args) == hermite_time(*args), args
    with VirtualBuses("edge-search") as buses:
        node = PlantNode(Port(buses.bus(consumes=()), ()))
        assert [p.edge_search for p in node.sensors.pickups] == [hermite_time_compiled] * 3


def test_edge_jitter_is_seeded_and_moves_the_capture_times():
    def captures(seed):
        wheel = ToothedWheel(69, 0.0, jitter=20e-6, seed=seed)
        pickup = EdgeCapture(wheel, 1e-6, 0.0, 0.1, 90.0)
        out = []
        for k in range(1, 200):
            t = (k - 1 + np.arange(5) / 4) * DT
            out.append(pickup.latch(t, 0.1 + 90.0 * t, np.full(5, 90.0)))
        return out
    a, b, c = captures(1), captures(1), captures(2)
    assert a == b and a != c
    speed = EdgeSpeed(69, DT)
    speeds = [speed.update(n, cap, k) for k, (n, cap) in enumerate(a, 1)]
    rms = np.sqrt(np.mean(np.square(np.array(speeds[1:]) - 90.0)))
    # two edges jittered by 20 us over a 16 ms period: a speed error of 90 * sqrt(2) * 20 us / 16 ms = 0.16 rad/s
    assert 0.1 < rms < 0.25, rms


# --- noisy speed ------------------------------------------------------------------------------------
def test_noisy_speed_is_the_truth_plus_seeded_white_noise():
    """Example 5.1's 0.22 (rad/s)^2 on w_2 over CAN; without noise the bus's 0.02 rad/s LSB is all that is left."""
    noisy = sensor_run(SensorParams(kind="noisy-speed"), "constant")
    err = noisy.measured - noisy.speeds
    n = len(err)
    assert np.all(np.abs(err.var(axis=0) - 0.22) < 4 * 0.22 * np.sqrt(2 / n))
    assert np.all(np.abs(err.mean(axis=0)) < 4 * np.sqrt(0.22 / n))
    assert abs(np.corrcoef(err[1:, 1], err[:-1, 1])[0, 1]) < 4 / np.sqrt(n)     # white
    again = sensor_run(SensorParams(kind="noisy-speed"), "constant")
    assert np.array_equal(again.measured, noisy.measured)
    other = sensor_run(SensorParams(kind="noisy-speed", seed=1), "constant")
    assert not np.array_equal(other.measured, noisy.measured)
    clean = sensor_run(SensorParams(kind="noisy-speed", noise_input=0.0, noise_output=0.0, noise_wheel=0.0),
                       "constant")
    quantisation = clean.measured - clean.speeds
    # at most half an LSB: a variance of at most 0.02^2/12 = 3.3e-5 (rad/s)^2, 0.015 % of the noise's
    assert np.abs(quantisation).max() <= 0.01 + 1e-9 and quantisation.var(axis=0).max() < 1e-4 * 0.22


# --- every kind against the truth (the README's table) ------------------------------------------------
# Edge times in the shift without pitch error: the reference is the cycle mean, the measurement the mean
# over the edge window (up to a tooth period off it), and the direct difference keeps the half-cycle lag of
# a mean speed through the 65 Hz output-shaft ringing: bounds at about three times the measured errors
# (speed 0.234 / 0.0375 rad/s, accel 102 / 91, of which the sensor 11.5 / 1.45 rad/s^2 at 16 / 69 teeth).
EDGE_SHIFT = {16: {"speed": 0.7, "accel": 300.0, "accel_sensor": 35.0},
              69: {"speed": 0.12, "accel": 275.0, "accel_sensor": 5.0}}


def _bound(kind, teeth, pitch, case, what, run):
    """The largest error of the output shaft's speed (rad/s) or direct-difference acceleration (rad/s^2).

    Pulse counts: one pulse per cycle q (two once pitch errors or acceleration move edges across
    the latch); at constant speed successive counts differ by at most one, so the difference by at
    most q/dt.  Edge times: the 1-us captures, and with pitch error each edge off by delta pitch, a
    period over about a cycle by up to 2 max|delta| pitch (the wheel's own delta, same seed as the
    plant's); in the shift without pitch error :data:`EDGE_SHIFT`.  Noisy speed: 5 standard
    deviations of the noise (0.22 (rad/s)^2) and of the difference of two samples.
    """
    w = run.speeds[:, 1]
    base = what.split("_")[0]
    if kind == "noisy-speed":
        return {"speed": 5 * 0.22**0.5, "accel": 5 * (2 * 0.22) ** 0.5 / DT}[base]
    if kind == "pulse-count":
        q = 2 * math.pi / (teeth * DT)
        exact = not pitch and case == "constant"
        return {"speed": q if exact else 2 * q, "accel": (1 if exact else 4) * q / DT}[base] + 1e-9
    if case == "shift" and not pitch:
        return EDGE_SHIFT[teeth][what]
    pitch_time = 2 * math.pi / (teeth * w.min())
    delta = ToothedWheel(teeth, 0.0, pitch, seed=(0, 1))._edges / (2 * math.pi / teeth) - np.arange(teeth) - 0.5
    speed = w.max() * (1e-6 + 2 * np.abs(delta).max() * pitch_time) / (DT - pitch_time)
    lag = 300.0 if case == "shift" and what == "accel" else 0.0   # the shift's lag, as in EDGE_SHIFT
    return {"speed": speed, "accel": 2 * speed / DT + lag, "accel_sensor": 2 * speed / DT}[what]


@pytest.fixture(scope="module")
def table():
    """The accuracy of every row of the README's table (tools/thesis/sensing.py), both cases."""
    out = {}
    for kind, teeth, pitch in TABLE_ROWS:
        sensors = SensorParams(kind=kind) if teeth is None else SensorParams(
            kind=kind, teeth_input=teeth, teeth_output=teeth, teeth_wheel=teeth, pitch_error=pitch)
        for case in CASES:
            run = sensor_run(sensors, case)
            out[kind, teeth, pitch, case] = (run, accuracy(run)["w_2"])
    return out


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("kind, teeth, pitch", TABLE_ROWS)
def test_accuracy_against_the_truth(table, kind, teeth, pitch, case):
    run, r = table[kind, teeth, pitch, case]
    for what in ("speed", "accel", "accel_sensor"):
        assert r[what]["max"] <= _bound(kind, teeth, pitch, case, what, run), (what, r[what])
        assert r[what]["rms"] <= r[what]["max"]


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("teeth", [16, 69])
def test_edge_times_resolve_what_pulse_counts_cannot(table, teeth, case):
    """At the same wheel, edge periods are two orders of magnitude finer than counts per cycle."""
    edges = table["edge-time", teeth, 0.0, case][1]
    pulses = table["pulse-count", teeth, 0.0, case][1]
    assert edges["speed"]["rms"] < pulses["speed"]["rms"] / 100
    assert edges["accel_sensor"]["rms"] < pulses["accel_sensor"]["rms"] / 100
    # the acceleration against the true cycle mean keeps the half-cycle lag of every mean-speed sensor
    if case == "shift":
        assert edges["accel"]["rms"] > 5 * edges["accel_sensor"]["rms"]
