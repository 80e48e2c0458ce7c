"""The thesis's figures, drawn from decoded CAN logs only (matplotlib, Agg backend).

A figure *kind* draws one or several decoded logs (``[(label, Decoded), ...]``)
onto a new matplotlib Figure, plotting the decoded arrays as they are (every
data line's ``gid`` is ``"label|Message.Signal"``, so tests can compare the plotted
data with the log; the instants marked are ``"request|t"`` and ``"trigger|label|..."``).
:data:`THESIS_FIGURES` maps each thesis figure to its kind, caption and the
simulated runs it needs; :func:`make_figures` runs them, writes each CAN log,
each PNG next to its logs and an ``index.md``.  Figures whose capability is not
in this tree are listed as missing with the reason, never drawn from something else.

What a figure does not leave to guessing:

* every legend says what a line is, in words and thesis symbols
  (:data:`SIGNAL_LABELS`, the one table of labels);
* samples at their signal's DBC range limit, saturated by the sender, are
  marked as clipped (:func:`at_range_limit`);
* a run whose TCU did not lock its shift by itself says so on its curve
  (:func:`shift_outcome`);
* the figures of one family (e.g. Figs. 6.1-6.8) share one y-range
  (:func:`draw_figures`);
* a figure has one legend, below its axes, where it cannot cover data
  (:func:`figure_legend`), and every axis its unit;
* every panel against time marks the shift request t_cmd (:func:`request_times`);
  the runs on one axes are told apart by their line style too, so that a run
  that coincides with another (the ideal and the torque-sensor run) stays visible.
"""
from __future__ import annotations

import dataclasses
import os
import re
import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the backend)
import numpy as np  # noqa: E402

from ...dbc import contract  # noqa: E402
from ...dbc.enums import FaultFlag, ShiftPhase  # noqa: E402
from ...errors import LogError, UsageError  # noqa: E402
from ..thesis.nn_shifts import NN_DURATION, NN_TEST_FILLS, nn_test_shift_name  # noqa: E402

__all__ = ["KINDS", "THESIS_FIGURES", "demo_figures", "FILL_CASES", "SIGNAL_LABELS", "FigureSpec", "draw", "draw_figures",
           "signal_figure", "signal_label", "at_range_limit", "shift_outcome", "fill_case_label", "make_figures",
           "run_slug", "run_setup", "noise_tag", "RUN_KEYS", "figure_spec", "figure_legend", "request_times", "REQUEST",
           "TRIGGER_STYLES", "RUN_STYLES", "SLOT_SIGNALS", "THESIS_SLOTS", "slot_roles", "slot_label"]

SHIFT_PHASES = tuple(p.name.lower() for p in ShiftPhase)   # the axis labels of the phase panel (Fig. 3.1)

#: The legend text of every signal of the contract: its meaning and thesis symbol (the one table of labels;
#: a test checks it names every DBC signal).  "{estimator}" is the log's estimator (see :func:`signal_label`).
SIGNAL_LABELS = {
    # E2E header and counters
    "CRC": "E2E CRC8", "AliveCounter": "E2E alive counter", "CycleEcho": "plant cycle k echoed by the TCU",
    "PlantCycle": "plant cycle k", "SampleIndex": "truth sample index n",
    "Segment": "provenance segment index", "Payload": "provenance segment bytes",
    # TCU commands and status
    "P_d1": "command P_d1 (off-going)", "P_d2": "command P_d2 (on-coming)",
    "Gear": "engaged gear", "TargetGear": "target gear", "ShiftPhase": "shift phase",
    "Trigger1": "trigger point #1", "Trigger2": "trigger point #2", "Trigger3": "trigger point #3 (slip)",
    "FaultFlags": "TCU fault flags", "RequestEcho": "last accepted shift request",
    "RequestCounter": "shift request counter", "AtCycle": "plant cycle the bench's request or reset holds from",
    "ResetCounter": "test-cell reset counter", "ShiftIndex": "shift of the series the reset prepares",
    "LearnedFillTime": "learned fill time (next shift)", "DetectedFillTime": "detected fill time (last shift)",
    "LearnedFriction": "learned on-coming friction factor", "ShiftsLearned": "shifts learned",
    "AdaptOutcome": "adaptation outcome of the last shift", "AdaptEnabled": "adaptation on",
    "w_2d": "desired output speed ω_2d",
    "QualityKind": "quality indicator in use (0 acceleration, 1 torque)",
    "QualityAccel": "quality indicator: output acceleration A_o",
    "DesiredAccel": "desired output acceleration A_od",
    "S_1Accel": "sliding surface S = A_o − A_od",
    "QualityTorque": "quality indicator: output-shaft torque T_s",
    "DesiredTorque": "desired output-shaft torque T_sd",
    "S_1Torque": "sliding surface S_1 = T_s − T_sd",
    "S_2": "sliding surface S_2 = ω_2 − ω_2d",
    # estimators
    "AccelBaseline": "base-line estimate Ã", "AccelEstimate": "{estimator} estimate Â",
    "EstimatorControl": "Scheme A compensation u", "EstimatorError": "augmented error e",
    "MembershipSmall": "membership of 'Small'", "MembershipMedium": "membership of 'Medium'",
    "MembershipBig": "membership of 'Big'", "FilterBandwidth": "Scheme B filter bandwidth c",
    "T_s_est": "NN estimate of T_s", "T_i_est": "NN estimate of T_i",
    "T_c1_est": "NN estimate of T_c1 (off-going)", "T_c2_est": "NN estimate of T_c2 (on-coming)",
    # plant sensors
    "PulsesInputShaft": "pulse count, input shaft (ω_1)", "PulsesOutputShaft": "pulse count, output shaft (ω_2)",
    "PulsesDrivenWheel": "pulse count, driven wheel (ω_wf)",
    "EdgeTimeInputShaft": "edge capture time, input shaft (ω_1)",
    "EdgeTimeOutputShaft": "edge capture time, output shaft (ω_2)",
    "EdgeTimeDrivenWheel": "edge capture time, driven wheel (ω_wf)",
    "SpeedInputShaft": "measured input speed ω_1 (noisy)", "SpeedOutputShaft": "measured output speed ω_2 (noisy)",
    "SpeedDrivenWheel": "measured wheel speed ω_wf (noisy)",
    "TorqueSensorValid": "torque sensor valid", "OutputShaftTorque": "torque sensor T_s",
    "EngineTorque": "reported engine torque T_e",
    "EngineSpeed": "reported engine speed w_e",
    "ActivePair": "active gear pair (lower gear)",
    "RequestType": "torque request type",
    "RequestedTorque": "requested engine torque",
    "InterventionState": "engine intervention state",
    "AckCounter": "torque request acknowledged",
    "PedalPosition": "accelerator pedal (engine controller)",
    "DriverDemandTorque": "driver-demanded engine torque",
    "MinTorque": "lowest reachable engine torque",
    "MaxTorque": "highest reachable engine torque",
    "Lever": "selector lever",
    "Pedal": "accelerator pedal",
    "Brake": "brake pedal",
    "TipUp": "tiptronic + presses",
    "TipDown": "tiptronic - presses",
    "m_fuel": "fuel burnt m_fuel",
    "Slot1Element": "slot-1 element (lower gear's)", "Slot2Element": "slot-2 element (upper gear's)",
    "BrakeTorque": "wheel brake torque", "Grade": "road grade",
    "PressureC1": "pressure sensor P_c1 (off-going)", "PressureC2": "pressure sensor P_c2 (on-coming)",
    # truth
    "w_e": "engine speed ω_e", "w_1": "input speed ω_1", "w_2": "output speed ω_2",
    "w_wf": "front wheel speed ω_wf", "w_wr": "rear wheel speed ω_wr", "V": "vehicle speed V",
    "T_i": "input-shaft torque T_i", "T_s": "output-shaft torque T_s", "a_v": "vehicle acceleration a_v",
    "T_c1": "clutch torque T_c1 (off-going)", "T_c2": "clutch torque T_c2 (on-coming)", "T_e": "engine torque T_e",
    "P_c1": "pressure P_c1 (off-going)", "P_c2": "pressure P_c2 (on-coming)",
    "dP_c2": "pressure rate dP_c2/dt (on-coming)",
    "lock_1": "C1 locked (off-going)", "lock_2": "C2 locked (on-coming)",
    "fill_phase": "fill phase of the on-coming actuator", "mode_switches": "clutch lock/unlock events",
    "A_o": "true output acceleration A_o",
    "W_engine": "engine work W_engine", "E_kinetic": "kinetic energy E_kinetic",
    "E_spring": "shaft spring energy E_spring", "E_damper": "shaft damper loss E_damper",
    "E_clutch_1": "clutch loss E_clutch_1 (off-going)", "E_clutch_2": "clutch loss E_clutch_2 (on-coming)",
    "E_tire": "tire slip loss E_tire", "E_aero": "road load loss E_aero",
    # faults, safe states and SecOC (issue 15)
    "SafeState": "TCU safe state", "State": "plant command state (fresh, held, ramp, fail-safe)",
    "StaleCycles": "plant cycles without a valid command", "Rejected": "commands rejected by the plant",
    "Code": "TCU fault code", "Count": "occurrences / frames", "FirstCycle": "first cycle of the fault",
    "LastCycle": "last cycle of the fault", "Active": "fault active",
    "Kind": "fault kind injected", "Host": "fault injected by", "FrameId": "frame ID affected",
    "Cycle": "plant cycle of the injection", "Detail": "fault detail (cycles, bits, age)",
    "FreshnessValue": "SecOC truncated freshness value", "MAC": "SecOC truncated MAC",
    "GapMs": "recorder off the bus",
    "Session": "SecOC session value", "PlantSession": "SecOC session value heard from the plant",
    "TcuSession": "SecOC session value heard from the TCU", "BenchSession": "SecOC session value heard from the bench",
}
#: The TCU's quality-indicator sources by their name in the log's provenance, as a legend says them.
ESTIMATOR_LABELS = {"scheme-a": "Scheme A", "scheme-b": "Scheme B", "baseline-a": "base-line A",
                    "baseline-b": "base-line B", "direct": "finite-difference"}
CLIPPED = "at the DBC range limit (clipped)"
REQUEST = "shift request t_cmd"
#: Triggers #1-#3 of the hybrid (Fig. 3.1): each its own colour, line style and marker (#1 and #2 fire a
#: cycle or two apart): #1 marked at the top of the panel, #2 at the bottom, #3 at both ends.
TRIGGER_STYLES = {1: {"color": "C2", "linestyle": "--", "marker": "v", "markevery": [1]},
                  2: {"color": "C3", "linestyle": "-.", "marker": "^", "markevery": [0]},
                  3: {"color": "C4", "linestyle": ":", "marker": "s"}}
#: The runs on one axes, in turn: a later (narrower, dashed) line never hides an earlier one it coincides with.
RUN_STYLES = ({"linestyle": "-", "linewidth": 2.6}, {"linestyle": "--", "linewidth": 1.8},
              {"linestyle": "-.", "linewidth": 1.4}, {"linestyle": ":", "linewidth": 1.4})


#: The signals of one slot of the gear pair (0: slot 1, the lower gear's element; 1: slot 2, the upper's), whose
#: labels in SIGNAL_LABELS name the thesis's 1-2 upshift's elements and roles (THESIS_SLOTS).
SLOT_SIGNALS = {"P_d1": 0, "P_d2": 1, "PressureC1": 0, "PressureC2": 1, "P_c1": 0, "P_c2": 1, "dP_c2": 1,
                "T_c1": 0, "T_c2": 1, "T_c1_est": 0, "T_c2_est": 1, "lock_1": 0, "lock_2": 1,
                "E_clutch_1": 0, "E_clutch_2": 1}
THESIS_SLOTS = (("C1", "off-going"), ("C2", "on-coming"))


def slot_roles(decoded):
    """What slots 1 and 2 are in the log's shifts: ((element, role), (element, role)), the role 'off-going' or
    'on-coming' by the shift's direction (from the truth, docs/metrics.md), the element from ``TruthGearbox``
    (None without it); 'mixed' when the shifts of the log differ in them; None without a complete shift."""
    from .analysis import shift_rows
    if decoded.truth is None:
        return None
    seen = set()
    for row in shift_rows(decoded, None):
        if row["complete"]:
            down = row["shift_type"].endswith("down")
            off, on = (row.get("off_element"), "off-going"), (row.get("on_element"), "on-coming")
            seen.add((on, off) if down else (off, on))
    return None if not seen else seen.pop() if len(seen) == 1 else "mixed"


def slot_label(signal, roles):
    """Legend text of slot signal ``signal`` (:data:`SLOT_SIGNALS`) for the log's :func:`slot_roles` ``roles``:
    its element's name and its role in the log's shift (the thesis's label where they are the thesis's)."""
    label, slot = SIGNAL_LABELS[signal], SLOT_SIGNALS[signal]
    if roles is None or roles != "mixed" and roles[slot] == THESIS_SLOTS[slot]:
        return label
    base = label.rsplit(" (", 1)[0]   # without the thesis's role
    if roles == "mixed":
        element, role = f"slot {slot + 1}", f"the {('lower', 'upper')[slot]} gear's element"
    else:
        element, role = roles[slot]
    thesis = re.compile(rf"\b{THESIS_SLOTS[slot][0]}\b")
    if thesis.search(base):   # the label names the thesis's element (C1 locked): the log's instead
        return f"{thesis.sub(element or f'slot-{slot + 1} element', base)} ({role})"
    return f"{base} ({element}, {role})" if element else f"{base} ({role})"


def signal_label(signal, decoded=None):
    """Legend text of ``signal`` (:data:`SIGNAL_LABELS`); a signal of another DBC keeps its name.

    The estimator of an estimate is the one the log's TCU provenance names (a log says what produced it).
    """
    tcu = decoded.provenance.get("tcu") if decoded is not None else None
    estimator = ESTIMATOR_LABELS.get(tcu[-1].get("source") if tcu else None, "TCU")
    return SIGNAL_LABELS.get(signal, signal).format(estimator=estimator)


def at_range_limit(message, signal, y):
    """Mask of the samples of ``message.signal`` at a limit of its DBC range: saturated by the sender.

    A limit counts where the quantity could lie beyond it: not for unitless signals (enumerations, flags,
    memberships), wrap-around counters, or the 0 of an unsigned signal (pressures, speeds that cannot
    go below it: there 0 is the value itself, not a clip).
    """
    y = np.asarray(y, dtype=float)
    spec = contract().by_name.get(message)
    sig = spec.message.get_signal_by_name(signal) if spec is not None and signal in spec.ranges else None
    if sig is None or not sig.unit or signal in spec.wrap_bits:
        return np.zeros(y.shape, dtype=bool)
    lo, hi = spec.ranges[signal]
    slack = sig.scale / 2   # a decoded value is the nearest raw step, not the limit's exact float
    clipped = y >= hi - slack
    if sig.is_signed or lo != 0:
        clipped |= y <= lo + slack
    return clipped


def _line(ax, label, decoded, message, signal, t, y, legend=None, **kw):
    """Plot ``message.signal`` as decoded (gid ``label|Message.Signal``) and mark its samples at the range limit."""
    (line,) = ax.plot(t, y, label=legend or signal_label(signal, decoded), **kw)
    line.set_gid(f"{label}|{message}.{signal}")
    clipped = at_range_limit(message, signal, y)
    if clipped.any():
        first = not any(c.get_label() == CLIPPED for c in ax.collections)
        ax.scatter(np.asarray(t)[clipped], np.asarray(y)[clipped], marker="x", color="k", s=30, zorder=3,
                   label=CLIPPED if first else "_" + CLIPPED, gid=f"clipped|{label}|{message}.{signal}")
    return line


def _prefixed(label, runs, text):
    """``text``, after the run's label when several runs share the axes."""
    return f"{label}: {text}" if label and len(runs) > 1 else text


def figure_legend(fig, width_chars=100, **kw):
    """The one legend of ``fig``, below its axes (constrained layout), where it covers no data.

    Each label of all its axes once (a panel repeats the signals of the others), the request and the
    clipped-samples entries last (they concern all); as many columns as ``width_chars`` characters of labels hold.
    """
    entries = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            entries.setdefault(label, handle)
    labels = sorted(entries, key=lambda text: (text == REQUEST) + 2 * (text == CLIPPED))
    if not labels:
        return None
    ncols = max(1, min(len(labels), width_chars // (max(map(len, labels)) + 8)))
    return fig.legend([entries[text] for text in labels], labels, loc="outside lower center", ncols=ncols,
                      fontsize="small", **kw)


def request_times(decoded):
    """t_cmd (s) of every shift of a log: where the TCU's phase leaves rest, or without a TCU (an open-loop
    run) where the truth's on-coming command rises (:func:`.metrics.find_shifts`, as the metrics take it)."""
    from .metrics import find_shifts
    tcu = decoded.tcu
    if tcu is not None:
        return find_shifts(phase=tcu["ShiftPhase"], t_phase=tcu["t"], gear=tcu.get("Gear"))
    return find_shifts(decoded.truth)


def _mark_requests(ax, decoded_logs):
    """A vertical line at every shift request of ``decoded_logs`` (once per instant, however many runs share it)."""
    for t in sorted({t for d in decoded_logs for t in request_times(d)}):
        ax.axvline(t, color="0.3", linewidth=0.9, zorder=1, label=REQUEST, gid=f"request|{t:g}")


def _need(decoded, message, what):
    cols = decoded.messages.get(message)
    if cols is None:
        raise LogError(f"the log has no {message} frames, needed for {what}")
    return cols


def _truth(decoded, what):
    if decoded.truth is None:
        raise LogError(f"the log has no truth frames, needed for {what}")
    return decoded.truth


def _truth_line(ax, label, decoded, field, message, **kw):
    truth = _truth(decoded, field)
    return _line(ax, label, decoded, message, field, truth["t"], truth[field], **kw)


# --- kinds: one drawing per kind of thesis figure ------------------------------------------


def shift_outcome(decoded):
    """(t, text) when the log's TCU did not lock its shift by itself, else None (also without TcuStatus).

    Read from the TCU's own account (:func:`.metrics.tcu_shifts`): the shift supervisor's abort
    (``ShiftPhase`` FAULT or ``FaultFlags`` ShiftTimeout), a shift without DONE, or no shift at all.
    ``t`` is when it happened (s, simulated), for an annotation on the run's curve.
    """
    from .metrics import tcu_shifts
    tcu = decoded.tcu
    if tcu is None:
        return None
    t, phase = np.asarray(tcu["t"], dtype=float), np.asarray(tcu["ShiftPhase"])
    shifts = tcu_shifts(tcu)
    if not shifts:
        return float(t[-1]), "no shift started by the TCU"
    flags = np.asarray(tcu.get("FaultFlags", np.zeros(len(t)))).astype(np.int64)
    gears = np.asarray(tcu["Gear"])
    for shift in shifts:
        start = int(np.searchsorted(t, shift["t_cmd"]))
        aborted = start + np.flatnonzero((phase[start:] == ShiftPhase.FAULT)
                                         | ((flags[start:] & FaultFlag.ShiftTimeout) != 0))
        if aborted.size:
            i = aborted[0]
            before, gear = int(gears[max(start - 1, 0)]), int(gears[i])
            # the supervisor forces the on-coming clutch once the speed phase began, else returns to the old gear
            what = "forced it" if gear != before else f"aborted it (back in gear {gear})"
            return float(t[i]), f"no lock by the controller: shift supervisor {what} at {t[i]:.1f} s"
        if shift["t_done"] is None:
            return float(t[-1]), (f"no lock by the controller: still in the {SHIFT_PHASES[int(phase[-1])]} phase "
                                  f"when the log ends at {t[-1]:.1f} s")
    return None


def run_legend(label, outcome):
    """A run's legend entry: its label, and what :func:`shift_outcome` found when the TCU did not lock."""
    return f"{label} — {outcome[1]}" if outcome else label


def _truth_runs(fig, runs, field, message, ylabel):
    """One truth signal of every run on one axes; a run whose TCU did not lock its shift says so on its curve."""
    ax = fig.add_subplot()
    for k, (label, d) in enumerate(runs):
        outcome = shift_outcome(d)
        line = _truth_line(ax, label, d, field, message, legend=run_legend(label or signal_label(field, d), outcome),
                           **RUN_STYLES[k % len(RUN_STYLES)])
        if outcome:
            x, y = line.get_xydata().T
            ok = np.isfinite(y)
            t_at = outcome[0]
            ax.annotate(textwrap.fill(outcome[1], 40), (t_at, np.interp(t_at, x[ok], y[ok])), xytext=(-20, 30),
                        textcoords="offset points", ha="right", fontsize="small", color=line.get_color(),
                        arrowprops={"arrowstyle": "->", "color": line.get_color()})
    _mark_requests(ax, [d for _, d in runs])
    ax.set(xlabel="time (s)", ylabel=ylabel)
    figure_legend(fig)


def kind_accel(fig, runs):
    """Vehicle acceleration a_v (truth) of each run (Figs. 6.1-6.8)."""
    _truth_runs(fig, runs, "a_v", "TruthShaftTorques", "vehicle acceleration $a_v$ (m/s$^2$)")


def kind_torque(fig, runs):
    """Transmission output torque T_s (truth) of each run (Fig. 4.9)."""
    _truth_runs(fig, runs, "T_s", "TruthShaftTorques", "output shaft torque $T_s$ (N m)")


def kind_pressures(fig, runs):
    """Commands P_d1, P_d2 and actual pressures P_c1, P_c2 (truth), one panel per run (Figs. 6.9, 6.10)."""
    axes = fig.subplots(len(runs), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (label, d) in zip(axes, runs):
        for field, message, style in (("P_d1", "TruthCommandsModes", "--"), ("P_d2", "TruthCommandsModes", "--"),
                                      ("P_c1", "TruthPressures", "-"), ("P_c2", "TruthPressures", "-")):
            _truth_line(ax, label, d, field, message, linestyle=style)
        _mark_requests(ax, [d])
        ax.set(ylabel="pressure (kPa)", title=label or None)
    axes[-1].set(xlabel="time (s)")
    figure_legend(fig)


def kind_phases(fig, runs):
    """Rule-based shift of one run (Fig. 3.1): TCU commands, shift phase, trigger instants (:data:`TRIGGER_STYLES`)."""
    label, d = runs[0]
    cmd = _need(d, "TcuPressureCmd", "the phase figure")
    st = _need(d, "TcuStatus", "the phase figure")
    top, bottom = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": (3, 1)})
    for sig in ("P_d1", "P_d2"):
        _line(top, label, d, "TcuPressureCmd", sig, cmd["_t"], cmd[sig])
    for k, style in TRIGGER_STYLES.items():
        sig = f"Trigger{k}"
        rising = np.flatnonzero(np.diff(st[sig], prepend=0) > 0)
        for i in rising[:1]:
            # clip_on False: the end markers sit on the panel's edges whole
            top.axvline(st["_t"][i], label=signal_label(sig), gid=f"trigger|{label}|TcuStatus.{sig}", clip_on=False,
                        markersize=8, **style)
    top.set_ylabel("pressure command (kPa)")
    if label:
        top.set_title(label, pad=12)   # above trigger #1's marker on the panel's top edge
    _line(bottom, label, d, "TcuStatus", "ShiftPhase", st["_t"], st["ShiftPhase"], drawstyle="steps-post", color="C5")
    bottom.set_yticks(range(len(SHIFT_PHASES)), SHIFT_PHASES, fontsize="small")
    bottom.set(xlabel="time (s)", ylabel="phase")
    for ax in (top, bottom):
        _mark_requests(ax, [d])
    figure_legend(fig)


def kind_trajectory(fig, runs):
    """Quality indicator and its desired trajectory from TcuControl (Figs. 3.2 torque, 3.3 acceleration)."""
    ax = fig.add_subplot()
    for label, d in runs:
        c = _need(d, "TcuControl", "the trajectory figure")
        torque = np.nanmax(c["QualityKind"]) == 1 if len(c["QualityKind"]) else False
        q, des, unit = (("QualityTorque", "DesiredTorque", "N m") if torque else
                        ("QualityAccel", "DesiredAccel", "rad/s$^2$"))
        _line(ax, label, d, "TcuControl", q, c["_t"], c[q], legend=_prefixed(label, runs, signal_label(q, d)))
        _line(ax, label, d, "TcuControl", des, c["_t"], c[des], linestyle="--",
              legend=_prefixed(label, runs, signal_label(des, d)))
        ax.set(ylabel=f"{'output torque' if torque else 'output acceleration'} ({unit})")
    _mark_requests(ax, [d for _, d in runs])
    ax.set(xlabel="time (s)")
    figure_legend(fig)


def kind_estimation(fig, runs):
    """Acceleration estimate, base-line estimate (TcuEstimator) and true A_o (truth) (Figs. 5.4, 5.5)."""
    ax = fig.add_subplot()
    for label, d in runs:
        e = _need(d, "TcuEstimator", "the estimation figure")
        # the reference thin and on top: an estimate drawn over it cannot hide it
        _truth_line(ax, label, d, "A_o", "TruthAcceleration", color="k", linewidth=1, zorder=3,
                    legend=_prefixed(label, runs, signal_label("A_o", d)))
        for signal, style in (("AccelBaseline", ":"), ("AccelEstimate", "-")):
            _line(ax, label, d, "TcuEstimator", signal, e["_t"], e[signal], linestyle=style,
                  legend=_prefixed(label, runs, signal_label(signal, d)))
    _mark_requests(ax, [d for _, d in runs])
    ax.set(xlabel="time (s)", ylabel="output acceleration (rad/s$^2$)")
    figure_legend(fig)


def example_estimates(decoded, example, scheme):
    """(ExampleData, {role: estimate}, scores) of an Example 5.1-5.3 log: the TCU-side estimators rerun on its
    measured speeds, scored as ``shiftbench estimate`` scores them (:func:`~.estimation.evaluate_log`)."""
    from ..thesis.estimation import evaluate_log
    return evaluate_log(decoded, example, scheme)


def scores_text(result, roles=("scheme", "baseline", "direct")):
    """Monospace lines of an example's scores: noise, low-pass error and lag of each role (docs/estimation.md)."""
    names = {"scheme": f"Scheme {result['scheme_name']}", "baseline": "base-line Ã", "direct": "finite difference"}
    lines = [f"{'':17s} {'noise':>6s} {'low-pass':>8s} {'lag':>6s}"]
    for role in roles:
        r = result[role]
        lines.append(f"{names[role]:17s} {r['noise']:6.1f} {r['lowpass_rms']:8.1f} {r['lag_ms']:4.0f} ms")
    lines.append(f"rad/s², split at {result['split_hz']:g} Hz")
    return "\n".join(lines)


def kind_example(fig, runs, example="5.2", scheme="A", versus="baseline", torque=False):
    """Figs. 5.4/5.5 and 5.8-5.24: Scheme A/B against the base-line or the direct difference, from an example's log.

    The estimates are the TCU's estimators rerun on the log's output-shaft speed
    sensor (Example 5.1 noisy speed, 5.2/5.3 pulse counts), drawn after their
    start-up transient, over the samples that are scored; the reference is the
    true output acceleration of the log's truth frames averaged over each cycle;
    the legend's box, below the axes, gives the noise, low-pass error and lag of the
    plotted estimates (docs/estimation.md); ``torque`` adds the output-shaft torque
    (the test cell's torque meter, from the truth frames) on a second axis.
    """
    label, d = runs[0]
    data, est, result = example_estimates(d, example, scheme)
    k = data.scored   # after the estimators' start-up transient, as the errors are scored
    ax = fig.add_subplot()
    # the reruns are not DBC signals: their legends say which estimate of the table each one is
    versus_label = (SIGNAL_LABELS["AccelBaseline"] if versus == "baseline" else
                    SIGNAL_LABELS["AccelEstimate"].format(estimator=ESTIMATOR_LABELS[versus]))
    ax.plot(data.t[k], data.A_true[k], color="k", linewidth=1, zorder=3,
            label=f"{signal_label('A_o')} (cycle mean)", gid=f"{label}|true")
    ax.plot(data.t[k], est[versus][k], linestyle=":", label=versus_label, gid=f"{label}|{versus}")
    ax.plot(data.t[k], est["scheme"][k], label=SIGNAL_LABELS["AccelEstimate"].format(estimator=f"Scheme {scheme}"),
            gid=f"{label}|scheme")
    _mark_requests(ax, [d])
    ax.set(xlabel="time (s)", ylabel="output acceleration (rad/s$^2$)", title=label or None)
    if torque:
        twin = ax.twinx()
        _truth_line(twin, label, d, "T_s", "TruthShaftTorques", color="C3", linewidth=0.8)
        twin.set(ylabel="output shaft torque (N m)")
    legend = figure_legend(fig, title=scores_text(result, ("scheme", versus)), alignment="left",
                           title_fontproperties={"family": "monospace", "size": "x-small"})
    legend.get_title().set_gid(f"{label}|scores")


def nn_training(decoded, seed=0):
    """Train fresh networks on a test-shift log as ``nn-train`` does; (result, torque estimates, cycles)."""
    from ...tcu.calibration import Calibration
    from ...tcu.nn import NNTorqueEstimator, train
    from ..thesis.estimation import fresh_networks, record_cycles, shift_record_from_log
    cal = Calibration.for_kind(decoded.sensor_kind)
    rec = shift_record_from_log(decoded, cal.teeth)
    nets = fresh_networks(cal, seed)
    result = train(rec, nets)
    nn = NNTorqueEstimator(nets, rec.dt)
    estimates = [dict(nn.update(rec.w_e[i], rec.w_1[i], rec.w_2[i], rec.w_wf[i], rec.P_c1[i], rec.P_c2[i], rec.T_e[i]))
                 for i in range(len(rec.w_1))]
    return result, {k: np.array([e[k] for e in estimates]) for k in estimates[0]}, record_cycles(decoded, cal.teeth)


def kind_nn_training(fig, runs, stage=1, torques=("T_s", "T_i")):
    """Figs. 4.6-4.8: training error E of one stage, and the trained estimates' errors against the log's truth."""
    label, d = runs[0]
    result, est, cycles = nn_training(d)
    truth = _truth(d, "the NN estimation errors")
    t = cycles * d.loop_time
    rows = np.searchsorted(truth["t"], t - 1e-9)
    top, bottom = fig.subplots(2, 1)
    history = result.history[stage]
    top.plot(np.arange(len(history)), history, marker=".", gid=f"{label}|E{stage}")
    # E sums squared one-step errors of the predicted speeds (tcu/nn.py)
    top.set(xlabel="training cycle (epochs)", ylabel=f"stage {stage} error E ((rad/s)$^2$)", yscale="log",
            title=label or None)
    for name in torques:
        bottom.plot(t, est[name] - truth[name][rows], label=f"estimation error of {signal_label(name)}",
                    gid=f"{label}|{name}")
    a, b = result.windows[stage]
    bottom.axvspan(t[min(a, len(t) - 1)], t[min(max(b - 1, 0), len(t) - 1)], alpha=0.1,
                   label=f"stage {stage} training window")
    _mark_requests(bottom, [d])
    bottom.set(xlabel="time (s)", ylabel="estimation error (N m)")
    figure_legend(fig)


KINDS = {"accel": kind_accel, "torque": kind_torque, "pressures": kind_pressures, "phases": kind_phases,
         "trajectory": kind_trajectory, "estimation": kind_estimation, "example": kind_example,
         "nn-training": kind_nn_training}


def draw(kind, runs, title=None, **options):
    """A new Figure of ``kind`` for ``runs`` = [(label, Decoded), ...]; ``options`` go to the kind."""
    # taller than the axes alone: the legend goes below them
    fig = plt.figure(figsize=(8, 5.5 if kind != "pressures" else 2.6 * len(runs) + 1.5), layout="constrained")
    KINDS[kind](fig, runs, **options)
    if title:
        fig.suptitle(textwrap.fill(title, 100), fontsize="medium")
    return fig


def signal_figure(decoded, signals, title=None):
    """A Figure of chosen signals (``Signal`` or ``Message.Signal``), one panel per unit, against simulated time.

    A signal of one slot of the gear pair (P_c1, T_c2, ...) is labelled with the element in that slot and its role
    (off-going, on-coming) in the log's shift (:func:`slot_label`): a downshift's slot 1 is its on-coming."""
    chosen = []
    for name in signals:
        message, _, signal = name.rpartition(".")
        found = [(m, signal) for m, cols in decoded.messages.items()
                 if signal in cols and not signal.startswith("_") and (not message or m == message)]
        if not found:
            raise UsageError(f"signal {name!r} is not in the log")
        chosen.extend(found)
    c = contract()
    units = {(m.name, s.name): s.unit or "" for m in c.db.messages for s in m.signals}
    panels = sorted({units.get(k, "") for k in chosen})
    roles = slot_roles(decoded) if any(signal in SLOT_SIGNALS for _, signal in chosen) else None
    labels = [slot_label(signal, roles) if signal in SLOT_SIGNALS else signal_label(signal, decoded)
              for _, signal in chosen]
    fig = plt.figure(figsize=(8, 2.4 * len(panels) + 1), layout="constrained")
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for n, ((message, signal), legend) in enumerate(zip(chosen, labels)):
        if labels.count(legend) > 1:   # one signal in several messages (P_d1 sent by the TCU and applied in truth)
            spec = c.by_name.get(message)   # None for a message of another DBC (plot --dbc)
            where = message if spec is None else "truth" if spec.group == "Truth" else f"from {spec.sender}"
            legend += f", {where}"
        cols = decoded.messages[message]
        t = cols.get("_t", cols["_timestamp"])
        ax = axes[panels.index(units.get((message, signal), ""))]
        # a colour per signal over all panels: the one legend below them tells every line apart
        _line(ax, "", decoded, message, signal, t, cols[signal], legend=legend, color=f"C{n % 10}")
    simulated = all("_t" in decoded.messages[m] for m, _ in chosen)
    for ax, unit in zip(axes, panels):
        if simulated:   # the request instants are simulated time, not the log's
            _mark_requests(ax, [decoded])
        ax.set(ylabel=f"value ({unit or '-'})")
    axes[-1].set(xlabel="time (s)" if simulated else "log time (s)")
    figure_legend(fig)
    if title:
        fig.suptitle(title, fontsize="medium")
    return fig


# --- the thesis's figures ----------------------------------------------------------------------

def fill_case_label(e):
    """Legend text of a fill-time error ``e`` (s): the plant's true fill time minus the TCU's calibrated one.

    e < 0: the clutch is full before the TCU expects it, which keeps fill pressure on a full clutch
    (over-filled: tie-up); e > 0: it is still filling when the TCU ramps it (under-filled: flare).
    """
    if e == 0:
        return "no fill-time error"
    state = f"over-filled: fills {-e:g} s early" if e < 0 else f"under-filled: fills {e:g} s late"
    return f"fill-time error {'−' if e < 0 else '+'}{abs(e):g} s ({state})"


FILL_CASES = tuple((e, fill_case_label(e)) for e in (-0.1, 0.0, 0.1))


ACCEL_FAMILY, PRESSURE_FAMILY = "vehicle acceleration (Figs. 6.1-6.8)", "clutch pressures (Figs. 6.9, 6.10)"


def _fills(**kw):
    return tuple((label, dict(kw, fill_time_error=e)) for e, label in FILL_CASES)


@dataclasses.dataclass(frozen=True)
class FigureSpec:
    number: str                  # thesis figure number
    caption: str                 # thesis caption
    kind: str | None             # key of KINDS, None when missing
    runs: tuple = ()             # ((legend label, Scenario keyword arguments), ...)
    note: str = ""               # how this figure differs from the thesis's
    missing: str = ""            # why it cannot be produced (empty: produced)
    options: tuple = ()          # ((name, value), ...) passed to the kind
    family: str = ""             # figures compared side by side: drawn with one shared y-range


_NN_TRAINING = ("networks trained as shiftbench nn-train does, on the TCU-side signals of the logged test shift "
                "(the speed sensors' cycle means, the engine controller's engine speed and torque, pressures); "
                "errors against the log's truth")
_TESTCELL_NOTE = ("emulated test cell (plant/testcell.toml) over CAN: pulse counts of the output wheel, "
                  "estimators rerun on them, truth from the log")
_TESTCELL_REPEAT = ("the thesis shows a further test-cell run here; the emulation has one run per example "
                    "(see the figure of the same comparison)")
# figure -> (example, scheme, compared with, torque trace) for the ones drawn; the rest repeat a comparison
_EXAMPLE_FIGURES = {
    "5.4": ("5.1", "A", "baseline", False), "5.5": ("5.1", "B", "baseline", False),
    "5.8": ("5.2", "A", "baseline", False), "5.9": ("5.2", "A", "direct", False),
    "5.14": ("5.2", "B", "baseline", False),
    "5.17": ("5.3", "A", "baseline", True), "5.18": ("5.3", "A", "direct", False),
    "5.21": ("5.3", "B", "baseline", True), "5.22": ("5.3", "B", "direct", False),
}
_EXAMPLE_5_1_CAPTIONS = {
    "5.4": "Estimation using Scheme A, base-line estimation, and true acceleration",
    "5.5": "Estimation using Scheme B, base-line estimation, and true acceleration",
}
_TESTCELL_CAPTIONS = {
    "5.8": "Estimation using Scheme A and base-line estimation",
    "5.9": "Estimation using Scheme A and estimation using finite difference",
    "5.10": "Estimation using Scheme A and base-line estimation",
    "5.11": "Estimation using Scheme A and estimation using finite difference",
    "5.12": "Estimation using Scheme A and base-line estimation",
    "5.13": "Estimation using Scheme A and estimation using finite difference",
    "5.14": "Estimation using Scheme B and base-line estimation",
    "5.15": "Estimation using Scheme B and base-line estimation",
    "5.16": "Estimation using Scheme B and base-line estimation",
    "5.17": "Estimation using Scheme A, base-line estimation, and transmission output torque",
    "5.18": "Estimation using Scheme A and estimation using finite difference",
    "5.19": "Estimation using Scheme A, base-line estimation, and transmission output torque",
    "5.20": "Estimation using Scheme A and estimation using finite difference",
    "5.21": "Estimation using Scheme B, base-line estimation, and transmission output torque",
    "5.22": "Estimation using Scheme B and estimation using finite difference",
    "5.23": "Estimation using Scheme B, base-line estimation, and transmission output torque",
    "5.24": "Estimation using Scheme B and estimation using finite difference",
}


def _example_specs(captions, note=""):
    for number, caption in captions.items():
        if number not in _EXAMPLE_FIGURES:
            yield FigureSpec(number, caption, None, missing=_TESTCELL_REPEAT)
            continue
        example, scheme, versus, torque = _EXAMPLE_FIGURES[number]
        yield FigureSpec(number, caption, "example", ((f"Example {example}", {"example": example}),),
                         note=note, options=(("example", example), ("scheme", scheme),
                                             ("versus", versus), ("torque", torque)))


# Figs. 6.1-6.3 as the thesis ran them: the model's speeds with Example 5.1's white noise, its estimators
_NOISY_NOTE = "noisy-speed sensors (Example 5.1's 0.22 (rad/s)^2 on the speeds) and Example 5.1's estimator presets"


def _noisy(*runs):
    return tuple((label, dict(kw, sensors="noisy-speed")) for label, kw in runs)


def _thesis_figures():
    hybrid_true = ("true acceleration A_o (ideal case)", {})
    figs = [
        FigureSpec("3.1", "Rule-Based control of 1-2 upshift", "phases", (("hybrid, true acceleration", {}),),
                   note="phases, pressure commands and trigger instants of a real run"),
        FigureSpec("3.2", "Desired output torque trajectory", "trajectory",
                   (("hybrid, output-torque based", {"quality": "torque"}),)),
        FigureSpec("3.3", "Desired output acceleration trajectory", "trajectory", (("hybrid, acceleration based", {}),)),
    ]
    # the first of the test shifts Fig. 4.9's networks are trained on, in figures and reproduce alike
    test_shift = (("NN test shift: torque sensor, first-gear tip-in", {"nn_test_shift": NN_TEST_FILLS[0]}),)
    for n, cap, stage, torques in (
            ("4.6", "Stage 1 Training Error E, T_s Estimation Error, and T_i Estimation Error", 1, ("T_s", "T_i")),
            ("4.7", "Stage 2 Training Error E and Tc2 Estimation Error", 2, ("T_c2",)),
            ("4.8", "Stage 3 Training Error E and Tc1 Estimation Error", 3, ("T_c1",))):
        figs.append(FigureSpec(n, cap, "nn-training", test_shift, note=_NN_TRAINING,
                               options=(("stage", stage), ("torques", torques))))
    cap49 = "Transmission Output Torque for Ideal Case and the Hybrid Approach Combined with Artificial Neural Network Estimator"
    # as long as reproduce's NN run (the same run): the supervisor's abort shows, both traces end together
    figs.append(FigureSpec("4.9", cap49, "torque", (
        ("ideal (true torque)", {"quality": "torque", "duration": NN_DURATION}),
        ("neural-network estimator", {"quality": "torque", "estimator": "nn", "duration": NN_DURATION}))))
    # Example 5.1 is the thesis's own data (the model's output speed + white noise): no analogue
    figs += list(_example_specs(_EXAMPLE_5_1_CAPTIONS))
    figs += list(_example_specs(_TESTCELL_CAPTIONS, _TESTCELL_NOTE))
    # one family is compared side by side: one y-range, so that a taller axis cannot pass for a smaller dip
    accel, pressures = ACCEL_FAMILY, PRESSURE_FAMILY
    figs += [
        FigureSpec("6.1", "Vehicle acceleration during a 1-2 upshift using Hybrid approach with true acceleration "
                   "and with acceleration estimated using the proposed schemes", "accel",
                   _noisy(hybrid_true, ("Estimation Scheme A", {"estimator": "scheme-a"}),
                          ("Estimation Scheme B", {"estimator": "scheme-b"})), note=_NOISY_NOTE, family=accel),
        FigureSpec("6.2", "Vehicle acceleration during a 1-2 upshift using Hybrid approach with true acceleration "
                   "and with the base-line estimation of Estimation Scheme A in Example 5.1", "accel",
                   _noisy(hybrid_true, ("base-line estimate Ã of Scheme A", {"estimator": "baseline-a"})),
                   note=_NOISY_NOTE, family=accel),
        FigureSpec("6.3", "Vehicle acceleration during a 1-2 upshift using Hybrid approach with true acceleration "
                   "and with the base-line estimation of Estimation Scheme B in Example 5.1", "accel",
                   _noisy(hybrid_true, ("base-line estimate Ã of Scheme B", {"estimator": "baseline-b"})),
                   note=_NOISY_NOTE, family=accel),
        FigureSpec("6.4", "Vehicle acceleration during a 1-2 upshift using Control Scheme I, Control Scheme II, "
                   "and Hybrid approach with true acceleration (No fill-time uncertainty)", "accel",
                   (("Control Scheme I", {"strategy": "scheme1"}), ("Control Scheme II", {"strategy": "scheme2"}),
                    ("Hybrid approach", {})), family=accel),
        FigureSpec("6.5", "Vehicle acceleration during a 1-2 upshift using Control Scheme I", "accel",
                   _fills(strategy="scheme1"), family=accel),
        FigureSpec("6.6", "Vehicle acceleration during a 1-2 upshift using Control Scheme II", "accel",
                   _fills(strategy="scheme2"), family=accel),
        FigureSpec("6.7", "Vehicle acceleration during a 1-2 upshift using Hybrid approach with acceleration "
                   "estimated using Estimation Scheme A", "accel", _fills(estimator="scheme-a"), family=accel),
        FigureSpec("6.8", "Vehicle acceleration during a 1-2 upshift using Hybrid approach with acceleration "
                   "estimated using Estimation Scheme B", "accel", _fills(estimator="scheme-b"), family=accel),
        FigureSpec("6.9", "Clutch pressure commands (P_d1, P_d2) and actual pressures (P_c1, P_c2) during a 1-2 "
                   "upshift using the Hybrid approach with acceleration estimated using Estimation Scheme A",
                   "pressures", _fills(estimator="scheme-a"), family=pressures),
        FigureSpec("6.10", "Clutch pressure commands (P_d1, P_d2) and actual pressures (P_c1, P_c2) during a 1-2 "
                   "upshift using the Hybrid approach with acceleration estimated using Estimation Scheme B",
                   "pressures", _fills(estimator="scheme-b"), family=pressures),
    ]
    return tuple(figs)


THESIS_FIGURES = _thesis_figures()


def demo_figures():
    """The demo's figures of the 3 strategies x 3 fill cases: 3.1, 6.4-6.6 and the hybrid's accelerations
    and pressures with the true acceleration (Figs. 6.7, 6.9 with the ideal indicator)."""
    return [figure_spec("3.1"), figure_spec("6.4"), figure_spec("6.5"), figure_spec("6.6"),
            FigureSpec("6.7-true", "Vehicle acceleration during a 1-2 upshift using Hybrid approach with true "
                       "acceleration under fill-time errors", "accel", _fills(),
                       note="Fig. 6.7 with the true acceleration instead of Estimation Scheme A", family=ACCEL_FAMILY),
            FigureSpec("6.9-true", "Clutch pressure commands and actual pressures, Hybrid approach with true "
                       "acceleration", "pressures", _fills(),
                       note="Fig. 6.9 with the true acceleration instead of Estimation Scheme A",
                       family=PRESSURE_FAMILY)]


#: the kinds of the thesis's shift figures: each redraws on any single-step power-on upshift of a gearbox file
PAIR_KINDS = ("accel", "torque", "pressures", "phases", "trajectory")


def pair_figures(specs, gearbox: str, shift: str, pedal: float, speed: float) -> list:
    """The shift figures among ``specs`` (:data:`PAIR_KINDS`; not the NN's, whose networks learned the thesis's
    1-2) redrawn on ``gearbox``'s upshift ``shift`` at accelerator ``pedal`` from ``speed`` (m/s): each run the
    same scenario on that pair (its strategy, estimator, sensors, fill-time error), under the gearbox's engine
    controller and map engine instead of Table 4.1's constant torque."""
    out = []
    for spec in specs:
        if spec.kind not in PAIR_KINDS or any(kw.get("estimator") == "nn" for _, kw in spec.runs):
            continue
        runs = tuple((label, {**kw, "gearbox": gearbox, "shift": shift, "pedal": pedal, "speed": speed})
                     for label, kw in spec.runs)
        where = f"the {gearbox}'s {shift} upshift at pedal {pedal:g}"
        out.append(dataclasses.replace(spec, runs=runs, caption=spec.caption.replace("1-2 upshift", f"{shift} upshift"),
                                       note="; ".join(x for x in (where, spec.note) if x)))
    return out


def figure_spec(number):
    for spec in THESIS_FIGURES:
        if spec.number == number:
            return spec
    raise UsageError(f"figure {number}: not a thesis figure; choose from {', '.join(s.number for s in THESIS_FIGURES)}")


#: the keys of a run's kwargs beside the Scenario's: the sensor kind, the profile, [sensors] keys
RUN_KEYS = ("sensors", "profile", "noise", "seed")


def run_slug(kwargs):
    """File stem of the CAN log of one run, e.g. ``hybrid-accel-scheme-a-fill+0.10`` (``-noisy-speed`` with ``sensors``,
    ``-thesis`` with ``profile``, ``-noise0.22rpm2`` with a ``noise`` preset, ``-seed3`` with a sensor ``seed``,
    ``-3.5s`` with a duration other than the Scenario's default).

    ``kwargs``: Scenario keyword arguments (and the :data:`RUN_KEYS`), or ``example`` (an Example of chapter 5), or
    ``nn_test_shift`` (the fill-time error of an NN test shift, :func:`.nn_shifts.nn_test_shift_name`).
    """
    from ..running.scenario import Scenario
    if "example" in kwargs:
        return f"example-{kwargs['example']}"
    if "nn_test_shift" in kwargs:
        return nn_test_shift_name(kwargs.get("sensors"), kwargs["nn_test_shift"])
    kwargs = dict(kwargs)
    kind, profile, noise, seed = (kwargs.pop(k, None) for k in RUN_KEYS)
    sc = Scenario(**kwargs)
    duration = f"-{sc.duration:g}s" if sc.duration != Scenario().duration else ""
    pair = [f"{sc.gearbox}-{sc.shift}-pedal{sc.pedal:g}"] if sc.gearbox != Scenario().gearbox else []
    return "-".join(pair + [f"{sc.strategy}-{sc.quality}-{sc.estimator}-fill{sc.fill_time_error or 0.0:+.2f}"]
                    + [x for x in (kind, profile if profile != "shipped" else None, noise and noise_tag(noise),
                                   seed and f"seed{seed}") if x]
                    ) + duration


def noise_tag(noise: str) -> str:
    """A noise preset in a file name: ``"0.22 rpm^2"`` -> ``noise0.22rpm2``."""
    return "noise" + re.sub(r"[^0-9a-z.]", "", noise.replace("(rad/s)", "rads"))


def run_setup(kwargs):
    """The :class:`~..running.scenario.Setup` of one run (the ``kwargs`` of :func:`run_slug`, no example or test
    shift): ``sensors`` the kind of plant and TCU, ``profile`` the calibration's, ``noise`` and ``seed`` the
    plant's [sensors] keys."""
    from ..running.scenario import setup_from_tables
    kwargs = dict(kwargs)
    kind, profile = kwargs.pop("sensors", None), kwargs.pop("profile", None)
    sensors = {k: v for k, v in ((k, kwargs.pop(k, None)) for k in ("noise", "seed")) if v}
    return setup_from_tables({"sensors": sensors}, sensor_kind=kind, profile=profile, **kwargs)


def simulate_run(kwargs, log):
    """Simulate one figure run (the ``kwargs`` of :func:`run_slug`) into CAN log ``log``."""
    from ..running.simulation import simulate
    from ..thesis.estimation import run_example_on_bus
    from ..thesis.nn_shifts import nn_test_shift
    if "example" in kwargs:
        return run_example_on_bus(kwargs["example"], log)
    if "nn_test_shift" in kwargs:
        return nn_test_shift(log, kwargs.get("sensors"), fill_time_error=kwargs["nn_test_shift"])
    return simulate(run_setup(kwargs), log=log)


def train_nn_from_test_shifts(out_dir, done, log_suffix=".blf"):
    """Weights for Fig. 4.9: the networks ``reproduce`` drives its NN run with
    (:func:`.nn_shifts.train_nn_on_test_shifts` on the test shifts of :data:`.nn_shifts.NN_TEST_FILLS`).

    ``done``: run slug -> CAN log already written; the test shifts simulated here are added to it.
    """
    from ...tcu.nn import save_weights
    from ..thesis.nn_shifts import train_nn_on_test_shifts
    logs = []
    for fill in NN_TEST_FILLS:
        run = {"nn_test_shift": fill}
        slug = run_slug(run)
        if slug not in done:
            done[slug] = os.path.join(out_dir, slug + log_suffix)
            simulate_run(run, done[slug])
        logs.append(done[slug])
    weights = os.path.join(out_dir, "nn-weights.npz")
    save_weights(weights, train_nn_on_test_shifts(logs))
    return weights


def make_figures(out_dir, specs=THESIS_FIGURES, log_suffix=".blf", progress=None, done=None):
    """Simulate the runs of ``specs``, write their CAN logs and the PNGs into ``out_dir``, and ``index.md``.

    Every figure is drawn from the logs read back (never from the in-process
    results).  ``done``: run slug -> CAN log in ``out_dir`` already written (read, not run again).
    Returns a list of dicts: number, caption, png (or None), logs, legends (each log's run
    label, with the TCU's failure to lock if so), rows (the shift metrics of each log), note, missing.
    """
    from .analysis import shift_rows
    from .reading import read_log
    os.makedirs(out_dir, exist_ok=True)
    needed, done = {}, dict(done or {})
    for spec in specs:
        for _, kwargs in spec.runs:
            needed.setdefault(run_slug(kwargs), kwargs)
    if any(kw.get("estimator") == "nn" and slug not in done for slug, kw in needed.items()):
        weights = train_nn_from_test_shifts(out_dir, done, log_suffix)
        needed = {slug: ({**kw, "nn_weights": weights} if kw.get("estimator") == "nn" else kw)
                  for slug, kw in needed.items()}
    decoded, rows = {}, {}
    for slug, kwargs in needed.items():
        log = done.get(slug)
        if log is None:
            log = os.path.join(out_dir, slug + log_suffix)
            simulate_run(kwargs, log)
        decoded[slug] = read_log(log, progress=False)
        rows[slug] = shift_rows(decoded[slug], os.path.basename(log))
        if progress is not None:
            progress(1)
    pngs = {}
    for spec, fig in draw_figures(specs, decoded):
        png = os.path.join(out_dir, f"fig-{spec.number.replace('.', '_')}.png")
        fig.savefig(png, dpi=100)
        plt.close(fig)
        pngs[spec.number] = os.path.basename(png)
    entries = []
    for spec in specs:
        entry = {"number": spec.number, "caption": spec.caption, "png": pngs.get(spec.number), "logs": [],
                 "legends": [], "rows": [], "note": spec.note, "missing": spec.missing}
        if entry["png"]:
            slugs = [run_slug(kw) for _, kw in spec.runs]
            entry.update(logs=[os.path.basename(done.get(s, s + log_suffix)) for s in slugs],
                         legends=[run_legend(label, shift_outcome(decoded[s]))
                                  for (label, _), s in zip(spec.runs, slugs)],
                         rows=[rows[s][0] for s in slugs])
            if spec.kind == "example":
                entry["scores"] = example_scores(decoded[slugs[0]], **dict(spec.options))
        entries.append(entry)
    write_index(os.path.join(out_dir, "index.md"), entries)
    return entries


def draw_figures(specs, decoded):
    """(spec, Figure) of every drawable spec, from ``decoded`` (run slug -> Decoded); the caller closes them.

    The figures of one family are drawn together (where its first member comes) and get one
    y-range over all their runs.
    """
    batches = {}
    for spec in specs:
        if spec.kind is not None:
            batches.setdefault(spec.family or spec.number, []).append(spec)
    for batch in batches.values():
        figs = [draw(spec.kind, [(label, decoded[run_slug(kw)]) for label, kw in spec.runs],
                     title=f"Figure {spec.number} (from CAN logs): {spec.caption}", **dict(spec.options))
                for spec in batch]
        if batch[0].family:
            share_ylim(figs)
        yield from zip(batch, figs)


def share_ylim(figures):
    """Give every axes of ``figures`` one y-range: all their data, with matplotlib's default margin."""
    axes = [ax for fig in figures for ax in fig.axes]
    lo = min(ax.dataLim.y0 for ax in axes)
    hi = max(ax.dataLim.y1 for ax in axes)
    pad = plt.rcParams["axes.ymargin"] * (hi - lo)
    for ax in axes:
        ax.set_ylim(lo - pad, hi + pad)


def _metrics_text(row):
    if not row["complete"]:
        return f"no complete shift ({row['reason']})"
    return (f"dip {row['torque_phase_dip_ratio']:.3f}, overshoot {row['overshoot_ratio']:.3f}, "
            f"shift {row['shift_time_s']:.3f} s, speed phase {row['speed_phase_s']:.3f} s, "
            f"jerk {row['peak_jerk']:.1f} m/s^3")


def example_scores(decoded, example, scheme, **_):
    """The scores and claims of an example figure's scheme: the printed preset's, and the retuned one's where
    :data:`~.estimation.RETUNED` names one (:func:`~.estimation.evaluate_log`)."""
    from ..thesis.estimation import RETUNED, evaluate_log
    presets = (None,) + ((RETUNED[example, scheme],) if (example, scheme) in RETUNED else ())
    return [evaluate_log(decoded, example, scheme, preset)[2] for preset in presets]


def _scores_cell(results):
    """index.md's cell of an example figure: each preset's noise / low-pass error (with the fair scoring's
    excesses) / lag and the claim verdicts of the fair scoring."""
    def numbers(r):
        return (f"noise {r['noise']:.1f} (excess {r['noise_excess']:.1f}), low-pass error {r['lowpass_rms']:.1f} "
                f"(excess {r['lowpass_excess']:.1f}), lag {r['lag_ms']:.0f} ms")
    first = results[0]
    cells = [f"base-line ({first['baseline']['preset']}): {numbers(first['baseline'])}",
             f"direct difference: {numbers(first['direct'])}"]
    for r in results:
        verdicts = "; ".join(f"{c['claim']} (vs {c['versus']}) {'met' if c['met'] else 'not met'}"
                             for c in r["claims"])
        cells.append(f"Scheme {r['scheme_name']} ({r['scheme']['preset']}): {numbers(r['scheme'])}; {verdicts}")
    return "<br>".join(cells) + (f"<br>(rad/s², split at {first['split_hz']:g} Hz; verdicts of the fair scoring, "
                                 "docs/estimation.md)")


def write_index(path, entries):
    """``index.md``: figure -> PNG -> logs -> thesis caption -> metric values; missing figures with the reason."""
    lines = ["# Thesis figures drawn from CAN logs", "",
             "Each PNG is drawn from the decoded CAN logs next to it (`shiftbench analyze LOG` gives the metrics).", "",
             "| figure | PNG | legend entry: CAN log | thesis caption | metrics per log (estimation figures: scores) |",
             "|---|---|---|---|---|"]
    for e in entries:
        if e["png"]:
            logs = "<br>".join(f"{legend}: `{log}`" if legend else f"`{log}`"
                               for legend, log in zip(e["legends"], e["logs"]))
            metrics = (_scores_cell(e["scores"]) if e.get("scores") else
                       "<br>".join(_metrics_text(r) for r in e["rows"]))
            caption = e["caption"] + (f" *(analogue: {e['note']})*" if e["note"] else "")
            lines.append(f"| {e['number']} | [{e['png']}]({e['png']}) | {logs} | {caption} | {metrics} |")
    missing = [e for e in entries if not e["png"]]
    if missing:
        lines += ["", "## Missing (the producing capability has not landed)", "",
                  "| figure | thesis caption | why |", "|---|---|---|"]
        lines += [f"| {e['number']} | {e['caption']} | {e['missing']} |" for e in missing]
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
