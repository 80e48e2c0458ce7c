"""The figures of a drive (docs/drive.md): the trace against the cycle with the gear below it, the engine's
operating points on its brake-specific fuel consumption map, the shift quality of each shift type, and a detail
page of each type's worst shift.

Plain functions of a :class:`~.drive.DriveResult` (and its shifts) onto matplotlib Figures (no pyplot state:
nothing stays open); :func:`write_drive_figures` saves them as PNG.  A worst shift's page is the shift matrix's
page (:func:`~.shift_matrix.shift_page`: speeds, pressures, torques, the torque request and its acknowledgement)
on its window of the drive's CAN log.
"""
from __future__ import annotations

import os

import numpy as np
from matplotlib.figure import Figure

from .cycles import tolerance_band
from .drive import WORST

__all__ = ["trace_figure", "operating_points_figure", "shift_quality_figure", "worst_shift_page", "page_name",
           "write_drive_figures", "FIGURES"]

RPM = 30.0 / np.pi   # rpm per rad/s
#: the BSFC contours drawn, g/kWh
BSFC_LEVELS = (240, 250, 260, 280, 300, 350, 400, 500, 700)


def trace_figure(result) -> Figure:
    """The car's speed against the cycle and its legal band (km/h), and the TCU's gear, over time."""
    fig = Figure(figsize=(10, 5.5), layout="constrained")
    speed, gear = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    lower, upper = tolerance_band(result.cycle, result.t)
    speed.fill_between(result.t, lower * 3.6, upper * 3.6, color="0.85", label="legal band (GTR 15)")
    speed.plot(result.t, result.cycle.speed_at(result.t) * 3.6, color="0.3", lw=0.8, label=f"cycle {result.cycle.name}")
    speed.plot(result.t, result.v * 3.6, color="C0", lw=1.0, label="car")
    speed.set_ylabel("speed (km/h)")
    speed.legend(loc="upper left", fontsize=8)
    gear.step(result.t, result.gear, where="post", color="C1", lw=1.0)
    gear.set_ylabel("gear")
    gear.set_xlabel("time (s)")
    gear.set_yticks(range(1, int(result.gear.max()) + 1))
    return fig


def operating_points_figure(result, engine) -> Figure:
    """Engine speed and torque of every truth sample (fired: torque above the friction floor) on the engine's
    BSFC map (g/kWh, from its Willans line: docs/engine.md) under its full-load curve."""
    fig = Figure(figsize=(8, 5.5), layout="constrained")
    ax = fig.subplots()
    w_full = np.linspace(engine.idle_speed * 0.8, engine.speed_max, 80) / RPM
    full = np.array([engine.full_load(w) for w in w_full])
    W, T = np.meshgrid(w_full, np.linspace(5.0, full.max(), 60))
    bsfc = np.vectorize(lambda t, w: engine.fuel_rate(t, w) / (t * w) * 3.6e9)(T, W)   # kg/J -> g/kWh
    bsfc[T > np.interp(W, w_full, full)] = np.nan
    contours = ax.contour(W * RPM, T, bsfc, levels=BSFC_LEVELS, colors="0.5", linewidths=0.7)
    ax.clabel(contours, fmt="%d", fontsize=7)
    ax.plot(w_full * RPM, full, color="k", lw=1.2, label="full load")
    w_e, T_e = result.truth["w_e"], result.truth["T_e"]
    fired = T_e > 0.0
    ax.scatter(w_e[fired] * RPM, T_e[fired], s=1, alpha=0.15, color="C0", rasterized=True,
               label=f"operating points ({fired.mean():.0%} of the drive fired)")
    ax.set_xlabel("engine speed (rpm)")
    ax.set_ylabel("engine torque (N m)")
    ax.set_title("operating points on the BSFC map (g/kWh)")
    ax.legend(loc="lower right", fontsize=8)
    return fig


def shift_quality_figure(shifts) -> Figure:
    """Per shift type, the histogram of the metric its worst shift is judged by (:data:`.drive.WORST`)."""
    kinds = [k for k in WORST if any(s["type"] == k for s in shifts)] or list(WORST)[:1]
    fig = Figure(figsize=(4 * len(kinds), 3.5), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(kinds)))
    for ax, kind in zip(axes, kinds):
        metric = WORST[kind][0]
        values = [s[metric] for s in shifts if s["type"] == kind and s.get(metric) is not None
                  and np.isfinite(s[metric])]
        ax.hist(values, bins=max(5, min(30, len(values))), color="C2")
        ax.set_title(f"{kind}: {len(values)} shifts", fontsize=9)
        ax.set_xlabel(metric)
        ax.set_ylabel("shifts")
    return fig


def worst_shift_page(decoded, kind: str, worst: dict, cycle: str = ""):
    """The detail page of the worst shift of type ``kind`` (an entry of the report's ``worst_shift``): the shift
    matrix's page on the entry's ``window`` of the drive's decoded log ``decoded``."""
    from .shift_matrix import shift_page
    metric = WORST[kind][0]
    title = (f"{cycle + ': ' if cycle else ''}worst {kind} {worst['from']}-{worst['to']} at {worst['t_cmd']:.2f} s, "
             f"{metric} {worst[metric]:.3f}")
    return shift_page(decoded, title, tuple(worst["window"]))


def page_name(kind: str) -> str:
    """The file name of the worst ``kind`` shift's page."""
    return f"worst-{kind}.png"


#: file name -> what it shows, in the order written (then a worst shift's page per shift type: :func:`page_name`)
FIGURES = {"trace.png": "speed against the cycle and its band, the gear",
           "operating-points.png": "engine operating points on the BSFC map",
           "shift-quality.png": "shift quality per shift type"}


def write_drive_figures(result, shifts, folder, worst=None) -> list:
    """Write :data:`FIGURES` of a drive into ``folder`` (made if missing) and, given the report's ``worst_shift``
    (``worst``) and a drive with a log, each type's worst shift's page (:func:`page_name`, in :data:`.drive.WORST`'s
    order); returns their paths."""
    from matplotlib import pyplot
    os.makedirs(folder, exist_ok=True)
    figures = (trace_figure(result), operating_points_figure(result, result.setup.engine),
               shift_quality_figure(shifts))
    paths = []
    for name, fig in zip(FIGURES, figures):
        path = os.path.join(folder, name)
        fig.savefig(path, dpi=110)
        paths.append(path)
    if worst and result.log is not None:
        from ..logs.reading import read_log
        decoded = read_log(result.log)   # once: each page is a window of it
        for kind in (k for k in WORST if k in worst):
            fig = worst_shift_page(decoded, kind, worst[kind], result.cycle.name)
            path = os.path.join(folder, page_name(kind))
            fig.savefig(path, dpi=90)
            pyplot.close(fig)   # signal_figure's figure is pyplot's
            paths.append(path)
    return paths
