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
The definitions are written out in docs/metrics.md.  :class:`ShiftEnd` tells a
running simulation when it has covered every window of them.

:func:`tcu_shifts` reads what a log without truth still shows: the TCU's own
account of each shift from ``TcuStatus`` (request, phases, triggers, its
shift time).
"""
from __future__ import annotations

import math

import numpy as np

from ...dbc.enums import ShiftPhase

# Names exactly as docs/metrics.md; clutch_energy_j is reported per clutch.
METRIC_NAMES = (
    "t_cmd", "t_slip", "t_lock", "a_pre", "a_post", "torque_phase_dip_ratio", "overshoot_ratio",
    "shift_time_s", "speed_phase_s", "peak_jerk", "clutch_energy_1_j", "clutch_energy_2_j",
    "engine_flare_rpm", "sync_error_rpm", "torque_hole_ratio", "engagement_shock_ratio",
)
#: the four shift types (direction by the slot that lets go, power-on or coast by the engine torque)
SHIFT_TYPES = ("power-on-up", "power-on-down", "coast-up", "coast-down")
PRE_WINDOW = 0.2          # s before t_cmd for a_pre
#: N m: a shift is power-on when the engine torque before it is above this (the TCU calibration's
#: ``coast_torque``: the idle-speed controller's own torque at a stop is no driver's power)
COAST_TORQUE = 10.0
POST_WINDOW = (0.2, 0.4)  # s after t_lock for a_post
OVERSHOOT_AFTER = 0.2     # s after t_lock still counted for the overshoot
TIE_UP_SHARE = 0.2        # of an element's capacity at holding pressure: above it in both slots is a tie-up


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
    """Metrics of the shift requested at ``t_cmd`` (s) for speed ratios R_1, R_2 of the pair's slots.

    Any single-step shift of the pair (g, g+1) (slot 1 = the element of g, R_1 = R_g; slot 2 = that of
    g+1): an upshift when slot 1 is locked at ``t_cmd`` (slot 1 off-going, slot 2 on-coming, the thesis's
    C1/C2), a downshift when slot 2 is (the reverse).  ``shift_type`` says which, and whether power-on or
    coast: the mean engine torque ``T_e`` over [t_cmd - 0.2 s, t_cmd] above :data:`COAST_TORQUE` or not.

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
    |T_ci (w_1 - w_2/R_i)| over [t_cmd, t_lock], zero while clutch i is locked; the engine flare is
    max(0, max(w_1 - w_2/R_1)) over the samples of that window in which the off-going clutch slips, in rpm.
    A locked clutch has no slip: its lock flag says so exactly, where the speeds' rounding in the truth
    frames would leave up to half a step of each speed (docs/metrics.md, from a log).
    """
    names = truth.dtype.names if hasattr(truth, "dtype") and truth.dtype.names else tuple(truth)
    fields = ("t", "a_v", "lock_1", "lock_2", "w_1", "w_2", "T_c1", "T_c2") + (("T_e",) if "T_e" in names else ())
    if t_end is not None:
        truth = {name: _array(truth, name)[_array(truth, "t") <= t_end + 1e-9] for name in fields}
    t = _array(truth, "t")
    a = _array(truth, "a_v")
    lock1 = _array(truth, "lock_1") > 0.5
    lock2 = _array(truth, "lock_2") > 0.5
    w1, w2 = _array(truth, "w_1"), _array(truth, "w_2")
    T_c1, T_c2 = _array(truth, "T_c1"), _array(truth, "T_c2")
    after = t >= t_cmd - 1e-9
    # without the engine torque (a truth table of an older log) the thesis's: power-on
    T_e = _window_mean(t, _array(truth, "T_e"), t_cmd - PRE_WINDOW, t_cmd) if "T_e" in fields else math.inf
    power = "power-on" if T_e > COAST_TORQUE else "coast"
    # the off-going slot is the one that held the gear until the speed phase: the last locked before the first
    # sample with neither locked (the plant may load the shift's pair in its slots after t_cmd)
    slipping = np.flatnonzero(after & ~lock1 & ~lock2)
    if slipping.size == 0:
        return {"complete": False, "reason": "the off-going clutch never released after t_cmd"}
    i_slip = slipping[0]
    down = bool(i_slip > 0 and lock2[i_slip - 1])
    lock_on = lock1 if down else lock2
    kind = power + ("-down" if down else "-up")
    t_slip = float(t[i_slip])
    i_lock = None
    for i in np.flatnonzero(lock_on & (np.arange(t.size) > i_slip)):
        if i > 0 and lock_on[i - 1]:
            continue
        horizon = (t >= t[i]) & (t <= t[i] + POST_WINDOW[1] + 1e-9)
        if t[-1] < t[i] + POST_WINDOW[1] - 1e-9:
            return {"complete": False, "shift_type": kind,
                    "reason": f"log ends {t[-1]:.3f} s, before t_lock + {POST_WINDOW[1]} s"}
        if lock_on[horizon].all():
            i_lock = i
            break
    if i_lock is None:
        return {"complete": False, "shift_type": kind,
                "reason": "the on-coming clutch never locked for good after t_slip"}
    t_lock = float(t[i_lock])
    a_pre = _window_mean(t, a, t_cmd - PRE_WINDOW, t_cmd)
    a_post = _window_mean(t, a, t_lock + POST_WINDOW[0], t_lock + POST_WINDOW[1])
    shift = after & (t <= t_lock + 1e-9)
    wide = after & (t <= t_lock + OVERSHOOT_AFTER + 1e-9)
    speed_phase = wide & (t >= t_slip - 1e-9)
    jerk = np.abs(np.diff(a) / np.diff(t))
    jerk_sel = wide[1:] & wide[:-1]

    def energy(T_c, R, locked):
        p = np.where(locked[shift], 0.0, np.abs(T_c[shift] * (w1[shift] - w2[shift] / R)))
        return float(_trapezoid(p, t[shift])) if p.size > 1 else 0.0

    # the input above the lower gear's synchronous speed while slot 1 slips (upshift: the off-going let go
    # too early; downshift: the input overshoots its target)
    off_slips = shift & ~lock1
    flare = float(np.max(w1[off_slips] - w2[off_slips] / R_1)) if off_slips.any() else 0.0
    # the input past the target's synchronous speed before the on-coming locked: over it in a downshift
    # (the input rises to it), under it in an upshift
    R_on, side = (R_1, 1.0) if down else (R_2, -1.0)
    speed = shift & (t >= t_slip - 1e-9) & ~lock_on
    past = side * (w1[speed] - w2[speed] / R_on)
    # levels signed by the direction the vehicle is driven (coast: decelerating, a_post < 0)
    sign = 1.0 if a_post >= 0 else -1.0
    level = min(sign * a_pre, sign * a_post)
    settle = (t >= t_lock - 1e-9) & (t <= t_lock + OVERSHOOT_AFTER + 1e-9)
    return {
        "complete": True,
        "shift_type": kind,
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
        "clutch_energy_1_j": energy(T_c1, R_1, lock1),
        "clutch_energy_2_j": energy(T_c2, R_2, lock2),
        "engine_flare_rpm": max(0.0, flare) * 60.0 / (2.0 * math.pi),
        "sync_error_rpm": max(0.0, float(past.max()) if past.size else 0.0) * 60.0 / (2.0 * math.pi),
        "torque_hole_ratio": float((sign * a[shift]).min() / level),
        "engagement_shock_ratio": float((sign * a[settle]).max() / (sign * a_post)),
    }


def tie_up_s(truth, metrics, capacity) -> float:
    """The longest time (s) both slots carry more than 20 % of ``capacity`` (N m per slot: each element's at
    holding pressure) while the off-going slot slips, over [t_cmd, t_lock] of a complete shift's ``metrics``:
    two elements fighting across a slip, not the torque phase's handover from a locked off-going one."""
    t = _array(truth, "t")
    w = (t >= metrics["t_cmd"] - 1e-9) & (t <= metrics["t_lock"] + 1e-9)
    off = "lock_2" if metrics["shift_type"].endswith("down") else "lock_1"
    both = ((np.abs(_array(truth, "T_c1")[w]) > TIE_UP_SHARE * capacity[0])
            & (np.abs(_array(truth, "T_c2")[w]) > TIE_UP_SHARE * capacity[1]) & (_array(truth, off)[w] < 0.5))
    longest = run = 0
    for b in both.tolist():
        run = run + 1 if b else 0
        longest = max(longest, run)
    return longest * float(np.median(np.diff(t))) if t.size > 1 else 0.0


#: s at the end of a garage engagement's window whose mean output torque is its steady level
GARAGE_STEADY_WINDOW = 0.2
#: of the steady level: the output torque within it from the engagement on
GARAGE_BAND = 0.1


def garage_metrics(truth, t_cmd: float, t_end: float) -> dict:
    """A garage engagement's metrics (docs/metrics.md, "Garage engagement"): the lever moved out of neutral at
    ``t_cmd`` (s), the element engaging by ``t_end`` (s; the window ends there, the output torque steady).

    ``garage_time_s``: from ``t_cmd`` to the first sample from which the output shaft torque T_s stays within
    :data:`GARAGE_BAND` of its steady level (its mean over the last :data:`GARAGE_STEADY_WINDOW` s of the window);
    ``garage_shock_ratio``: max |T_s| over the window / |steady level| (1: the torque rises without overshoot);
    ``peak_torque_rate``: max |dT_s/dt| (N m/s, differences of consecutive samples); ``creep_speed``: max |V| (m/s).
    """
    t, T_s, V = _array(truth, "t"), _array(truth, "T_s"), _array(truth, "V")
    w = (t >= t_cmd - 1e-9) & (t <= t_end + 1e-9)
    t, T_s, V = t[w], T_s[w], V[w]
    steady = _window_mean(t, T_s, t_end - GARAGE_STEADY_WINDOW, t_end)
    outside = np.flatnonzero(np.abs(T_s - steady) > GARAGE_BAND * abs(steady))
    settled = outside[-1] + 1 if outside.size else 0
    return {"garage_time_s": float(t[settled] - t_cmd) if settled < t.size else math.nan,
            "garage_shock_ratio": float(np.max(np.abs(T_s)) / abs(steady)),
            "peak_torque_rate": float(np.max(np.abs(np.diff(T_s) / np.diff(t)))) if t.size > 1 else 0.0,
            "creep_speed": float(np.max(np.abs(V))), "steady_output_torque": steady}


class ShiftEnd:
    """Watches truth rows as a run produces them: has the run covered every window of :func:`shift_metrics`?

    True from the first row at which the on-coming clutch has held, since a lock
    that began after the off-going released (t_slip), for ``POST_WINDOW[1]``
    (0.4 s): the t_lock :func:`shift_metrics` would find.  The metrics of a run
    stopped there are those of the longer run (every window ends by then).
    """

    def __init__(self, t_cmd: float):
        self.t_cmd = t_cmd
        self.slipped = False
        self.held = (False, False)   # the slots' locks of the previous row, until the slip
        self.on = 1                  # the on-coming slot's lock column (0: lock_1, a downshift)
        self.locked = False          # the on-coming's lock of the previous row
        self.since = None            # t of the lock that holds so far (a candidate t_lock)

    def update(self, rows) -> bool:
        """Take the next truth rows (structured, in time order); True once the shift is measurable."""
        t = rows["t"]
        for ti, l1, l2 in zip(t.tolist(), rows["lock_1"].tolist(), rows["lock_2"].tolist()):
            locks = (l1 > 0.5, l2 > 0.5)
            if not self.slipped:
                # as shift_metrics: the slip starts at the first sample from t_cmd with neither slot locked
                self.slipped = ti >= self.t_cmd - 1e-9 and not any(locks)
                if self.slipped:
                    self.on = 0 if self.held[1] else 1
                self.held = locks
            elif locks[self.on] and not self.locked:
                self.since = ti
            elif not locks[self.on]:
                self.since = None
            self.locked = locks[self.on]
        return self.since is not None and float(t[-1]) >= self.since + POST_WINDOW[1] - 1e-9


def find_shifts(truth=None, phase=None, t_phase=None, gear=None):
    """Candidate t_cmd (s) of every shift in a log, up or down.

    From the TCU status when there is one (``phase`` values with times ``t_phase``:
    each cycle where the phase leaves IDLE (0) or DONE (4) for FILL (1) or later
    active phases; with its ``gear`` column, not where the gear is neutral (0): an engagement from neutral
    at speed, no single-step shift); otherwise from the truth channel (:func:`truth_shift_starts`).
    """
    if phase is not None:
        starts = _starts(phase)
        if gear is not None:
            starts = [i for i in starts if np.asarray(gear)[i] != 0]
        return [float(np.asarray(t_phase, dtype=float)[i]) for i in starts]
    if truth is None:
        return []
    return truth_shift_starts(truth)


def truth_shift_starts(truth):
    """t_cmd (s) of every shift, up or down, from the truth channel alone (a log without TCU status frames).

    With the commands ``P_d1``, ``P_d2`` (either): each sample in which the TCU's first command of a shift
    reaches the plant, the on-coming element's fill command, which is one of

    * a slot's command rising from zero while that slot is not locked: slot 2 in an upshift, slot 1 in a
      downshift, on the pair already loaded;
    * the lock moving from one slot to the other (no sample between with neither locked) while the slot it
      leaves is commanded above zero: the shift loaded a new pair, the gear it starts in now held in the other
      slot and the on-coming filling in the slot it left (a downshift's slot 1, an upshift's slot 2), from the
      old element's command, not from zero.  A test-cell reset to first gear moves the lock to slot 1 with
      slot 2 exhausted, and is no shift.

    Without the commands: each release of the gear, a sample with neither slot locked after one
    with one locked, which is t_slip, a late estimate of t_cmd.
    """
    t = _array(truth, "t")
    names = truth.dtype.names if hasattr(truth, "dtype") and truth.dtype.names else tuple(truth)
    locks = np.stack([_array(truth, "lock_1") > 0.5, _array(truth, "lock_2") > 0.5])
    commands = [(slot, name) for slot, name in enumerate(("P_d1", "P_d2")) if name in names]
    if not commands:
        held = locks.any(axis=0)
        return [float(t[i]) for i in np.flatnonzero(held[:-1] & ~held[1:]) + 1]
    # row i + 1's commands (and the pair they command) were applied over the interval from row i: t_cmd = t[i]
    start = np.zeros(max(t.size - 1, 0), dtype=bool)
    for slot, name in commands:
        p = _array(truth, name) > 0.0
        other = 1 - slot
        left = locks[slot, :-1] & ~locks[other, :-1] & ~locks[slot, 1:] & locks[other, 1:]
        start |= (~p[:-1] & ~locks[slot, 1:] | left) & p[1:]
    return [float(t[i]) for i in np.flatnonzero(start)]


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
    (t_cmd to DONE) and the fault flags seen; an engagement from neutral (the gear 0 at its start) is no shift
    (:func:`find_shifts`).
    """
    t = np.asarray(tcu["t"], dtype=float)
    ph = np.asarray(tcu["ShiftPhase"], dtype=float)
    starts = list(_starts(ph))
    gear = tcu.get("Gear")
    out = []
    for n, i in enumerate(starts):
        if gear is not None and np.asarray(gear)[i] == 0:
            continue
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


def log_shifts(truth, R_1, R_2, tcu=None, resets=(), pair_ratios=None):
    """Metrics of every shift in a decoded log: ``truth`` rows and (optional) TCU status columns.

    ``R_1``, ``R_2``: the plant's speed ratios (see :func:`.analysis.plant_ratios`).

    ``tcu`` is a mapping with ``t`` and ``ShiftPhase`` (as decoded from
    ``TcuStatus``); without it the shift starts are taken from the truth channel
    (see :func:`find_shifts`).  ``resets``: times (s) of the test-cell resets of a
    series.  Each shift is measured up to the next shift start or reset, whichever
    comes first.  ``pair_ratios(t_cmd)``: (R_1, R_2) of the pair a shift ran on (a gearbox file's log), over
    ``R_1``, ``R_2``.  Returns a list of :func:`shift_metrics` dicts.
    """
    if truth is None or len(truth) == 0:
        return []
    if tcu is not None and "ShiftPhase" in tcu:
        starts = find_shifts(phase=tcu["ShiftPhase"], t_phase=tcu["t"], gear=tcu.get("Gear"))
    else:
        starts = find_shifts(truth)
    bounds = sorted(set(starts) | {float(r) for r in resets})
    return [shift_metrics(truth, t_cmd, *(pair_ratios(t_cmd) if pair_ratios else (R_1, R_2)),
                          next((b for b in bounds if b > t_cmd + 1e-9), None))
            for t_cmd in starts]
