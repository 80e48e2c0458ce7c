"""Shift-quality metrics: the one implementation of docs/metrics.md.

Input is a mapping of truth arrays (field name -> 1-D array; a numpy structured
array works as is) with at least ``t`` (s), ``a_v`` (vehicle acceleration, m/s^2),
``lock_1``, ``lock_2`` (0/1), ``w_1``, ``w_2`` (rad/s), ``T_c1``, ``T_c2`` (N m),
sampled as the plant's truth channel (4 ms by default).  Tests, the log tools and
the figures all call :func:`shift_metrics`.

Times: ``t_cmd`` = shift request accepted by the TCU (see :func:`find_shifts`),
``t_slip`` = first sample after ``t_cmd`` with the off-going clutch unlocked,
``t_lock`` = first on-coming lock after ``t_slip`` that holds to ``t_lock + 0.4 s``
(a lock that lets go again is a lock-up shock, not the end of the shift).
The definitions are written out in docs/metrics.md.

:func:`tcu_shifts` reads what a log without truth still shows: the TCU's own
account of each shift from ``TcuStatus`` (request, phases, triggers, its
shift time).
"""
from __future__ import annotations

import math

import numpy as np

from ..dbc.enums import ShiftPhase

# Names exactly as docs/metrics.md; clutch_energy_j is reported per clutch.
METRIC_NAMES = (
    "t_cmd", "t_slip", "t_lock", "a_pre", "a_post", "torque_phase_dip_ratio", "overshoot_ratio",
    "shift_time_s", "speed_phase_s", "peak_jerk", "clutch_energy_1_j", "clutch_energy_2_j",
    "engine_flare_rpm",
)
PRE_WINDOW = 0.2          # s before t_cmd for a_pre
POST_WINDOW = (0.2, 0.4)  # s after t_lock for a_post
OVERSHOOT_AFTER = 0.2     # s after t_lock still counted for the overshoot


_trapezoid = getattr(np, "trapezoid", None) or np.trapz  # numpy >= 2 renamed trapz


def _array(truth, name):
    try:
        return np.asarray(truth[name], dtype=float)
    except (KeyError, ValueError, IndexError):
        raise KeyError(f"truth has no field {name!r}") from None


def _window_mean(t, a, lo, hi):
    sel = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    return float(a[sel].mean()) if sel.any() else math.nan


def shift_metrics(truth, t_cmd, R_1, R_2, t_end=None):
    """Metrics of the shift requested at ``t_cmd`` (s) for speed ratios R_1, R_2.

    ``t_end`` (s): the truth after it belongs to something else (the next shift's
    request, a test-cell reset of a series) and is not looked at.

    Returns a dict: ``complete`` (bool); when True, every name of
    :data:`METRIC_NAMES`; when False, ``reason`` (no off-going release, no lasting
    on-coming lock, or the log ends before ``t_lock + 0.4 s``).

    ``overshoot_ratio`` is max a over [t_slip, t_lock + 0.2 s] / a_post: the speed-phase
    overshoot (from t_cmd the first-gear level, about 1.7 a_post, would always be the
    maximum and the ratio would measure the gear step).
    ``peak_jerk`` is max |da/dt| over [t_cmd, t_lock + 0.2 s], da/dt by forward
    differences of ``a_v`` between consecutive truth samples (4 ms: resolves the
    lock-up shock).  Clutch energies are the trapezoidal integral of
    |T_ci (w_1 - w_2/R_i)| over [t_cmd, t_lock]; the engine flare is
    max(0, max(w_1 - w_2/R_1)) over the same window, in rpm.
    """
    if t_end is not None:
        truth = {name: _array(truth, name)[_array(truth, "t") <= t_end + 1e-9]
                 for name in ("t", "a_v", "lock_1", "lock_2", "w_1", "w_2", "T_c1", "T_c2")}
    t = _array(truth, "t")
    a = _array(truth, "a_v")
    lock1 = _array(truth, "lock_1") > 0.5
    lock2 = _array(truth, "lock_2") > 0.5
    w1, w2 = _array(truth, "w_1"), _array(truth, "w_2")
    T_c1, T_c2 = _array(truth, "T_c1"), _array(truth, "T_c2")
    after = t >= t_cmd - 1e-9
    slipping = np.flatnonzero(after & ~lock1)
    if slipping.size == 0:
        return {"complete": False, "reason": "the off-going clutch never released after t_cmd"}
    i_slip = slipping[0]
    t_slip = float(t[i_slip])
    i_lock = None
    for i in np.flatnonzero(lock2 & (np.arange(t.size) > i_slip)):
        if i > 0 and lock2[i - 1]:
            continue
        horizon = (t >= t[i]) & (t <= t[i] + POST_WINDOW[1] + 1e-9)
        if t[-1] < t[i] + POST_WINDOW[1] - 1e-9:
            return {"complete": False, "reason": f"log ends {t[-1]:.3f} s, before t_lock + {POST_WINDOW[1]} s"}
        if lock2[horizon].all():
            i_lock = i
            break
    if i_lock is None:
        return {"complete": False, "reason": "the on-coming clutch never locked for good after t_slip"}
    t_lock = float(t[i_lock])
    a_pre = _window_mean(t, a, t_cmd - PRE_WINDOW, t_cmd)
    a_post = _window_mean(t, a, t_lock + POST_WINDOW[0], t_lock + POST_WINDOW[1])
    shift = after & (t <= t_lock + 1e-9)
    wide = after & (t <= t_lock + OVERSHOOT_AFTER + 1e-9)
    speed_phase = wide & (t >= t_slip - 1e-9)
    jerk = np.abs(np.diff(a) / np.diff(t))
    jerk_sel = wide[1:] & wide[:-1]

    def energy(T_c, R):
        p = np.abs(T_c[shift] * (w1[shift] - w2[shift] / R))
        return float(_trapezoid(p, t[shift])) if p.size > 1 else 0.0

    flare = float(np.max(w1[shift] - w2[shift] / R_1)) if shift.any() else 0.0
    return {
        "complete": True,
        "t_cmd": float(t_cmd),
        "t_slip": t_slip,
        "t_lock": t_lock,
        "a_pre": a_pre,
        "a_post": a_post,
        "torque_phase_dip_ratio": float(a[shift].min() / a_post),
        "overshoot_ratio": float(a[speed_phase].max() / a_post),
        "shift_time_s": t_lock - float(t_cmd),
        "speed_phase_s": t_lock - t_slip,
        "peak_jerk": float(jerk[jerk_sel].max()) if jerk_sel.any() else 0.0,
        "clutch_energy_1_j": energy(T_c1, R_1),
        "clutch_energy_2_j": energy(T_c2, R_2),
        "engine_flare_rpm": max(0.0, flare) * 60.0 / (2.0 * math.pi),
    }


def find_shifts(truth=None, phase=None, t_phase=None):
    """Candidate t_cmd (s) of every shift in a log.

    From the TCU status when there is one (``phase`` values with times ``t_phase``:
    each cycle where the phase leaves IDLE (0) or DONE (4) for FILL (1) or later
    active phases); otherwise from the truth channel: each instant the on-coming
    command ``P_d2`` rises from zero (the fill command), or, without ``P_d2``,
    each release of a locked off-going clutch (``lock_1`` 1 -> 0, which is t_slip,
    a late estimate of t_cmd).
    """
    if phase is not None:
        starts = _starts(phase)
        return [float(np.asarray(t_phase, dtype=float)[i]) for i in starts]
    if truth is None:
        return []
    t = _array(truth, "t")
    names = truth.dtype.names if hasattr(truth, "dtype") and truth.dtype.names else tuple(truth)
    if "P_d2" in names:
        p = _array(truth, "P_d2") > 0.0
        # a row's P_d2 was applied over the sample interval ending at that row
        return [float(t[i]) for i in np.flatnonzero(~p[:-1] & p[1:])]
    lock1 = _array(truth, "lock_1") > 0.5
    return [float(t[i]) for i in np.flatnonzero(lock1[:-1] & ~lock1[1:]) + 1]


_ACTIVE = [int(p) for p in ShiftPhase if p.active]
_AT_REST = [int(ShiftPhase.IDLE), int(ShiftPhase.DONE), int(ShiftPhase.FAULT)]


def _starts(phase):
    """Indices where the phase goes from at rest (IDLE, DONE, FAULT) to an active phase."""
    ph = np.asarray(phase, dtype=float)
    rest, active = np.isin(ph, _AT_REST), np.isin(ph, _ACTIVE)
    return np.flatnonzero(rest[:-1] & active[1:]) + 1


def tcu_shifts(tcu):
    """The TCU's own account of each shift, from decoded ``TcuStatus`` columns (no truth needed).

    Per shift: ``t_cmd`` (the phase leaves rest), the first instant of each later
    phase and trigger, ``outcome`` (done, fault or unfinished), ``tcu_shift_time_s``
    (t_cmd to DONE) and the fault flags seen.
    """
    t = np.asarray(tcu["t"], dtype=float)
    ph = np.asarray(tcu["ShiftPhase"], dtype=float)
    starts = list(_starts(ph))
    out = []
    for n, i in enumerate(starts):
        end = starts[n + 1] if n + 1 < len(starts) else len(t)
        seg = slice(i, end)

        def first(mask):
            hit = np.flatnonzero(mask[seg])
            return float(t[i + hit[0]]) if hit.size else None

        row = {"t_cmd": float(t[i])}
        for phase in (ShiftPhase.TORQUE, ShiftPhase.SPEED, ShiftPhase.DONE, ShiftPhase.FAULT):
            row[f"t_{phase.name.lower()}"] = first(ph == int(phase))
        for k in (1, 2, 3):
            if f"Trigger{k}" in tcu:
                row[f"t_trigger_{k}"] = first(np.asarray(tcu[f"Trigger{k}"]) > 0.5)
        row["outcome"] = "done" if row["t_done"] is not None else "fault" if row["t_fault"] is not None else "unfinished"
        row["tcu_shift_time_s"] = None if row["t_done"] is None else row["t_done"] - row["t_cmd"]
        if "FaultFlags" in tcu:
            row["fault_flags"] = int(np.bitwise_or.reduce(np.asarray(tcu["FaultFlags"])[seg].astype(np.int64)))
        out.append(row)
    return out


def log_shifts(truth, R_1, R_2, tcu=None, resets=()):
    """Metrics of every shift in a decoded log: ``truth`` rows and (optional) TCU status columns.

    ``R_1``, ``R_2``: the plant's speed ratios (see :func:`.analysis.plant_ratios`).

    ``tcu`` is a mapping with ``t`` and ``ShiftPhase`` (as decoded from
    ``TcuStatus``); without it the shift starts are taken from the truth channel
    (see :func:`find_shifts`).  ``resets``: times (s) of the test-cell resets of a
    series.  Each shift is measured up to the next shift start or reset, whichever
    comes first.  Returns a list of :func:`shift_metrics` dicts.
    """
    if truth is None or len(truth) == 0:
        return []
    if tcu is not None and "ShiftPhase" in tcu:
        starts = find_shifts(phase=tcu["ShiftPhase"], t_phase=tcu["t"])
    else:
        starts = find_shifts(truth)
    bounds = sorted(set(starts) | {float(r) for r in resets})
    return [shift_metrics(truth, t_cmd, R_1, R_2, next((b for b in bounds if b > t_cmd + 1e-9), None))
            for t_cmd in starts]
