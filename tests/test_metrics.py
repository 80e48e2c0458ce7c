"""Shift-quality metrics on synthetic truth records whose answers follow from their construction."""
import math

import numpy as np
import pytest

from shiftbench.tools.logs.metrics import METRIC_NAMES, find_shifts, shift_metrics

R1, R2 = 0.3609, 0.6481


def synthetic(dt=0.004, t_cmd=0.5, t_slip=0.8, t_lock=1.4, t_end=2.2):
    t = np.arange(dt, t_end + dt / 2, dt)
    a = np.full_like(t, 1.6)
    a[(t > t_cmd) & (t <= t_slip)] = 0.7                      # torque-phase dip
    a[(t > t_slip) & (t <= t_lock)] = 1.8                     # inertia-torque overshoot
    a[t > t_lock] = 1.0
    w2 = 100.0 + 0.0 * t
    w1 = np.where(t < t_slip, w2 / R1, np.where(t < t_lock, w2 / R1 + (w2 / R2 - w2 / R1) * (t - t_slip) / (t_lock - t_slip), w2 / R2))
    w1 = np.where((t >= t_slip) & (t < t_slip + 0.1), w1 + 2.0, w1)    # a 2 rad/s flare as the off-going lets go
    return {
        "t": t, "a_v": a, "w_1": w1, "w_2": w2,
        "lock_1": (t < t_slip).astype(float), "lock_2": (t >= t_lock).astype(float),
        "T_c1": np.zeros_like(t), "T_c2": np.where(t < t_lock, 120.0, 100.0) * (t > t_cmd),
        "P_d2": np.where(t > t_cmd, 40.0, 0.0),
    }


def test_metrics_of_a_synthetic_shift():
    tr = synthetic()
    m = shift_metrics(tr, 0.5, R1, R2)
    assert m["complete"] and set(METRIC_NAMES) <= set(m)
    # the first sample slipping and the first locked (exact: measured 0 and 1e-16 off)
    assert math.isclose(m["t_slip"], 0.8, abs_tol=1e-9) and math.isclose(m["t_lock"], 1.4, abs_tol=1e-9)
    assert math.isclose(m["a_pre"], 1.6) and math.isclose(m["a_post"], 1.0)
    assert math.isclose(m["torque_phase_dip_ratio"], 0.7) and math.isclose(m["overshoot_ratio"], 1.8)
    assert math.isclose(m["shift_time_s"], m["t_lock"] - 0.5)
    assert math.isclose(m["speed_phase_s"], m["t_lock"] - m["t_slip"])
    assert math.isclose(m["peak_jerk"], (1.8 - 0.7) / 0.004, rel_tol=1e-9)
    assert m["clutch_energy_1_j"] == 0.0
    assert math.isclose(m["engine_flare_rpm"], 2.0 * 60 / (2 * math.pi), rel_tol=1e-9)


def test_the_overshoot_window_starts_when_the_speed_phase_does():
    """overshoot_ratio is the speed-phase overshoot: the first-gear level before t_slip (here 1.6, above the
    speed phase's 1.2) must not count, as it did when the window started at t_cmd (it read 1.6 then)."""
    tr = synthetic()
    tr["a_v"] = np.where((tr["t"] > 0.8) & (tr["t"] <= 1.4), 1.2, tr["a_v"])
    m = shift_metrics(tr, 0.5, R1, R2)
    assert math.isclose(m["overshoot_ratio"], 1.2)
    t = tr["t"]
    tr["a_v"] = np.where((t > 1.5) & (t <= 1.56), 1.5, tr["a_v"])    # a lock-up shock before t_lock + 0.2 s
    tr["a_v"] = np.where((t > 1.64) & (t <= 1.7), 3.0, tr["a_v"])    # and a bump after it, outside the window
    m = shift_metrics(tr, 0.5, R1, R2)
    assert math.isclose(m["overshoot_ratio"], 1.5 / m["a_post"]) and m["a_post"] > 1.0


def test_clutch_energy_matches_a_direct_integral():
    tr = synthetic()
    m = shift_metrics(tr, 0.5, R1, R2)
    t = tr["t"]
    sel = (t >= 0.5) & (t <= m["t_lock"])
    p = np.abs(tr["T_c2"][sel] * (tr["w_1"][sel] - tr["w_2"][sel] / R2))
    direct = float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(t[sel])))
    assert math.isclose(m["clutch_energy_2_j"], direct, rel_tol=1e-12)
    # analytic: 120 N m x the slip over the torque phase, x the linearly closing slip after (+ the flare's 2 rad/s)
    slip0 = 100 / R1 - 100 / R2
    analytic = 120.0 * slip0 * 0.3 + 120.0 * (slip0 * 0.6 / 2 + 2.0 * 0.1)
    assert math.isclose(direct, analytic, rel_tol=0.01)      # measured 0.0034 (the 4 ms trapezoid)


def test_a_locked_clutch_slips_not_whatever_its_speeds_say():
    """Energy and flare count only the samples in which the clutch slips: the truth frames round the speeds to
    0.02 rad/s, so a locked clutch's w_1 - w_2/R reads up to 0.038 rad/s off zero (issue 20: E_c1 1.31 J
    in-process, 1.77 J from the log)."""
    tr = synthetic()
    t = tr["t"]
    tr["w_1"] = np.where((t >= 0.8) & (t < 0.9), tr["w_1"] - 2.0, tr["w_1"])   # no flare this time
    m = shift_metrics(tr, 0.5, R1, R2)
    rounding = np.where(np.arange(t.size) % 2, 0.01, -0.01)   # what the rounding could leave
    tr = dict(tr, w_1=tr["w_1"] + rounding * (tr["lock_1"] > 0.5), T_c1=np.full_like(t, 80.0))
    rounded = shift_metrics(tr, 0.5, R1, R2)
    assert rounded["engine_flare_rpm"] == m["engine_flare_rpm"] == 0.0
    slips = (t >= m["t_slip"] - 1e-9) & (t <= m["t_lock"] + 1e-9)   # the off-going slips from t_slip to the lock
    p = np.abs(80.0 * (tr["w_1"] - tr["w_2"] / R1))[slips]
    within = float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(t[slips])))
    # and the interval into t_slip: half its end sample (the locked sample before it counts nothing)
    assert math.isclose(rounded["clutch_energy_1_j"], within + 0.5 * p[0] * 0.004, rel_tol=1e-12)


def test_incomplete_shifts_are_reported_not_measured():
    tr = synthetic()
    short = {k: v[tr["t"] < 1.6] for k, v in tr.items()}
    m = shift_metrics(short, 0.5, R1, R2)
    assert not m["complete"] and "log ends" in m["reason"]
    held = dict(tr, lock_1=np.ones_like(tr["t"]))
    assert not shift_metrics(held, 0.5, R1, R2)["complete"]
    bounce = dict(tr, lock_2=((tr["t"] >= 1.4) & (tr["t"] < 1.45)).astype(float))
    m = shift_metrics(bounce, 0.5, R1, R2)
    assert not m["complete"] and "never locked for good" in m["reason"]


def test_structured_arrays_work_as_input():
    tr = synthetic()
    arr = np.zeros(tr["t"].size, dtype=[(k, float) for k in tr])
    for k, v in tr.items():
        arr[k] = v
    assert shift_metrics(arr, 0.5, R1, R2) == shift_metrics(tr, 0.5, R1, R2)


def test_find_shifts_from_status_and_from_truth():
    assert find_shifts(phase=[0, 0, 1, 1, 2, 3, 4, 4, 1, 2], t_phase=np.arange(10) * 0.016) == [0.032, 0.128]
    tr = synthetic()
    assert find_shifts(tr) == [float(tr["t"][tr["t"] <= 0.5 + 1e-12][-1])]
    no_cmd = {k: v for k, v in tr.items() if k != "P_d2"}
    assert math.isclose(find_shifts(no_cmd)[0], 0.8, abs_tol=1e-9)      # the first slipping sample


def test_find_shifts_from_truth_finds_downshifts():
    """The truth fallback finds a downshift too (docs/metrics.md): its on-coming's fill command is slot 1's
    rising from zero, or the lower pair loaded moves the old gear's lock from slot 1 to slot 2 (an upshift's
    higher pair, from slot 2 to slot 1); a test-cell reset to first gear is no shift."""
    t = np.arange(0.004, 2.0, 0.004)
    before, after = t <= 0.5 + 1e-12, t > 0.5 + 1e-12
    t_cmd = float(t[before][-1])
    # 6-5 on the pair (5, 6): slot 2 holds sixth, slot 1 fills from zero at t_cmd, slot 2 lets go at 0.8 s
    down = {"t": t, "lock_1": (t >= 1.2).astype(float), "lock_2": (t < 0.8).astype(float),
            "P_d1": np.where(after, 40.0, 0.0), "P_d2": np.full_like(t, 250.0)}
    assert find_shifts(down) == [t_cmd]
    # 3-2 from the pair (3, 4): the pair (2, 3) loaded at t_cmd moves third's lock from slot 1 to slot 2 and
    # slot 1's command from B's hold to C's fill (never zero); slot 2's rises from zero while it is locked
    switch = dict(down, lock_1=((t <= 0.5) | (t >= 1.2)).astype(float), lock_2=(after & (t < 0.8)).astype(float),
                  P_d1=np.where(after, 40.0, 250.0), P_d2=np.where(after, 250.0, 0.0))
    assert find_shifts(switch) == [t_cmd]
    # 3-4 from the pair (2, 3) (after a 2-3): the pair (3, 4) loaded moves third's lock from slot 2 to slot 1,
    # slot 2's command from B's hold to E's fill
    up = {"t": t, "lock_1": (after & (t < 0.8)).astype(float), "lock_2": ((t <= 0.5) | (t >= 1.2)).astype(float),
          "P_d1": np.where(after, 250.0, 0.0), "P_d2": np.where(after, 40.0, 250.0)}
    assert find_shifts(up) == [t_cmd]
    # a reset to first gear at 1.6 s after a 1-2: the lock back to slot 1 with slot 2 exhausted, slot 1's command
    # rising while it is locked
    reset = {"t": t, "lock_1": (t >= 1.6).astype(float), "lock_2": (t < 1.6).astype(float),
             "P_d1": np.where(t >= 1.6, 250.0, 0.0), "P_d2": np.where(t < 1.6, 250.0, 0.0)}
    assert find_shifts(reset) == []
    # without commands: each release of the gear, up or down (t_slip)
    bare = {k: v for k, v in down.items() if not k.startswith("P_d")}
    assert find_shifts(bare) == [pytest.approx(0.8, abs=1e-9)]
