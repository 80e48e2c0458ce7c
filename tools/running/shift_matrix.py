"""The shift matrix: every single-step shift of a gearbox, up and down, x pedal x fill-time error x every
strategy that applies, in lockstep or in real time, against the shift bounds; a table (Markdown and CSV) and one
figure page per shift type.

A run is :func:`.simulation.simulate` of a scenario (in real time: the same scenario on ``shiftbench bench
--mode realtime``, :func:`_realtime`) (``gearbox``, ``shift``, ``pedal``, ``fill_time_error``,
``strategy``; the start speed by :func:`start_speed`), stopped once its shift is measured (in lockstep).  The strategy applies
to the power-on upshift only (``--strategy``: hybrid, scheme1, scheme2); every other type runs the TCU's one
strategy of the type ([shift types](shift-types.md)), so it is run once per pedal and fill case.  With a
``torque_cut`` the power-on upshifts are run again with the TCU's torque intervention on
(``Calibration.torque_cut``): the table of clutch energy and shift time with and without.  Bounds
(:data:`BOUNDS`): the shift completes; flare <= 200 rpm; tie-up (:func:`~..logs.metrics.tie_up_s`) <= 50 ms;
dip ratio >= 0.7 in power-on upshifts; sync error <= 50 rpm in downshifts.
"""
from __future__ import annotations

import csv
import dataclasses
import math
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from ...errors import ParameterError
from ...gearbox import load_gearbox
from ...plant.params import PlantParams
from ...tcu.calibration import Calibration
from ...tcu.strategies import STRATEGIES
from ..logs.metrics import tie_up_s
from .scenario import load_setup
from .simulation import simulate

__all__ = ["MatrixRun", "matrix_runs", "start_speed", "run_matrix", "check_row", "shift_page", "page_title", "PEDALS",
           "FILL_ERRORS", "BOUNDS", "COLUMNS", "PAGE_SIGNALS"]

PEDALS = (0.0, 0.3, 0.8)
FILL_ERRORS = (-0.1, 0.0, 0.1)
#: the shift bounds: flare rpm, tie-up s, dip ratio of power-on upshifts, sync error rpm of downshifts
BOUNDS = {"flare_rpm": 200.0, "tie_up_s": 0.05, "dip": 0.7, "sync_rpm": 50.0}
#: s a run lasts at most (the request at 0.5 s; the slowest shift, 2-1 at pedal 0.3, locks 1.9 s later)
DURATION = 3.5
#: input speed (rpm) at the start: before an upshift, a power-on downshift, a coast downshift
START_RPM = {"up": 2500.0, "power-on-down": 2000.0, "coast-down": 1500.0}
P_HOLD = Calibration().P_hold   # kPa, Table 4.1's holding pressure: an element's capacity there is its 100 %
#: the table's columns after the run's own (shift, type, pedal, fill-time error, strategy, torque cut)
COLUMNS = ("complete", "shift_time_s", "engine_flare_rpm", "tie_up_s", "torque_phase_dip_ratio", "sync_error_rpm",
           "torque_hole_ratio", "engagement_shock_ratio", "peak_jerk", "energy_off_j", "energy_on_j", "verdict")


@dataclasses.dataclass(frozen=True)
class MatrixRun:
    shift: str                 # FROM-TO
    pedal: float
    fill_time_error: float     # s
    strategy: str              # of a power-on upshift; "" where the type has one strategy
    torque_cut: float = 0.0    # the TCU's torque intervention (0: off)

    @property
    def up(self) -> bool:
        start, target = (int(g) for g in self.shift.split("-"))
        return target > start


def single_steps(gearbox) -> list[str]:
    """Every single-step shift of ``gearbox``: the upshifts first, then the downshifts."""
    return [f"{g}-{g + 1}" for g in range(1, gearbox.top)] + [f"{g + 1}-{g}" for g in range(1, gearbox.top)]


def matrix_runs(gearbox, pedals=PEDALS, fill_errors=FILL_ERRORS, shifts=None, torque_cut=0.0) -> list[MatrixRun]:
    """The runs of the matrix, in table order (``shifts``: FROM-TO of a subset; default every single step)."""
    chosen = shifts or single_steps(gearbox)
    every = set(single_steps(gearbox))
    wrong = [s for s in chosen if s not in every]
    if wrong:
        raise ParameterError(f"shift {wrong[0]} is not a single-step shift of gearbox {gearbox.name!r} "
                             f"({', '.join(single_steps(gearbox))})")
    runs = []
    for shift in chosen:
        for pedal in pedals:
            for e in fill_errors:
                up = MatrixRun(shift, pedal, e, "").up
                strategies = STRATEGIES if up and pedal > 0 else ("",)
                for strategy in strategies:
                    runs.append(MatrixRun(shift, pedal, e, strategy))
                    if torque_cut and up and pedal > 0:
                        runs.append(MatrixRun(shift, pedal, e, strategy, torque_cut))
    return runs


def start_speed(gearbox, shift: str, pedal: float, plant: PlantParams | None = None) -> float:
    """Vehicle speed (m/s, to 0.01) of a shift's start: the input at :data:`START_RPM` in the start gear."""
    start, target = (int(g) for g in shift.split("-"))
    rpm = START_RPM["up" if target > start else "power-on-down" if pedal > 0 else "coast-down"]
    h_f = (plant or PlantParams()).h_f
    return round(rpm / (60 / (2 * math.pi)) * gearbox.ratio(start) * gearbox.final_drive * h_f, 2)


def run_setup(gearbox_name: str, run: MatrixRun, duration: float = DURATION):
    """The :class:`~.scenario.Setup` of one run."""
    gearbox = load_gearbox(gearbox_name)
    calibration = Calibration().replace(torque_cut=run.torque_cut) if run.torque_cut else None
    return load_setup(gearbox=gearbox_name, shift=run.shift, pedal=run.pedal, fill_time_error=run.fill_time_error,
                      strategy=run.strategy or None, speed=start_speed(gearbox, run.shift, run.pedal),
                      duration=duration, calibration=calibration)


def check_row(row) -> str:
    """'ok', or the bounds the row misses (semicolon-separated)."""
    if not row["complete"]:
        return f"incomplete: {row['reason']}"
    missed = []
    if row["engine_flare_rpm"] > BOUNDS["flare_rpm"]:
        missed.append(f"flare {row['engine_flare_rpm']:.0f} rpm")
    if row["tie_up_s"] > BOUNDS["tie_up_s"]:
        missed.append(f"tie-up {row['tie_up_s'] * 1e3:.0f} ms")
    if row["type"] == "power-on-up" and row["torque_phase_dip_ratio"] < BOUNDS["dip"]:
        missed.append(f"dip {row['torque_phase_dip_ratio']:.2f}")
    if row["type"].endswith("down") and row["sync_error_rpm"] > BOUNDS["sync_rpm"]:
        missed.append(f"sync error {row['sync_error_rpm']:.0f} rpm")
    return "; ".join(missed) or "ok"


#: modes a run can take: simulate's lockstep in this process, or a real-time bench of processes over the hub
MODES = ("lockstep", "realtime")
_MISSES = re.compile(r"^(?:plant|tcu): \d+ cycles, .*? (\d+) deadline misses", re.M)


def _realtime(gearbox_name: str, run: MatrixRun, setup, log, duration: float):
    """The run as ``shiftbench bench --mode realtime`` (plant, TCU and engine controller as processes over a hub on
    127.0.0.1, each on its own clock): (truth, the metrics of its shift, the cycles plant and TCU missed)."""
    from ..logs.analysis import shift_rows
    from ..logs.reading import read_log
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(log) if log is not None else Path(tmp) / "run.blf"
        argv = ["bench", "--mode", "realtime", "--log", str(path), "--duration", f"{duration:g}",
                "--gearbox", gearbox_name, "--shift", run.shift, "--pedal", f"{run.pedal:g}",
                "--speed", f"{setup.scenario.speed:g}", "--fill-time-error", f"{run.fill_time_error:g}"]
        argv += ["--strategy", run.strategy] if run.strategy else []
        proc = subprocess.run([sys.executable, "-m", "shiftbench.tools.cli", *argv], capture_output=True, text=True,
                              timeout=120 + 10 * duration)
        said = [line for line in proc.stderr.splitlines() if line.startswith("shiftbench bench: error: ")]
        if said or not path.exists():
            raise ParameterError(said[-1] if said else f"the real-time bench wrote no log (exit {proc.returncode})")
        decoded = read_log(path)
        row = shift_rows(decoded, str(path))[0]
        return decoded.truth, row, sum(int(n) for n in _MISSES.findall(proc.stdout))


def measure(gearbox_name: str, run: MatrixRun, log=None, duration: float = DURATION, mode: str = "lockstep") -> dict:
    """One run's row: its parameters, the metrics of docs/metrics.md, the tie-up, the verdict.

    ``mode`` 'realtime': the run on a real-time bench of processes (:func:`_realtime`; the row's
    ``missed_cycles`` says how many cycles plant and TCU missed on this machine).  A run the plant cannot
    start (no quasi-steady state at its start speed) is a row with the reason: the matrix goes on."""
    # the type the request asks for (the TCU picks it by the engine torque: pedal 0 is coast), until the
    # metrics say which it was
    asked = ("power-on" if run.pedal > 0 else "coast") + ("-up" if run.up else "-down")
    row = {"shift": run.shift, "type": asked, "pedal": run.pedal, "fill_time_error": run.fill_time_error,
           "strategy": run.strategy, "torque_cut": run.torque_cut}
    try:
        setup = run_setup(gearbox_name, run, duration)
        if mode == "realtime":
            truth, m, row["missed_cycles"] = _realtime(gearbox_name, run, setup, log, duration)
        else:
            result = simulate(setup, log=log, stop_after_shift=True)
            truth, m = result.truth, result.metrics
    except ParameterError as exc:
        row.update(complete=False, reason=str(exc))
        row["verdict"] = check_row(row)
        return row
    row.update(type=m.get("shift_type", asked), complete=m["complete"], reason=m.get("reason", ""))
    if m["complete"]:
        gearbox = setup.plant_gearbox()
        low = min(setup.scenario.gears)
        capacity = [P_HOLD * gearbox.element(n).A * gearbox.element(n).mu_static for n in gearbox.pair(low)]
        down = m["shift_type"].endswith("down")
        row.update({k: m[k] for k in COLUMNS if k in m})
        row.update(tie_up_s=tie_up_s(truth, m, capacity),
                   energy_off_j=m["clutch_energy_2_j" if down else "clutch_energy_1_j"],
                   energy_on_j=m["clutch_energy_1_j" if down else "clutch_energy_2_j"])
    row["verdict"] = check_row(row)
    return row


def _cell(value):
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return "" if value is None else str(value)
    return f"{value:.3g}" if isinstance(value, float) and abs(value) < 100 else f"{value:.0f}"


def _markdown_table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(r.get(k)) for k in header) + " |" for r in rows]
    return lines


#: the signals of a shift type's figure page: speeds, pressures, torques, the torque request and its answer
PAGE_SIGNALS = ("TruthSpeeds1.w_e", "TruthSpeeds1.w_1", "TruthPressures.P_c1", "TruthPressures.P_c2",
                "TruthClutchTorques.T_e", "TruthClutchTorques.T_c1", "TruthClutchTorques.T_c2",
                "TcuTorqueRequest.RequestedTorque", "EcmTorqueStatus.DriverDemandTorque",
                "TcuTorqueRequest.RequestType", "TcuTorqueRequest.RequestCounter", "EcmTorqueStatus.InterventionState",
                "EcmTorqueStatus.AckCounter")


def run_matrix(out, gearbox_name: str = "six-speed", pedals=PEDALS, fill_errors=FILL_ERRORS, shifts=None,
               torque_cut: float = 0.0, say=print, figures: bool = True, mode: str = "lockstep") -> list[dict]:
    """Run the matrix; write ``out``/matrix.csv, matrix.md and (``figures``) one page per shift type,
    ``out``/<type>.png from the log of its representative run (fill-time error 0 or the smallest, the hybrid, the
    largest pedal of the type, the torque intervention where it ran; the log in ``out``/logs/).  Returns the rows."""
    gearbox = load_gearbox(gearbox_name)
    runs = matrix_runs(gearbox, pedals, fill_errors, shifts, torque_cut)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for n, run in enumerate(runs, 1):
        rows.append(measure(gearbox_name, run, mode=mode))
        say(f"matrix: {n}/{len(runs)} {run.shift} pedal {run.pedal:g} e {run.fill_time_error:+g}"
            f"{' ' + run.strategy if run.strategy else ''}{f' cut {run.torque_cut:g}' if run.torque_cut else ''}: "
            f"{rows[-1]['verdict']}")
    keys = ("shift", "type", "pedal", "fill_time_error", "strategy", "torque_cut") + COLUMNS + (
        ("missed_cycles",) if mode == "realtime" else ())
    partial = out / "matrix.partial.csv"
    with open(partial, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    os.replace(partial, out / "matrix.csv")
    ok = sum(r["verdict"] == "ok" for r in rows)
    text = [f"# Shift matrix: {gearbox.name}", "",
            f"{len(rows)} runs {'in lockstep' if mode == 'lockstep' else 'in real time, each a bench of processes'}, "
            f"{ok} within every bound (flare <= {BOUNDS['flare_rpm']:g} rpm, tie-up <= "
            f"{BOUNDS['tie_up_s'] * 1e3:g} ms, dip >= {BOUNDS['dip']:g} in power-on upshifts, sync error <= "
            f"{BOUNDS['sync_rpm']:g} rpm in downshifts). Energies of the off-going and on-coming elements in J.", ""]
    text += _markdown_table(keys, rows)
    cut = [r for r in rows if r["torque_cut"]]
    if cut:
        text += ["", f"## Torque intervention on the power-on upshifts (cut {cut[0]['torque_cut']:g})", ""]
        pairs = []
        for r in cut:
            base = next(b for b in rows if not b["torque_cut"] and all(b[k] == r[k] for k in
                                                                        ("shift", "pedal", "fill_time_error", "strategy")))
            pairs.append({"shift": r["shift"], "pedal": r["pedal"], "fill_time_error": r["fill_time_error"],
                          "strategy": r["strategy"], "energy_on_j": base.get("energy_on_j"),
                          "energy_on_cut_j": r.get("energy_on_j"), "shift_time_s": base.get("shift_time_s"),
                          "shift_time_cut_s": r.get("shift_time_s")})
        text += _markdown_table(("shift", "pedal", "fill_time_error", "strategy", "energy_on_j", "energy_on_cut_j",
                                 "shift_time_s", "shift_time_cut_s"), pairs)
    if figures:
        text += ["", "## One page per shift type", ""]
        text += [f"![{kind}]({kind}.png)" for kind in figure_pages(gearbox_name, runs, rows, out, mode)]
    partial = out / "matrix.partial.md"
    partial.write_text("\n".join(text) + "\n", encoding="utf-8")
    os.replace(partial, out / "matrix.md")
    return rows


def shift_page(log, title: str, window: tuple | None = None):
    """The Figure of a shift's page: :data:`PAGE_SIGNALS` of ``log`` (a path, or a decoded log), over ``window``
    (t0, t1) s of simulated time (None: the whole log; a drive's worst shifts are windows of the drive's log), each
    element's pressure and torque labelled with its name and role in the shift (slot 1 is a downshift's
    on-coming)."""
    from ..logs.decode import Decoded
    from ..logs.figures import signal_figure
    from ..logs.reading import read_log
    decoded = log if isinstance(log, Decoded) else read_log(log)
    if window is not None:
        decoded = decoded.window(*window)
    return signal_figure(decoded, PAGE_SIGNALS, title=title)


def page_title(kind: str, run: MatrixRun) -> str:
    """The title of a matrix run's page."""
    return f"{kind} {run.shift}, pedal {run.pedal:g}, fill-time error {run.fill_time_error:+g} s"


def figure_pages(gearbox_name, runs, rows, out, mode: str = "lockstep") -> list[str]:
    """Draw each shift type's page (:func:`shift_page` of its representative run's log); the types drawn."""
    from ..logs.figures import plt
    (out / "logs").mkdir(exist_ok=True)
    drawn = []
    for kind in ("power-on-up", "power-on-down", "coast-up", "coast-down"):
        mine = [(run, row) for run, row in zip(runs, rows) if row["type"] == kind and row["complete"]
                and run.strategy in ("", "hybrid")]
        if not mine:
            continue
        # a run with the torque intervention, where there is one: its request and acknowledgement on the page
        run, _ = min(mine, key=lambda rr: (abs(rr[0].fill_time_error), -rr[0].pedal, -rr[0].torque_cut))
        log = out / "logs" / f"{kind}.blf"
        measure(gearbox_name, run, log=log, mode=mode)
        fig = shift_page(log, page_title(kind, run))
        fig.savefig(out / f"{kind}.png", dpi=90)
        plt.close(fig)
        drawn.append(kind)
    return drawn
