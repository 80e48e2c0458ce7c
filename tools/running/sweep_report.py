"""The figures and ``report.md`` of a sweep's results (matplotlib, Agg backend).

From the results table of a sweep directory (:func:`.sweep.read_results`):

* the distribution of the torque-phase dip ratio, the speed-phase overshoot
  ratio, the shift time and the clutch energy per strategy (violins with the
  quartiles and median marked);
* each metric against each varied axis: every run a point, coloured by
  strategy, with a trend per strategy (the median of equal-width bins of the
  axis; for a listed axis, the median at each value);
* the share of bad shifts per strategy (dip ratio < 0.5, no lasting lock of
  the on-coming clutch, supervisor abort) with its Wilson 95 % interval.

A drive sweep's report (docs/drive.md, "Drive sweeps") compares its calibrations instead: per
calibration its fuel, busyness and worst shifts over every cycle it drove, each drive's row, and
``pareto.png``: fuel per 100 km against the worst dip ratio, one panel per cycle and one over all
of them, the non-dominated calibrations ringed and joined.

Runs that failed (an error or the time limit, not a shift) are counted and
listed, never plotted.  Every numeric axis says its unit (a varied parameter's from its
parameter set, docs/parameters.md); each figure has one legend, below its axes.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the backend)
import numpy as np  # noqa: E402

from ...errors import UsageError  # noqa: E402
from ..logs.figures import figure_legend  # noqa: E402
from .sweep import (DIP_LIMIT, DRIVEN, PARETO_QUALITY, axis_unit, bad_shifts, calibration_groups,  # noqa: E402
                    pareto, read_results, strategy_groups)

__all__ = ["make_report", "report_figures", "METRICS"]

#: (column or "clutch_energy_j", axis label with its unit) of the distribution panels
METRICS = (
    ("torque_phase_dip_ratio", "torque-phase dip ratio  min a / a_post (-)"),
    ("overshoot_ratio", "speed-phase overshoot ratio  max a / a_post (-)"),
    ("shift_time_s", "shift time  t_lock − t_cmd (s)"),
    ("clutch_energy_j", "clutch energy, both clutches (kJ)"),
)


def _metric(table, name):
    if name == "clutch_energy_j":
        return (np.asarray(table["clutch_energy_1_j"], float) + np.asarray(table["clutch_energy_2_j"], float)) / 1e3
    return np.asarray(table[name], float)


def _distributions(table, strategy, names):
    fig, axes = plt.subplots(2, 2, figsize=(10, 8), layout="constrained")
    for ax, (name, label) in zip(axes.flat, METRICS):
        values = _metric(table, name)
        data = [values[(strategy == s) & np.isfinite(values)] for s in names]
        shown = [i for i, d in enumerate(data) if d.size]
        if shown:
            parts = ax.violinplot([data[i] for i in shown], positions=shown, showmedians=True, showextrema=True)
            for body in parts["bodies"]:
                body.set_alpha(0.35)
            ax.boxplot([data[i] for i in shown], positions=shown, widths=0.12, showfliers=False)
        ax.set_xticks(range(len(names)), [f"{s}\n(n = {d.size})" for s, d in zip(names, data)])
        ax.set(xlabel="strategy", ylabel=label)
        if name == "torque_phase_dip_ratio":
            ax.axhline(DIP_LIMIT, color="tab:red", lw=1, ls="--", label=f"bad shift: dip ratio below {DIP_LIMIT}")
        ax.grid(alpha=0.3)
    fig.suptitle("Shift quality per strategy (complete shifts)")
    figure_legend(fig)
    return fig


def _trend(x, y, listed):
    """(x, median of y) per value of a listed axis, or per equal-width bin of a drawn one (>= 3 points a bin)."""
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if listed:
        xs = np.unique(x)
        return xs, np.array([np.median(y[x == v]) for v in xs])
    if x.size < 6:
        return np.array([]), np.array([])
    edges = np.linspace(x.min(), x.max(), min(10, x.size // 3) + 1)
    which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, edges.size - 2)
    centres, medians = [], []
    for b in range(edges.size - 1):
        if np.count_nonzero(which == b) >= 3:
            centres.append(0.5 * (edges[b] + edges[b + 1]))
            medians.append(np.median(y[which == b]))
    return np.array(centres), np.array(medians)


def _against(table, strategy, names, axis):
    raw = table[axis]
    listed = not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw)
    if listed:   # text or true/false: the values in order of appearance, at 0, 1, 2, ...
        labels = list(dict.fromkeys(raw))
        x = np.array([labels.index(v) for v in raw], float)
    else:
        labels, x = None, np.asarray(raw, float)
        listed = np.unique(x).size <= 12   # a listed number axis: the median at each value
    fig, axes = plt.subplots(2, 2, figsize=(10, 8), layout="constrained")
    jitter = (np.random.default_rng(0).random(x.size) - 0.5) * 0.2 if labels is not None else 0.0
    for ax, (name, label) in zip(axes.flat, METRICS):
        y = _metric(table, name)
        for k, s in enumerate(names):
            sel = strategy == s
            colour = f"C{k}"
            ax.scatter((x + jitter)[sel], y[sel], s=8, alpha=0.45, color=colour, label=s)
            tx, ty = _trend(x[sel], y[sel], listed)
            if tx.size:
                ax.plot(tx, ty, color=colour, lw=2)
        if labels is not None:   # its values name the ticks: no unit
            ax.set_xticks(range(len(labels)), [str(v) for v in labels])
            ax.set_xlabel(axis)
        else:
            ax.set_xlabel(f"{axis} ({axis_unit(axis) or '-'})")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Shift quality against {axis}")
    figure_legend(fig, title="strategy (lines: medians)")
    return fig


def _shares(groups):
    names = list(groups)
    share = np.array([_nan(groups[s]["bad_share"]) for s in names])
    low = np.array([_nan(groups[s]["bad_ci95"][0]) for s in names])
    high = np.array([_nan(groups[s]["bad_ci95"][1]) for s in names])
    fig, ax = plt.subplots(figsize=(7, 4.5), layout="constrained")
    x = np.arange(len(names))
    ax.bar(x, share, color=[f"C{k}" for k in range(len(names))], alpha=0.7)
    ax.errorbar(x, share, yerr=[share - low, high - share], fmt="none", color="black", capsize=6)
    for k, s in enumerate(names):
        g = groups[s]
        ax.annotate(f"{g['bad']} / {g['shifts']}\n(dip {g['bad_dip']}, no lock {g['bad_no_lock']}, "
                    f"abort {g['bad_abort']})", (k, _nan(high[k]) if math.isfinite(high[k]) else 0), ha="center",
                    va="bottom", fontsize=8, xytext=(0, 4), textcoords="offset points")
    ax.set_xticks(x, names)
    ax.set_xlabel("strategy")
    ax.set_ylim(0, 1.15)
    ax.set_ylabel("share of bad shifts, Wilson 95 % interval (-)")
    ax.set_title(f"Bad shifts: dip ratio < {DIP_LIMIT}, no lock or supervisor abort")
    ax.grid(axis="y", alpha=0.3)
    return fig


def _nan(value):
    return math.nan if value is None else value


def _fmt(value, spec=".3f"):
    return "–" if value is None or not math.isfinite(value) else format(value, spec)


def _strategies(table, meta):
    """Each run's strategy (the base run's where the sweep does not vary it) and the strategies in order."""
    runs = len(table["run"])
    strategy = np.array(table["scenario.strategy"] if "scenario.strategy" in table
                        else [meta["base_strategy"]] * runs, dtype=object)
    return strategy, list(dict.fromkeys(strategy.tolist()))


def _varied(meta):
    """(axis, PNG name) of each varied axis but the strategy (the figures compare strategies)."""
    return [(axis, f"vs-{axis.replace('.', '-')}.png") for axis in meta["axes"] if axis != "scenario.strategy"]


def _label(calibration: dict) -> str:
    """A calibration as text: its varied keys (table prefix dropped) and values."""
    return ", ".join(f"{k.partition('.')[2]} {_cell(v)}" for k, v in calibration.items()) or "base"


def _pareto_panel(ax, fuel, quality, labels, title):
    """Fuel against the worst dip, every point numbered by its calibration, the non-dominated ones ringed and
    joined in order of fuel."""
    fuel, quality = np.asarray(fuel, float), np.asarray(quality, float)
    ax.scatter(fuel, quality, s=30, color="tab:blue", label="calibration (its number in the report)")
    for x, y, text in zip(fuel, quality, labels):
        if math.isfinite(x) and math.isfinite(y):
            ax.annotate(text, (x, y), xytext=(4, 4), textcoords="offset points", fontsize=8)
    unjudged = np.isfinite(fuel) & ~np.isfinite(quality)
    if unjudged.any():   # at their fuel along the bottom: no worst dip to place them by
        ax.scatter(fuel[unjudged], np.full(unjudged.sum(), 0.03), marker="v", color="tab:gray",
                   transform=ax.get_xaxis_transform(), label="no judged upshift (at its fuel)")
        for x, text in zip(fuel[unjudged], np.asarray(labels, dtype=object)[unjudged]):
            ax.annotate(text, (x, 0.03), xycoords=ax.get_xaxis_transform(), xytext=(4, 4),
                        textcoords="offset points", fontsize=8, color="tab:gray")
        ax.set_xlim(*_padded(fuel[np.isfinite(fuel)]))
    front = sorted(pareto(fuel, quality), key=lambda i: fuel[i])
    if front:
        ax.plot(fuel[front], quality[front], color="tab:red", lw=1, drawstyle="steps-post")
        ax.scatter(fuel[front], quality[front], s=120, facecolors="none", edgecolors="tab:red", lw=1.5,
                   label="non-dominated (Pareto set)")
    ax.set(title=title, xlabel="fuel (L/100 km)", ylabel="worst dip ratio, higher is better (-)")
    ax.grid(alpha=0.3)


def _padded(x):
    """Axis limits holding every value of ``x`` with a margin (a tenth of their spread, or of their size)."""
    low, high = float(np.min(x)), float(np.max(x))
    pad = 0.1 * (high - low) or 0.05 * abs(high) or 1.0
    return low - pad, high + pad


def _drive_figures(table, meta) -> dict:
    groups = calibration_groups(table, meta["axes"])
    key = [tuple(table[a][i] for a in meta["axes"] if a not in DRIVEN) for i in range(len(table["run"]))]
    number = {tuple(g["calibration"].values()): str(k) for k, g in enumerate(groups)}
    cycles = list(dict.fromkeys(n for n, status in zip(table["cycle_name"], table["status"]) if status == "complete"))
    panels = len(cycles) + 1
    cols = min(3, panels)
    fig, axes = plt.subplots(-(-panels // cols), cols, figsize=(4.6 * cols, 4.2 * -(-panels // cols)),
                             layout="constrained", squeeze=False)
    _pareto_panel(axes.flat[0], [g["fuel_l_per_100km"] for g in groups], [g[PARETO_QUALITY] for g in groups],
                  [str(k) for k in range(len(groups))], "all cycles (fuel: over their distance)")
    for ax, name in zip(axes.flat[1:], cycles):
        rows = [i for i, n in enumerate(table["cycle_name"]) if n == name and table["status"][i] == "complete"]
        _pareto_panel(ax, [table["fuel_l_per_100km"][i] for i in rows], [table[PARETO_QUALITY][i] for i in rows],
                      [number[key[i]] for i in rows], name)
    for ax in axes.flat[panels:]:
        ax.set_visible(False)
    fig.suptitle("Fuel against shift quality per calibration")
    figure_legend(fig)
    return {"pareto.png": fig}


def report_figures(table, meta) -> dict:
    """{PNG name: Figure} of a results table with runs (``meta``: its ``sweep.json``); the caller closes them."""
    if meta.get("drive"):
        return _drive_figures(table, meta)
    strategy, names = _strategies(table, meta)
    figures = {"distributions.png": _distributions(table, strategy, names),
               "bad-shares.png": _shares(strategy_groups(table, meta["base_strategy"]))}
    for axis, png in _varied(meta):
        figures[png] = _against(table, strategy, names, axis)
    return figures


def make_report(out) -> Path:
    """Write ``out/report.md`` and its PNGs (``out/report/``); returns the report's path."""
    out = Path(out)
    if not (out / "sweep.json").is_file():
        raise UsageError(f"{out}: not a sweep directory (no sweep.json; run shiftbench sweep SPEC --out {out})")
    meta = json.loads((out / "sweep.json").read_text())
    table = read_results(out)
    folder = out / "report"
    folder.mkdir(exist_ok=True)
    if len(table["run"]):
        for png, fig in report_figures(table, meta).items():
            fig.savefig(folder / png, dpi=110)
            plt.close(fig)
    lines = (_drive_lines if meta.get("drive") else _shift_lines)(meta, table)
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report


def _shift_lines(meta, table) -> list:
    """``report.md``'s lines of a sweep of one shift: per strategy, its distributions, its bad shares, against each
    varied axis, the failed runs and the worst shifts."""
    runs = len(table["run"])
    strategy, names = _strategies(table, meta)
    groups = strategy_groups(table, meta["base_strategy"])
    bad = bad_shifts(table)
    lines = [f"# Sweep `{meta['name']}`", "",
             f"SPEC `{meta['spec']}` (sha256 {meta['digest'][:12]}…): {runs} of {meta['runs']} runs done — "
             f"{table['status'].count('complete')} complete shifts, {table['status'].count('incomplete')} "
             f"without a complete shift, {table['status'].count('failed')} failed.", ""]
    if not runs:
        lines.append("No run has finished yet.")
    else:
        lines += ["A shift is **bad** when its torque-phase dip ratio is below "
                  f"{DIP_LIMIT}, its on-coming clutch never locks for good within the run, or the TCU's "
                  "shift supervisor aborts it (`ShiftPhase` FAULT, `ShiftTimeout`). Shares are over the runs "
                  "that produced a shift (failed runs excluded), with the Wilson 95 % interval.", "",
                  "| strategy | shifts | bad (dip / no lock / abort) | bad share [95 % CI] | dip ratio p5 / p50 / p95 "
                  "| overshoot p50 | shift time p50 (s) | clutch energy p50 (kJ) |",
                  "|---|---|---|---|---|---|---|---|"]
        energy = _metric(table, "clutch_energy_j")
        for s in names:
            g, m = groups[s], groups[s]["metrics"]
            e = energy[(strategy == s) & np.isfinite(energy)]
            dip = m["torque_phase_dip_ratio"]
            lines.append(f"| {s} | {g['shifts']} | {g['bad']} ({g['bad_dip']} / {g['bad_no_lock']} / "
                         f"{g['bad_abort']}) | {_fmt(g['bad_share'])} [{_fmt(g['bad_ci95'][0])}, "
                         f"{_fmt(g['bad_ci95'][1])}] | {_fmt(dip.get('p5'))} / {_fmt(dip.get('p50'))} / "
                         f"{_fmt(dip.get('p95'))} | {_fmt(m['overshoot_ratio'].get('p50'))} | "
                         f"{_fmt(m['shift_time_s'].get('p50'))} | {_fmt(float(np.median(e)) if e.size else None, '.2f')} |")
        lines += ["", "## Distributions per strategy", "", "![distributions](report/distributions.png)", "",
                  "## Share of bad shifts", "", "![bad shifts](report/bad-shares.png)", ""]
        for axis, png in _varied(meta):
            lines += [f"## Against `{axis}`", "", f"![against {axis}](report/{png})", ""]
        failed = [i for i in range(runs) if table["status"][i] == "failed"]
        if failed:
            lines += ["## Failed runs", "", "| run | error |", "|---|---|"]
            lines += [f"| {table['run'][i]} | {table['reason'][i]} |" for i in failed[:20]]
            if len(failed) > 20:
                lines.append(f"| … | {len(failed) - 20} more in the results table |")
            lines.append("")
        worst = sorted((i for i in range(runs) if bad[i]), key=lambda i: _nan(table["torque_phase_dip_ratio"][i]))
        if worst:
            lines += ["## Worst shifts", "", "| run | " + " | ".join(meta["axes"]) + " | why | dip ratio |",
                      "|---|" + "---|" * (len(meta["axes"]) + 2)]
            for i in worst[:10]:
                values = " | ".join(_cell(table[a][i]) for a in meta["axes"])
                lines.append(f"| {table['run'][i]} | {values} | {bad[i]} | "
                             f"{_fmt(table['torque_phase_dip_ratio'][i])} |")
            lines.append("")
    return lines


def _drive_lines(meta, table) -> list:
    """``report.md``'s lines of a drive sweep: its calibrations compared, the Pareto set, each drive's row."""
    runs = len(table["run"])
    lines = [f"# Drive sweep `{meta['name']}`", "",
             f"SPEC `{meta['spec']}` (sha256 {meta['digest'][:12]}…): {runs} of {meta['runs']} drives done, "
             f"{table['status'].count('failed')} failed.", ""]
    if not runs:
        lines.append("No drive has finished yet.")
    else:
        groups = calibration_groups(table, meta["axes"])
        lines += ["Per calibration, over every cycle it drove: fuel over their whole distance, shifts per km, "
                  "hunting (a shift undone within 3 s), the worst torque-phase dip ratio of the judged power-on "
                  "upshifts (higher is better) and the worst synchronisation error of the downshifts, the time "
                  "outside the trace's legal band, aborted shifts and cycles in a safe state. **Pareto**: no "
                  "other calibration burns less fuel at a worst dip at least as good (or as little at a better "
                  "one); a calibration without a judged upshift is in no set.", "",
                  "| # | calibration | drives | km | fuel L/100 km | shifts per km | hunting | worst dip | "
                  "worst sync (rpm) | outside band (s) | aborts | safe-state cycles | Pareto |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for k, g in enumerate(groups):
            lines.append(f"| {k} | {_label(g['calibration'])} | {g['drives']} | {_fmt(g['distance_km'], '.2f')} | "
                         f"{_fmt(g['fuel_l_per_100km'], '.2f')} | {_fmt(g['shifts_per_km'], '.1f')} | {g['hunting']} | "
                         f"{_fmt(g['worst_dip'])} | {_fmt(g['worst_sync_error_rpm'], '.0f')} | "
                         f"{_fmt(g['outside_s'], '.2f')} | {g['aborted']} | {g['safe_state_cycles']} | "
                         f"{'yes' if g['pareto'] else ''} |")
        lines += ["", "## Fuel against shift quality", "", "![pareto](report/pareto.png)", "", "## Every drive", "",
                  "| run | " + " | ".join(meta["axes"]) + " | km | fuel L/100 km | shifts | per km | hunting | "
                  "worst dip | worst sync (rpm) | outside band (s) | aborts | safe-state cycles | status |",
                  "|---|" + "---|" * (len(meta["axes"]) + 11)]
        for i in range(runs):
            values = " | ".join(_cell(table[a][i]) for a in meta["axes"])
            lines.append(f"| {table['run'][i]} | {values} | {_fmt(table['distance_km'][i], '.2f')} | "
                         f"{_fmt(table['fuel_l_per_100km'][i], '.2f')} | {table['shifts'][i]} | "
                         f"{_fmt(table['shifts_per_km'][i], '.1f')} | {table['hunting'][i]} | "
                         f"{_fmt(table['worst_dip'][i])} | {_fmt(table['worst_sync_error_rpm'][i], '.0f')} | "
                         f"{_fmt(table['outside_s'][i], '.2f')} | {table['aborted'][i]} | "
                         f"{table['safe_state_cycles'][i]} | {table['status'][i]} {table['reason'][i]} |")
        lines.append("")
    return lines


def _cell(value):
    return f"{value:.4g}" if isinstance(value, float) else str(value)
