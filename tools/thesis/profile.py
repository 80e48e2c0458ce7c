"""The thesis profile's switches, each measured alone: the table of docs/thesis-profile.md.

Every departure of the shipped controllers from the printed text is one switch (a
``Calibration`` field, or the ``SensorParams`` field of the noise); the thesis profile
sets them all to the printed behaviour (``Calibration.profile``, :data:`~shiftbench.tcu.calibration.PROFILES`,
:data:`~shiftbench.plant.sensors.SENSOR_PRESETS`).  :data:`SWITCHES` says, per switch, what
the thesis prints, what the shipped calibration does instead and why, and on which
reference cases its effect shows; :func:`measure` runs each reference case on the shipped
calibration with the one switch at its printed value (and with all of them: the profile),
and on the thesis profile with the one switch back at its shipped value; :func:`table`
writes the measured tables.  ``python -m shiftbench.tools.thesis.profile``
prints it, ``--doc docs/thesis-profile.md`` writes it into that file's block.
"""
from __future__ import annotations

import argparse
import dataclasses

from ...plant.sensors import SENSOR_PRESETS
from ...tcu.calibration import PROFILES

__all__ = ["Switch", "SWITCHES", "REFERENCE_CASES", "DURATION", "measure", "table", "DOC_BEGIN", "DOC_END", "main"]

#: s: long enough for the slowest printed shift (the supervisor's forced lock at 3.0 s) and its metrics
DURATION = 4.0
#: reference case set -> (what it is, [(label, scenario keywords and "sensors"), ...])
REFERENCE_CASES = {
    "hybrid": ("the acceleration hybrid on the true A_o, edge-time",
               [(f"fill {e:+.1f} s", {"fill_time_error": e}) for e in (-0.1, 0.0, 0.1)]),
    "base-line B": ("the acceleration hybrid on Example 5.1's 80 rad/s base-line, noisy speed 0.22 (rad/s)^2, seed 0 "
                    "(Fig. 6.3)",
                    [(f"fill {e:+.1f} s", {"sensors": "noisy-speed", "estimator": "baseline-b", "fill_time_error": e})
                     for e in (-0.1, 0.0, 0.1)]),
    "torque": ("the torque hybrid on the output-shaft torque sensor, edge-time",
               [(f"fill {e:+.1f} s", {"quality": "torque", "estimator": "sensor", "fill_time_error": e})
                for e in (-0.1, 0.0, 0.1)]),
    "schemes": ("Schemes I and II on the true A_o (their road load), edge-time, no fill-time error",
                [(name, {"strategy": s}) for name, s in (("Scheme I", "scheme1"), ("Scheme II", "scheme2"))]),
}


@dataclasses.dataclass(frozen=True)
class Switch:
    """One departure of the shipped profile from the printed text."""

    name: str            # the field
    table: str           # "tcu" (Calibration) or "sensors" (SensorParams)
    thesis: str          # the printed text, quoted, with its section or equation
    shipped: str         # what the shipped calibration does instead
    why: str             # why (measured where it could be)
    cases: tuple         # REFERENCE_CASES keys on which its effect shows

    @property
    def printed(self):
        """The switch's printed value: the thesis profile's."""
        return (PROFILES if self.table == "tcu" else SENSOR_PRESETS)["thesis"][self.name]


SWITCHES = (
    Switch("release_at_trigger_2", "tcu",
           "§3.2.1 (c): \"the reduction of the off-going clutch pressure is intensified, but its slippage is limited "
           "to a zero value\"; (d): \"At such point (time t3), the off-going clutch pressure command is set to zero\"",
           "the off-going never drops below its hold floor, 1.15 x the pressure that keeps its slip at zero against "
           "the measured on-coming torque, from t0 until trigger #3",
           "an indicator that dips at the on-coming's torque onset (the driveline twist: the true A_o falls far below "
           "its quasi-static value for ~0.1 s) or an estimate's noise reaches trigger #2 before the torque is "
           "transferred; released to zero then, the off-going lets the engine flare",
           ("hybrid", "base-line B")),
    Switch("ramp_from_trigger_1", "tcu",
           "§3.2.1 (b): \"At the end of the estimated fill time (time t1), the on-coming clutch pressure command is "
           "being ramped up\"; (c): at trigger #1 \"The on-coming clutch pressure continues to ramp up\"",
           "trigger #1 during the fill ends the fill and starts the on-coming ramp then",
           "an early fill shows as trigger #1 before t1: the on-coming carries torque already, and ramping it from "
           "then shortens the shift (measured at fill -0.1 s: 0.080 s shorter for a dip 0.047 lower)",
           ("hybrid",)),
    Switch("quality_tau", "tcu",
           "§3.2.1 (c), (d): the triggers fire when \"the quality indicator drops by a ... specified percentage\" "
           "(no filter named)",
           "the triggers see the indicator through a first-order low-pass (0.02 s edge-time, 0.08 s pulse-count and "
           "noisy-speed) started from its first sample of the shift",
           "the true A_o's dip at the torque onset and an estimate's noise reach trigger #2's fraction before the "
           "torque transfer; above the hold floor that costs little (alone: at most 0.009 in dip), once trigger #2 "
           "releases to zero it releases early (with release_at_trigger_2 at fill -0.1 s: dip 0.872, a 101 rpm "
           "flare; with ramp_from_trigger_1 = false too: 0.452, 172 rpm)",
           ("hybrid", "base-line B")),
    Switch("trigger_2", "tcu",
           "§3.2.1 (c), (d): \"a first specified percentage\", \"a second specified percentage\": one pair",
           "trigger #2 at 60 % of the drop on edge-time, 80 % on pulse-count and noisy-speed (the thesis profile: "
           "the default kind's 0.2 / 0.6 on every kind)",
           "on noisy estimates trigger #2 waits for most of the drop so that noise does not fire it; on the 80 rad/s "
           "base-line it changes nothing: the base-line's noise (std 16-18 rad/s^2 against a 7.3 rad/s^2 span) "
           "fires both triggers in the request cycle at either fraction",
           ("base-line B",)),
    Switch("speed_target", "tcu",
           "§3.2.2/§3.2.3, Figs. 3.2/3.3: \"Given the gear ratio and the transmission output torque [acceleration] "
           "at the beginning of the shift, we can estimate the output torque at the end of the shift. With this "
           "information and selecting a desired shift time, we can define a desired ... trajectory\"",
           "a slip plan: the slip rate rises and falls on half-cosine edges (speed_edge) and the desired trajectory "
           "is corrected by the slip error (slip_gain)",
           "the edges start and end the inertia torque smoothly and the feedback closes the slip whatever the "
           "model error; the levels step the desired output torque at t4 (the torque hybrid's dip falls with it) "
           "and the speed phase runs longer",
           ("hybrid", "torque")),
    Switch("accel_law", "tcu",
           "§3.2.3, eq. (27): dT_c2/dt = R_2 [I_2 d2w_2d/dt2 + R_d (A_o - A_od) + R_d dT_fd/dt - I_2 alpha_3 sgn(S) - "
           "(dT_c1/dt)/R_1], \"sgn\" replaced by a saturation",
           "T_c2 = T_c2d - (R_2/R_1) T_c1 - integral R_2 I_2 alpha_3 sat(S/phi_3) dt around the quasi-static torque "
           "T_c2d of the plan, with an actuator lead 2 zeta/w_n",
           "(27) is the rate of the torque that gives dS/dt = -alpha_3 sgn(S) on the bare output inertia I_2: it "
           "cancels the shaft's dynamics through the measured dT_s, which the 16 ms loop sees a cycle late against "
           "the shaft's modes (37 and 385 rad/s), and its switching term, scaled by I_2 (1/360 of the inertia A_o "
           "sees quasi-statically), moves T_c2 by at most 9.5 N m/s.  Alone it tracks A_od from below (A_o 12-16 "
           "against A_od 20 rad/s^2 at the ideal fill) and the shift lasts up to 0.53 s longer; from a flared start "
           "(the thesis profile) T_c2 follows the rising T_s up to an overshoot ratio of 2.8",
           ("hybrid",)),
    Switch("torque_law", "tcu",
           "§3.2.2, eqs. (23), (25): w_2d = (dT_sd - alpha_1 sgn(S_1) + K_s2 w_wf)/(K_s2 R_d); T_c2 = R_2 [R_d T_s + "
           "R_d T_fd + I_2 dw_2d - I_2 alpha_2 sgn(S_2) - T_c1/R_l]",
           "T_fd at the desired speed, S_2 from the torque signal's cycle change, T_sd in place of T_s, dw_2d as "
           "the desired twist rate's change plus A_od",
           "cancelling the measured T_fd through a 16 ms hold needs k_2/delta_2 > R_d^2 C_t/I_2 = 420 1/s against "
           "(B.9)'s 62.5 1/s; 69-tooth pulse-count speeds resolve w_wf/R_d to 2 rad/s where the torque sensor's "
           "change resolves the twist rate to 1e-3 rad/s",
           ("torque",)),
    Switch("mssc_gains", "tcu",
           "§3.2.2: \"In this thesis, continuous Multiple Surface Sliding Control law is used. Yet, we have to be "
           "aware of the control loop time effect and adopt the digital Multiple Surface Sliding Control law when "
           "the loop time is sufficiently large\"",
           "appendix B's discrete design: each gain the middle of its range (B.4)/(B.6) intersected with (B.9) "
           "(k_1 3094 N m/s, k_2 42.0 rad/s^2)",
           "appendix B: at a loop time this large (16 ms, Table 4.1) the discrete design's conditions (B.3), (B.9) "
           "are what guarantees delta_1-regulation; the continuous law's gains (the sliding conditions' bounds, "
           "k_1 2438 N m/s, k_2 21.4 rad/s^2) sit at the lower ends of those ranges, inside (B.9), and change "
           "little",
           ("torque",)),
    Switch("scheme_start", "tcu",
           "§6.2: Scheme I: \"The off-going clutch pressure will be dropped immediately at the beginning of the "
           "shift\"; Scheme II: \"The off-going clutch pressure is dropped with a specific rate at the beginning of "
           "the shift\"",
           "the off-going drops (I) or starts its ramp (II) at the calibrated fill end, when the schemes assume the "
           "on-coming filled",
           "from shift start the off-going is gone while the on-coming fills: a neutral of the fill time, the "
           "engine flares ~1,000 rpm and Fig. 6.4's \"similar for all control laws\" cannot hold",
           ("schemes",)),
    Switch("noise_shafts", "sensors",
           "Example 5.1: \"A white noise with covariance 0.22 is added to the transmission output angular velocity "
           "signal\" (chapter 6 refers to it)",
           "the noise on all three shafts (w_1, w_2, w_wf): one sensor quality on every shaft",
           "a sensor kind is one technology on every pick-up; the slips and trigger #3 come from the input and "
           "output angles alike (the output speed's noise dominates what the triggers see: little change)",
           ("base-line B",)),
)
DOC_BEGIN = "<!-- thesis-profile: switches (written by python -m shiftbench.tools.thesis.profile --doc) -->"
DOC_END = "<!-- thesis-profile: end -->"
_METRICS = (("dip", "torque_phase_dip_ratio", ".3f"), ("overshoot", "overshoot_ratio", ".3f"),
            ("shift", "shift_time_s", ".3f"), ("flare", "engine_flare_rpm", ".0f"))


def _run(tables: dict, kwargs: dict) -> dict:
    from ..running.scenario import setup_from_tables
    from ..running.simulation import simulate
    kwargs = dict(kwargs)
    kind = kwargs.pop("sensors", None)
    return simulate(setup_from_tables(tables, sensor_kind=kind, duration=DURATION, **kwargs)).metrics


def _shipped_value(s: Switch):
    from ...plant.sensors import SensorParams
    from ...tcu.calibration import Calibration
    if s.table == "sensors":
        return getattr(SensorParams(), s.name)
    # the kind's shipped value: the thesis profile with this key back takes the kind's calibration
    return {kind: getattr(Calibration.for_kind(kind), s.name) for kind in ("edge-time", "noisy-speed")}


def measure(progress=None) -> dict:
    """{"alone": {switch: {case set: [(label, shipped metrics, switched metrics), ...]}}, "back": {switch: {case set:
    [(label, thesis metrics, thesis with the switch shipped), ...]}}}; "alone" has the whole profile's row too."""
    runs = {}

    def run(tables, key, label, kw):
        cache = (repr(tables), key, label)
        if cache not in runs:
            runs[cache] = _run(tables, kw)
        return runs[cache]

    thesis = {"tcu": {"profile": "thesis"}}
    out = {"alone": {}, "back": {}}
    rows = [("alone", s.name, {}, {s.table: {s.name: s.printed}}, s.cases) for s in SWITCHES]
    rows.append(("alone", "profile = thesis", {}, thesis, tuple(REFERENCE_CASES)))
    for s in SWITCHES:
        rows.append(("back", s.name, thesis, None, s.cases))
    for part, name, base, tables, sets in rows:
        out[part][name] = {}
        for key in sets:
            cases = []
            for label, kw in REFERENCE_CASES[key][1]:
                switched = tables
                if switched is None:   # the thesis profile with this one switch at its (kind's) shipped value
                    s = next(x for x in SWITCHES if x.name == name)
                    value = _shipped_value(s)
                    value = value[kw.get("sensors", "edge-time")] if isinstance(value, dict) else value
                    switched = {**thesis, s.table: {**thesis.get(s.table, {}), s.name: value}}
                cases.append((label, run(base, key, label, kw), run(switched, key, label, kw)))
            out[part][name][key] = cases
            if progress is not None:
                progress(1)
    return out


def _metrics(m) -> str:
    if not m["complete"]:
        return f"no complete shift ({m['reason']})"
    return ", ".join(f"{name} {m[key]:{fmt}}" for name, key, fmt in _METRICS)


def _changes(case_set) -> str:
    cells = []
    for label, before, after in case_set:
        if before["complete"] and after["complete"]:
            text = ", ".join(f"{name} {before[key]:{fmt}} → {after[key]:{fmt}}" for name, key, fmt in _METRICS)
        else:
            text = f"{_metrics(before)} → {_metrics(after)}"
        cells.append(f"{label}: {text}")
    return "; ".join(cells)


def table(measured) -> str:
    """Markdown: one row per switch (and the whole profile) -- thesis text, shipped choice, why, the measured
    change of the switch alone; then the thesis profile with each switch back at its shipped value."""
    lines = ["| switch (printed value) | thesis text | shipped choice | why | what it changes alone: shipped → "
             "switched (dip ratio, overshoot ratio, shift time s, engine flare rpm) |", "|---|---|---|---|---|"]
    by_name = {s.name: s for s in SWITCHES}
    for name, sets in measured["alone"].items():
        changes = "<br>".join(f"*{key}*: {_changes(cases)}" for key, cases in sets.items())
        s = by_name.get(name)
        if s is None:
            lines.append(f"| `{name}` | every switch above | | | {changes} |")
            continue
        where = "" if s.table == "tcu" else f" (`[{s.table}]`)"
        lines.append(f"| `{s.name} = {_value(s.printed)}`{where} | {s.thesis} | {s.shipped} | {s.why} | {changes} |")
    lines += ["", "The thesis profile with one switch back at its shipped value (the sensor kind's): what each "
              "departure buys inside the printed design.", "",
              "| switch back at shipped | thesis → thesis with it shipped (dip ratio, overshoot ratio, shift time s, "
              "engine flare rpm) |", "|---|---|"]
    for name, sets in measured["back"].items():
        lines.append(f"| `{name}` | " + "<br>".join(f"*{key}*: {_changes(cases)}" for key, cases in sets.items())
                     + " |")
    lines += ["", "Reference cases (each run on the calibration of its sensor kind, "
              f"{DURATION:g} s, lockstep over the virtual bus):", ""]
    lines += [f"* *{key}*: {what}" for key, (what, _) in REFERENCE_CASES.items()]
    return "\n".join(lines)


def _value(v):
    return str(v).lower() if isinstance(v, bool) else f'"{v}"' if isinstance(v, str) else f"{v:g}"


def main(argv=None):
    """``python -m shiftbench.tools.thesis.profile``: the switches' tables of docs/thesis-profile.md (``--doc FILE``
    writes them into its block)."""
    from .reproduce import update_doc
    p = argparse.ArgumentParser(prog="python -m shiftbench.tools.thesis.profile", description=main.__doc__)
    p.add_argument("--doc", metavar="FILE", help="write the table into FILE's block (docs/thesis-profile.md)")
    args = p.parse_args(argv)
    text = table(measure())
    if args.doc:
        update_doc(args.doc, text, DOC_BEGIN, DOC_END)
    print(text)


if __name__ == "__main__":
    main()
