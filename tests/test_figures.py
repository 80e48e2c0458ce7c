"""Thesis figures from CAN logs: every figure file is produced and plots exactly the decoded log data."""
import functools
import os
import re

import matplotlib.text
import numpy as np
import pytest

from conftest import assert_every_axis_has_its_unit, assert_one_legend_clear_of_the_axes
from shiftbench.dbc import FaultFlag, ShiftPhase, contract
from shiftbench.dbc.enums import DEFAULT_SENSOR_KIND
from shiftbench.plant.truth import TRUTH_DTYPE
from shiftbench.tools.cli import main
from shiftbench.tools.logs.analysis import shift_rows
from shiftbench.tools.logs.decode import Decoded
from shiftbench.tools.logs.figures import (CLIPPED, REQUEST, SIGNAL_LABELS, THESIS_FIGURES, at_range_limit, draw,
                                           draw_figures, figure_spec, make_figures, run_slug, signal_figure,
                                           slot_label)
from shiftbench.tools.logs.metrics import tcu_shifts
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.running.scenario import load_setup
from shiftbench.tools.running.simulation import simulate


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    return out, make_figures(out)


@pytest.fixture(scope="module")
def decoded_log(figures):
    """The decoded CAN log of a run slug of the figures, read once per module."""
    out, _ = figures
    return functools.lru_cache(maxsize=None)(lambda slug: read_log(out / f"{slug}.blf"))


def spec_runs(spec, decoded_log):
    return [(label, decoded_log(run_slug(kw))) for label, kw in spec.runs]


def legend_texts(fig):
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend()] + fig.legends
    return [t.get_text() for legend in legends for t in legend.get_texts()]


MARKS = ("request", "trigger")   # gid prefixes of the lines that mark instants, not data


def data_lines(ax):
    return [line for line in ax.get_lines() if line.get_gid() and line.get_gid().split("|")[0] not in MARKS]


def synthetic(t, tcu=None, messages=None, **truth):
    """A small Decoded: truth fields (zeros unless given) on times ``t``, optional TCU status and messages."""
    rows = np.zeros(len(t), dtype=TRUTH_DTYPE)
    rows["t"] = t
    for name, values in truth.items():
        rows[name] = values
    return Decoded(messages=messages or {}, truth=rows, tcu=tcu)


def tcu_status(t, phases, gears, flags=None):
    """TcuStatus columns as the decoder gives them (``t`` plus signals) for a phase sequence."""
    return {"t": t, "_t": t, "ShiftPhase": np.asarray(phases, dtype=float), "Gear": np.asarray(gears, dtype=float),
            "FaultFlags": np.zeros(len(t)) if flags is None else np.asarray(flags, dtype=float)}


def expected_arrays(decoded, gid):
    """(x, y) in the decoded log for a line's gid ``label|Message.Signal``."""
    message, signal = gid.split("|", 1)[1].split(".")
    if message.startswith("Truth"):
        return decoded.truth["t"], decoded.truth[signal]
    cols = decoded.messages[message]
    return cols["_t"], cols[signal]


def assert_plots_the_log(fig, decoded_by_label):
    lines = [line for ax in fig.axes for line in data_lines(ax)]
    assert lines
    for line in lines:
        label = line.get_gid().split("|", 1)[0]
        x, y = expected_arrays(decoded_by_label[label], line.get_gid())
        xy = line.get_xydata()
        assert np.array_equal(xy[:, 0], x, equal_nan=True) and np.array_equal(xy[:, 1], y, equal_nan=True), \
            line.get_gid()


def test_every_producible_figure_is_written_next_to_its_logs(figures):
    out, entries = figures
    assert [e["number"] for e in entries] == [s.number for s in THESIS_FIGURES]
    made = [e for e in entries if e["png"]]
    assert {e["number"] for e in made} >= {"3.1", "3.2", "3.3", "5.4", "5.5"} | {f"6.{k}" for k in range(1, 11)}
    for e in made:
        png = out / e["png"]
        assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert e["logs"] and all((out / log).exists() for log in e["logs"])
        assert len(e["rows"]) == len(e["logs"])   # a run without a complete shift is reported, not hidden
    index = (out / "index.md").read_text()
    for e in entries:
        assert f"| {e['number']} |" in index
        if not e["png"]:
            assert e["missing"] and e["missing"] in index


@pytest.mark.parametrize("number", ["3.1", "3.2", "6.1", "6.5", "6.9"])
def test_figure_data_equals_the_decoded_log(figures, number):
    out, entries = figures
    spec = next(s for s in THESIS_FIGURES if s.number == number)
    entry = next(e for e in entries if e["number"] == number)
    decoded = {label: read_log(out / log) for (label, _), log in zip(spec.runs, entry["logs"])}
    fig = draw(spec.kind, list(decoded.items()))
    assert_plots_the_log(fig, decoded)
    assert len({line.get_gid() for ax in fig.axes for line in data_lines(ax)}) >= len(decoded)


def test_fill_time_errors_degrade_scheme1_more_than_the_hybrid_in_the_figures(figures):
    """Figs. 6.5 vs 6.7: the thesis's point, read back from the metrics in index rows."""
    _, entries = figures
    rows = {e["number"]: e["rows"] for e in entries if e["png"]}
    worst = {n: min(r["torque_phase_dip_ratio"] for r in rows[n]) for n in ("6.5", "6.7")}
    assert worst["6.5"] < worst["6.7"]


@pytest.mark.parametrize("kw, labels", [
    # the thesis's 1-2 upshift: C1 in slot 1 lets go, C2 comes on, as SIGNAL_LABELS say
    ({}, [SIGNAL_LABELS[s] for s in ("lock_1", "lock_2", "P_c1", "P_c2")]),
    # its 2-1 downshift: slot 1's C1 comes on
    ({"engine_mode": "map", "shift": "2-1", "pedal": 0.8},
     ["C1 locked (on-coming)", "C2 locked (off-going)", "pressure P_c1 (C1, on-coming)", "pressure P_c2 (C2, off-going)"]),
])
def test_a_signal_figure_names_each_slots_element_and_role_in_the_logs_shift(tmp_path, kw, labels):
    log = tmp_path / "run.blf"
    simulate(load_setup(**kw, duration=2.5), log=log)
    assert legend_texts(signal_figure(read_log(log), ["lock_1", "lock_2", "P_c1", "P_c2"])) == labels + [REQUEST]


def test_a_slot_label_without_the_element_or_with_mixed_shifts():
    """No complete shift: the thesis's label; no TruthGearbox (an older log): the role alone; shifts that differ
    (a drive's): the slot, the lower or upper gear's."""
    assert slot_label("P_c1", None) == SIGNAL_LABELS["P_c1"]
    unnamed = ((None, "on-coming"), (None, "off-going"))
    assert (slot_label("T_c2", unnamed), slot_label("lock_1", unnamed)) == (
        "clutch torque T_c2 (off-going)", "slot-1 element locked (on-coming)")
    assert (slot_label("P_c1", "mixed"), slot_label("lock_2", "mixed")) == (
        "pressure P_c1 (slot 1, the lower gear's element)", "slot 2 locked (the upper gear's element)")


def test_plot_command_signals_and_figure(figures, tmp_path, capsys):
    out, entries = figures
    log = out / next(e for e in entries if e["number"] == "3.1")["logs"][0]
    png = tmp_path / "sig.png"
    assert main(["plot", str(log), "--signals", "a_v", "TcuPressureCmd.P_d2", "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    decoded = read_log(log)
    fig = signal_figure(decoded, ["TcuPressureCmd.P_d2", "w_1"])
    lines = {line.get_gid(): line for ax in fig.axes for line in ax.get_lines()}
    assert np.array_equal(lines["|TcuPressureCmd.P_d2"].get_xdata(), decoded.messages["TcuPressureCmd"]["_t"])
    assert np.array_equal(lines["|TruthSpeeds1.w_1"].get_ydata(), decoded.truth["w_1"])
    assert legend_texts(fig) == [SIGNAL_LABELS["P_d2"], SIGNAL_LABELS["w_1"], REQUEST]
    # one signal in two messages: the legend tells them apart
    assert sorted(legend_texts(signal_figure(decoded, ["P_d1"]))) == [f"{SIGNAL_LABELS['P_d1']}, from TCU",
                                                                     f"{SIGNAL_LABELS['P_d1']}, truth", REQUEST]
    fig_png = tmp_path / "fig.png"
    assert main(["plot", str(log), "--figure", "6.9", "--out", str(fig_png)]) == 0
    assert fig_png.stat().st_size > 10_000
    capsys.readouterr()
    assert main(["plot", str(log), "--signals", "NoSuchSignal", "--out", str(png)]) == 2
    assert "NoSuchSignal" in capsys.readouterr().err
    assert main(["plot", str(log), "--figure", "5.10"]) == 2    # a missing figure is said so, not drawn
    assert "cannot be drawn" in capsys.readouterr().err


def test_demo_writes_logs_metrics_and_figures(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    logs = sorted(p for p in os.listdir(out) if p.endswith(".blf"))
    assert len(logs) == 9
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 10 and all(",True," in r for r in rows[1:])
    assert all(log in text for log in logs) and "index.md" in text
    assert (out / "fig-6_4.png").stat().st_size > 10_000


@pytest.mark.parametrize("number", ["5.4", "5.5", "5.8", "5.9", "5.17", "5.22"])
def test_example_figures_plot_the_estimators_rerun_on_the_logged_speeds_with_their_scores(figures, number):
    """Figs. 5.4/5.5 (Example 5.1, noisy speed) and the Figs. 5.8-5.24 analogues (pulse counts): every line is the
    log's data or an estimator rerun on the log's speed sensor; the box and index.md give the scores that
    ``shiftbench estimate`` gives (docs/estimation.md)."""
    from shiftbench.tools.thesis.estimation import evaluate_example
    from shiftbench.tools.logs.figures import example_estimates, scores_text
    out, entries = figures
    spec = next(s for s in THESIS_FIGURES if s.number == number)
    entry = next(e for e in entries if e["number"] == number)
    assert entry["png"] and (out / entry["png"]).stat().st_size > 10_000
    options = dict(spec.options)
    (label, _), = spec.runs
    decoded = read_log(out / entry["logs"][0])
    fig = draw(spec.kind, [(label, decoded)], **options)
    data, est, result = example_estimates(decoded, options["example"], options["scheme"])
    assert data.kind == ("noisy-speed" if options["example"] == "5.1" else "pulse-count")
    k = data.scored
    expected = {"true": data.A_true, options["versus"]: est[options["versus"]], "scheme": est["scheme"]}
    lines = {line.get_gid().split("|")[1]: line for ax in fig.axes for line in ax.get_lines()}
    for role, values in expected.items():
        assert np.array_equal(lines[role].get_xydata()[:, 1], values[k]), role
        assert np.array_equal(lines[role].get_xydata()[:, 0], data.t[k]), role
    if options["torque"]:
        assert np.array_equal(lines["TruthShaftTorques.T_s"].get_xydata()[:, 1], decoded.truth["T_s"])
    # the scheme is the smoother estimate, as in the thesis's figures
    direct = est["direct"][k]
    assert np.std(np.diff(est["scheme"][k])) < np.std(np.diff(direct))
    # its scores: those of estimate on the same data, in the figure's box and in the index row
    assert result == evaluate_example(options["example"], options["scheme"], data=data)
    box, = [t for t in fig.findobj(matplotlib.text.Text) if t.get_gid() == f"{label}|scores"]
    assert box.get_text() == scores_text(result, ("scheme", options["versus"]))
    # the box covers no data, and the whole reference is on the axes
    fig.canvas.draw()
    ax = fig.axes[0]
    assert not box.get_window_extent().overlaps(ax.get_window_extent())
    lo, hi = ax.get_ylim()
    assert lo < np.nanmin(data.A_true[k]) and np.nanmax(data.A_true[k]) < hi
    assert f"{result['scheme']['noise']:6.1f} {result['scheme']['lowpass_rms']:8.1f}" in box.get_text()
    assert entry["scores"][0] == result
    row = next(line for line in (out / "index.md").read_text().splitlines() if line.startswith(f"| {number} |"))
    for c in result["claims"]:
        assert f"{c['claim']} (vs {c['versus']}) {'met' if c['met'] else 'not met'}" in row


def test_plot_draws_a_thesis_example_figure_with_its_example_and_scheme(figures, tmp_path):
    """``plot --figure 5.17`` on Example 5.3's log: the figure's own options (example 5.3, Scheme A, torque)."""
    from shiftbench.tools.subcommands.plot import figure_kind
    out, entries = figures
    entry = next(e for e in entries if e["number"] == "5.17")
    png = tmp_path / "fig-5_17.png"
    assert main(["plot", str(out / entry["logs"][0]), "--figure", "5.17", "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    assert figure_kind("5.17") == ("example", {"example": "5.3", "scheme": "A", "versus": "baseline", "torque": True})
    assert figure_kind("accel") == ("accel", {})


@pytest.mark.parametrize("number, stage", [
    ("4.6", 1),
    ("4.7", 2),
    ("4.8", 3)])
def test_nn_training_figures_come_from_the_test_shift_log(figures, number, stage):
    """Figs. 4.6-4.8: E of a training on the logged test shift (it decreases), errors against the log's truth."""
    from shiftbench.tools.logs.figures import nn_training
    out, entries = figures
    spec = next(s for s in THESIS_FIGURES if s.number == number)
    entry = next(e for e in entries if e["number"] == number)
    assert entry["png"] and (out / entry["png"]).stat().st_size > 10_000
    (label, _), = spec.runs
    decoded = read_log(out / entry["logs"][0])
    fig = draw(spec.kind, [(label, decoded)], **dict(spec.options))
    result, est, cycles = nn_training(decoded)
    lines = {line.get_gid().split("|")[1]: line for ax in fig.axes for line in ax.get_lines() if line.get_gid()}
    E = lines[f"E{stage}"].get_xydata()[:, 1]
    assert np.array_equal(E, result.history[stage])
    assert E[5] < E[0]                       # the error falls over the first training cycles
    rows = np.searchsorted(decoded.truth["t"], cycles * decoded.loop_time - 1e-9)
    for name in dict(spec.options)["torques"]:
        assert np.array_equal(lines[name].get_xydata()[:, 1], est[name] - decoded.truth[name][rows])


def test_every_dbc_signal_has_a_legend_label():
    """One table of labels names exactly the contract's signals, so no legend falls back to a raw name."""
    assert set(SIGNAL_LABELS) == {s.name for m in contract().messages for s in m.message.signals}


@pytest.mark.parametrize("number, expected", [
    ("3.1", ["command P_d1 (off-going)", "command P_d2 (on-coming)", "trigger point #1"]),
    ("3.2", ["quality indicator: output-shaft torque T_s", "desired output-shaft torque T_sd"]),
    ("4.7", ["estimation error of clutch torque T_c2 (on-coming)"]),
    ("4.9", ["ideal (true torque)"]),
    ("5.4", ["true output acceleration A_o", "base-line estimate Ã", "Scheme A estimate Â"]),
    ("5.5", ["Scheme B estimate Â"]),
    ("5.17", ["Scheme A estimate Â", "output-shaft torque T_s"]),
    ("6.5", ["over-filled: fills 0.1 s early", "under-filled: fills 0.1 s late", "no fill-time error"]),
    ("6.9", ["command P_d1 (off-going)", "pressure P_c2 (on-coming)"])])
def test_legends_say_what_each_line_is_not_its_signal_name(figures, decoded_log, number, expected):
    spec = figure_spec(number)
    texts = legend_texts(draw(spec.kind, spec_runs(spec, decoded_log), **dict(spec.options)))
    messages = {m.name for m in contract().messages}
    signals = {s.name for m in contract().messages for s in m.message.signals}
    camel_case = {s for s in signals if re.fullmatch(r"[A-Z][a-z]+[A-Z]\w*", s)}   # AccelBaseline, ShiftPhase, ...
    for text in texts:
        words = set(re.findall(r"\w+", text))
        assert text not in signals and not words & (messages | camel_case), text
    for part in expected:
        assert any(part in text for text in texts), (part, texts)


def test_fill_case_legends_say_which_run_is_over_and_which_under_filled(figures, decoded_log):
    """e = true - calibrated fill time: the run whose on-coming pressure P_c2 rises first is the over-filled one."""
    spec = figure_spec("6.9")
    runs = spec_runs(spec, decoded_log)
    rise = {label: d.truth["t"][np.argmax(d.truth["P_c2"] > 1.0)] for label, d in runs}
    early, nominal, late = sorted(rise, key=rise.get)
    assert "over-filled: fills 0.1 s early" in early and "−0.1 s" in early
    assert "under-filled: fills 0.1 s late" in late and "+0.1 s" in late
    assert nominal == "no fill-time error"
    assert [ax.get_title() for ax in draw(spec.kind, runs).axes] == [label for label, _ in runs]
    index = (figures[0] / "index.md").read_text()
    for label, kw in spec.runs:     # the index lists each log with its legend entry
        assert f"{label}: `{run_slug(kw)}.blf`" in index


def test_samples_at_the_dbc_range_limit_are_marked_as_clipped():
    t = np.arange(6) * 0.016
    lo, hi = contract().spec("TcuEstimator").ranges["AccelBaseline"]
    baseline = np.array([0.0, hi, 12.5, lo, lo, -3.0])
    a_v = np.array([1.0, 32.767, 1.0, 1.0, -32.768, 1.0])
    d = synthetic(t, messages={"TcuEstimator": {"_t": t, "AccelBaseline": baseline, "AccelEstimate": np.zeros(6)},
                               "TruthShaftTorques": {"_t": t, "_timestamp": t, "a_v": a_v}},
                  A_o=np.ones(6), a_v=a_v,
                  P_d1=[0.0, 0.0, 3276.75, 0.0, 0.0, 0.0], P_d2=[0.0, 0.0, 3276.75, 0.0, 0.0, 0.0])

    def marks(fig):
        return {c.get_gid(): c.get_offsets() for ax in fig.axes for c in ax.collections}

    fig = draw("estimation", [("", d)])
    assert_plots_the_log(fig, {"": d})                         # the line is still the decoded data
    assert list(marks(fig)) == ["clipped||TcuEstimator.AccelBaseline"]
    assert np.array_equal(marks(fig)["clipped||TcuEstimator.AccelBaseline"], np.column_stack([t, baseline])[[1, 3, 4]])
    assert legend_texts(fig).count(CLIPPED) == 1
    accel = marks(draw("accel", [("", d)]))
    assert np.array_equal(accel["clipped||TruthShaftTorques.a_v"][:, 0], t[[1, 4]])
    # pressures: the 3276.75 kPa ceiling is a clip, 0 kPa is no pressure (the floor of an unsigned signal)
    pressures = draw("pressures", [("", d)])
    assert {gid: m[:, 0].tolist() for gid, m in marks(pressures).items()} == {
        "clipped||TruthCommandsModes.P_d1": [t[2]], "clipped||TruthCommandsModes.P_d2": [t[2]]}
    assert legend_texts(pressures).count(CLIPPED) == 1            # one entry per panel, however many lines
    assert not at_range_limit("TcuStatus", "ShiftPhase", [0.0, 5.0]).any()   # an enumeration does not clip
    signals = signal_figure(d, ["TruthShaftTorques.a_v"])         # shiftbench plot --signals marks them too
    assert np.array_equal(marks(signals)["clipped||TruthShaftTorques.a_v"][:, 0], t[[1, 4]])
    assert CLIPPED in legend_texts(signals)


def test_the_pulse_count_base_line_estimate_fits_its_dbc_range(tmp_path):
    """Scheme B's base-line (a direct difference) from 69-tooth pulse counts goes beyond +-327.68 rad/s^2 in
    steps of 356: the DBC carries it unclipped, and Fig. 5.5's kind of figure draws it without clipping marks."""
    log = tmp_path / "pulse-count-scheme-b.blf"
    simulate(load_setup(estimator="scheme-b", sensor_kind="pulse-count"), log=log)
    d = read_log(log)
    baseline = d.messages["TcuEstimator"]["AccelBaseline"]
    assert np.nanmax(np.abs(baseline)) > 327.68 + 1.0     # beyond the old range by more than its rounding
    assert not at_range_limit("TcuEstimator", "AccelBaseline", baseline).any()
    assert CLIPPED not in legend_texts(draw("estimation", [("scheme B", d)]))


def test_a_run_the_tcu_did_not_lock_says_so_on_its_curve():
    t = np.arange(0.0, 3.2, 0.016)
    shift, lock, abort = t >= 0.5, t >= 1.5, t >= 3.0
    IDLE, SPEED, DONE, FAULT = (int(p) for p in (ShiftPhase.IDLE, ShiftPhase.SPEED, ShiftPhase.DONE, ShiftPhase.FAULT))
    good = tcu_status(t, np.select([lock, shift], [DONE, SPEED], IDLE), np.where(lock, 2, 1))
    forced = tcu_status(t, np.select([abort, shift], [FAULT, SPEED], IDLE), np.where(abort, 2, 1),
                        np.where(abort, int(FaultFlag.ShiftTimeout), 0))
    back = tcu_status(t, np.select([abort, shift], [FAULT, SPEED], IDLE), np.ones(len(t)),
                      np.where(abort, int(FaultFlag.ShiftTimeout), 0))
    unfinished = tcu_status(t, np.where(shift, SPEED, IDLE), np.ones(len(t)))
    runs = [(label, synthetic(t, tcu=tcu, a_v=np.cos(t), T_s=np.cos(t)))
            for label, tcu in (("good", good), ("forced", forced), ("back", back), ("unfinished", unfinished))]
    t_abort = t[abort][0]
    for kind in ("accel", "torque"):
        fig = draw(kind, runs)
        assert legend_texts(fig) == [
            "good",
            f"forced — no lock by the controller: shift supervisor forced it at {t_abort:.1f} s",
            f"back — no lock by the controller: shift supervisor aborted it (back in gear 1) at {t_abort:.1f} s",
            f"unfinished — no lock by the controller: still in the speed phase when the log ends at {t[-1]:.1f} s",
            REQUEST]
        notes = fig.axes[0].texts
        assert [n.get_text().replace("\n", " ") for n in notes] == [text.split(" — ")[1]
                                                                    for text in legend_texts(fig)[1:-1]]
        assert [n.xy for n in notes] == [(t_abort, pytest.approx(np.cos(t_abort))),
                                         (t_abort, pytest.approx(np.cos(t_abort))),
                                         (t[-1], pytest.approx(np.cos(t[-1])))]


def test_fig_4_9_says_whether_each_run_locked_by_itself(figures, decoded_log):
    from shiftbench.tools.logs.metrics import tcu_shifts
    spec = figure_spec("4.9")
    runs = spec_runs(spec, decoded_log)
    for (label, d), text in zip(runs, legend_texts(draw(spec.kind, runs))):
        locked = all(s["outcome"] == "done" and not s["fault_flags"] & FaultFlag.ShiftTimeout
                     for s in tcu_shifts(d.tcu))
        assert (text == label) == locked and ("no lock by the controller" in text) != locked, text


def test_figures_of_one_family_share_one_y_range(figures, decoded_log):
    """Figs. 6.1-6.8 (and 6.9, 6.10) side by side: one y-range over all their runs, holding all their data."""
    families = {figure_spec(n).family for n in ("6.1", "6.9")}
    assert {figure_spec(f"6.{k}").family for k in range(1, 9)} == {figure_spec("6.1").family}
    assert figure_spec("6.10").family == figure_spec("6.9").family and "" not in families
    specs = [s for s in THESIS_FIGURES if s.family]
    drawn = list(draw_figures(specs, {run_slug(kw): decoded_log(run_slug(kw)) for s in specs for _, kw in s.runs}))
    assert [s.number for s, _ in drawn] == [s.number for s in specs]
    for family in families:
        axes = [ax for spec, fig in drawn if spec.family == family for ax in fig.axes]
        limits = {ax.get_ylim() for ax in axes}
        assert len(limits) == 1, family
        (lo, hi), = limits
        assert all(lo < np.nanmin(line.get_ydata()) and np.nanmax(line.get_ydata()) < hi
                   for ax in axes for line in data_lines(ax))


@pytest.fixture(scope="module")
def every_figure(figures, decoded_log):
    """(spec, Figure) of every producible thesis figure, drawn from the module's logs (closed to pyplot at once;
    :func:`conftest.render` lays one out)."""
    import matplotlib.pyplot as plt
    specs = [s for s in THESIS_FIGURES if s.kind]
    drawn = []
    for spec, fig in draw_figures(specs, {run_slug(kw): decoded_log(run_slug(kw)) for s in specs for _, kw in s.runs}):
        plt.close(fig)
        drawn.append((spec, fig))
    return drawn


def test_every_figure_has_one_legend_clear_of_its_axes_and_a_unit_on_every_axis(every_figure, figures):
    """No legend repeated per panel or over the data (Figs. 3.1, 6.9, 6.10's lock-up), no axis without its unit
    (Fig. 4.6's E); ``plot --signals`` too."""
    for spec, fig in every_figure:
        assert_one_legend_clear_of_the_axes(fig)
        assert_every_axis_has_its_unit(fig)
    out, entries = figures
    log = out / next(e for e in entries if e["number"] == "3.1")["logs"][0]
    fig = signal_figure(read_log(log), ["a_v", "P_d1", "ShiftPhase"])
    assert_one_legend_clear_of_the_axes(fig)
    assert_every_axis_has_its_unit(fig)


def time_panels(fig):
    """The axes of ``fig`` against simulated time, one per panel (a twin shares its panel's)."""
    seen, panels = set(), []
    for ax in fig.axes:
        where = tuple(ax.get_position().bounds)
        if where not in seen:
            seen.add(where)
            if any("time (s)" in a.get_xlabel() for a in ax.get_shared_x_axes().get_siblings(ax)):
                panels.append(ax)
    return panels


def test_every_time_series_panel_marks_the_shift_request(every_figure, decoded_log):
    """A line at the TCU's t_cmd (an open-loop example: the metrics' t_cmd, its on-coming command's rise) in every
    panel against time, once per instant however many runs share it."""
    for spec, fig in every_figure:
        expected = set()
        for _, kw in spec.runs:
            d = decoded_log(run_slug(kw))
            expected |= {s["t_cmd"] for s in tcu_shifts(d.tcu)} if d.tcu is not None else {
                r["t_cmd"] for r in shift_rows(d, "")}
        panels = time_panels(fig)
        assert len(panels) == {"phases": 2, "pressures": len(spec.runs)}.get(spec.kind, 1), spec.number
        for ax in panels:
            marks = [line for line in ax.get_lines() if (line.get_gid() or "").startswith("request|")]
            assert sorted(line.get_xdata()[0] for line in marks) == sorted(expected), spec.number
            assert {line.get_label() for line in marks} == {REQUEST}


def test_the_triggers_of_fig_3_1_are_told_apart(every_figure, decoded_log):
    """Triggers #1 and #2 fire 16 ms apart: each its own colour, line style, marker and label, at the TCU's instant."""
    spec, fig = next((s, f) for s, f in every_figure if s.number == "3.1")
    (label, kw), = spec.runs
    shift, = tcu_shifts(decoded_log(run_slug(kw)).tcu)
    names = [SIGNAL_LABELS[f"Trigger{k}"] for k in (1, 2, 3)]
    marks = {line.get_label(): line for line in fig.axes[0].get_lines() if line.get_label() in names}
    assert list(marks) == names
    for k, line in enumerate(marks.values(), 1):
        assert line.get_xdata()[0] == shift[f"t_trigger_{k}"]
    assert shift["t_trigger_2"] - shift["t_trigger_1"] < 0.05   # measured 0.016 s: they need telling apart
    looks = [(line.get_color(), line.get_linestyle(), line.get_marker(), line.get_label()) for line in marks.values()]
    for i in range(4):
        assert len({look[i] for look in looks}) == 3, looks
    assert all(look[2] not in ("None", "", None) for look in looks)
    assert [line.get_gid() for line in marks.values()] == [f"trigger|{label}|TcuStatus.Trigger{k}" for k in (1, 2, 3)]


def test_fig_4_9_draws_every_run_visibly_to_the_same_end(every_figure):
    """The ideal run under the NN's (and, in reproduce, the sensor's): each line its own dash pattern, the earlier
    ones wider (a later line cannot cover one it coincides with), and every trace lasts as long."""
    spec, fig = next((s, f) for s, f in every_figure if s.number == "4.9")
    lines = data_lines(fig.axes[0])
    assert len(lines) == len(spec.runs) == 2
    assert len({line.get_linestyle() for line in lines}) == len(lines)
    widths = [line.get_linewidth() for line in lines]
    assert widths == sorted(widths, reverse=True) and widths[0] > widths[-1]
    assert len({line.get_xdata()[-1] for line in lines}) == 1


def test_figs_4_6_to_4_9_use_the_test_shifts_and_networks_of_reproduce(figures, claims_matrix):
    """One NN test shift: Figs. 4.6-4.8 are drawn from reproduce's first test-shift log (the tip-in one), and
    Fig. 4.9's NN runs with the networks reproduce trains, in the run reproduce draws."""
    from shiftbench.tools.thesis.reproduce import claim
    out, entries = figures
    test_shift = claims_matrix.test_shift(DEFAULT_SENSOR_KIND)
    for number in ("4.6", "4.7", "4.8"):
        assert next(e for e in entries if e["number"] == number)["logs"] == [os.path.basename(test_shift)]
    ours, theirs = read_log(out / os.path.basename(test_shift)).truth, read_log(test_shift).truth
    assert len(ours) == len(theirs) and all(np.array_equal(ours[f], theirs[f], equal_nan=True)
                                            for f in ours.dtype.names)
    assert np.ptp(ours["T_e"][ours["t"] < 0.5]) > 0.1 * np.max(ours["T_e"])   # the first-gear tip-in is in it
    ours, theirs = np.load(out / "nn-weights.npz"), np.load(claims_matrix.nn_weights(DEFAULT_SENSOR_KIND))
    assert sorted(ours.files) == sorted(theirs.files)
    assert all(np.array_equal(ours[k], theirs[k]) for k in ours.files)
    reproduced = {label: run.slug for label, run in claim(f"4.9/{DEFAULT_SENSOR_KIND}").figure_runs}
    assert {label: run_slug(kw) for label, kw in figure_spec("4.9").runs} == {
        label: slug for label, slug in reproduced.items() if label != "output-shaft torque sensor"}


def test_the_thesis_shift_figures_redraw_on_another_gear_pair(tmp_path, capsys):
    """figures --gearbox six-speed --shift 3-4: Fig. 3.1's run on the six-speed's 3-4 (B off, E on) at pedal
    0.8, its log named by the pair, the caption by the shift; the shift in the log is that pair's."""
    out = tmp_path / "pair"
    assert main(["figures", "--gearbox", "six-speed", "--shift", "3-4", "--only", "3.1", "--out", str(out)]) == 0
    (log,) = [p for p in os.listdir(out) if p.endswith(".blf")]
    assert log == "six-speed-3-4-pedal0.8-hybrid-accel-true-fill+0.00.blf" and (out / "fig-3_1.png").exists()
    (row,) = shift_rows(read_log(out / log), log)
    assert row["complete"] and row["gears"] == "3-4" and (row["off_element"], row["on_element"]) == ("B", "E")
    assert row["torque_phase_dip_ratio"] >= 0.7
    index = (out / "index.md").read_text()
    assert "Rule-Based control of 3-4 upshift" in index and "the six-speed's 3-4 upshift at pedal 0.8" in index


@pytest.mark.parametrize("argv, says", [
    (["--shift", "3-4"], "--gearbox and --shift go together"),
    (["--gearbox", "six-speed", "--shift", "4-3"], "not a single-step upshift of six-speed"),
    (["--gearbox", "six-speed", "--shift", "3-4", "--pedal", "0"], "a power-on upshift's pedal"),
    (["--gearbox", "six-speed", "--shift", "3-4", "--only", "5.4"], "none of these figures is a shift's"),
])
def test_a_pair_the_figures_cannot_take_is_one_line_and_exit_2(argv, says, tmp_path, capsys):
    assert main(["figures", *argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
