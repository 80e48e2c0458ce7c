"""shiftbench drive: a car follows a drive cycle in lockstep -- plant, engine controller and TCU with its shift
schedule over the in-process bus, the driver model on the pedal and the brake (docs/drive.md) -- or, with
--bench, on a bench of processes (shiftbench bench's: the hub, the TCU and the plant with its engine controller as
processes, the driver model in the bench's process; --mode realtime on the clock), reported from its log.

Prints the drive report (trace error against the legal band, shifts by type, shifts per km and hunting, clutch
energy per element, fuel, the worst shift of each type, aborts and safe states); ``--json`` prints it as JSON,
``--shifts-out`` writes one row per shift (CSV or Parquet by extension), ``--figures`` the drive's figures,
``--log`` the CAN log (readable whatever ends the run, Ctrl-C included). ``--adapt`` lets the TCU learn each
element's fill time and friction from the drive's shifts (``--adaptation FILE``: its memory, read at start and
written back at the end, as ``series`` and ``tcu`` do); the report ends with the memory per element either way.
``--fill-time-error E``: every element of the plant's gearbox fills E s later than the TCU believes. Exit code 0
when the drive stayed within the trace tolerance with no aborted shift and no safe state, 1 otherwise.
"""
from __future__ import annotations

import contextlib
import copy
import json
import sys

from ..running.runargs import (add_adaptation_argument, adaptation_from_args, add_bench_arguments, add_setup_arguments,
                               prepare_run)

#: the Scenario options a drive takes (the rest -- speed, shift, pedal, duration -- come from the cycle); its
#: fill-time error is every element's (:func:`~..running.scenario.every_element_late`)
DRIVE_OPTIONS = ("sensors", "strategy", "quality", "estimator", "nn_weights", "loop_time", "truth", "torque_sensor",
                 "gearbox", "mass", "adapt", "fill_time_error")


def add_arguments(p):
    from ..running.cycles import CYCLES
    p.add_argument("--cycle", required=True, metavar="NAME|CSV",
                   help=f"the drive cycle: {', '.join(CYCLES)}, or a CSV file (docs/drive.md)")
    p.add_argument("--from", dest="start", type=float, default=0.0, metavar="SECONDS",
                   help="drive the cycle from this time (default 0)")
    p.add_argument("--to", dest="end", type=float, metavar="SECONDS", help="... to this time (default: its end)")
    p.add_argument("--schedule", default="six-speed", metavar="NAME|TOML",
                   help="the TCU's shift schedule: a shipped name or a TOML file with [schedule] (default: %(default)s)")
    add_setup_arguments(p, DRIVE_OPTIONS)
    add_adaptation_argument(p)
    p.add_argument("--log", default="drive.blf", help="CAN log file, any python-can format (default: %(default)s)")
    p.add_argument("--shifts-out", metavar="FILE", help="one row per shift: .csv or .parquet")
    p.add_argument("--figures", metavar="DIR", help="write the drive's figures into DIR: the trace and gear, the "
                   "engine's operating points on its BSFC map, the shift quality, each type's worst shift's page")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    add_bench_arguments(p, "run the hub, the TCU and the plant as processes, the driver in this one "
                           "(see shiftbench bench)")


def drive_setup(args, cycle, schedule):
    """The :class:`~..running.scenario.Setup` of a drive: the options' and files', started rolling where the cycle
    starts (:func:`~..running.drive.start_setup`)."""
    from ..running.drive import start_setup
    from ..running.runargs import OPTIONS
    from ..running.scenario import load_setup
    overrides = {field: getattr(args, field) for field in OPTIONS if getattr(args, field, None) is not None}
    kind = overrides.pop("sensors", None)
    overrides.setdefault("gearbox", "six-speed")
    secoc = {"on": True, "off": False}.get(getattr(args, "secoc", None))

    def setup_of(**start):
        return load_setup(args.scenario, calibration_file=args.calibration, sensor_kind=kind, secoc=secoc,
                          faults_file=None, **overrides, **start)

    return start_setup(setup_of, cycle, schedule)


def _write_rows(path, shifts):
    """One row per shift: its fields, the energy of each element as ``energy_<name>_j``."""
    rows = []
    for s in shifts:
        row = {k: v for k, v in s.items() if k != "energy_j"}
        row.update({f"energy_{name}_j": e for name, e in s["energy_j"].items()})
        rows.append(row)
    columns = list(dict.fromkeys(k for row in rows for k in row))
    if str(path).endswith(".parquet"):
        import pyarrow as pa
        import pyarrow.parquet as pq
        pq.write_table(pa.Table.from_pylist([{c: row.get(c) for c in columns} for row in rows]), path)
        return
    import csv
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, columns)
        writer.writeheader()
        writer.writerows(rows)


def on_bench(args, cycle, setup):
    """Drive ``cycle`` with ``setup`` on a bench of processes (:func:`.bench.run_bench`): the nodes started where
    the drive starts (``drive_setup``'s speed, gear and pedal), the plant with the drive's brakes, the TCU with
    ``--schedule`` and its launch control, no request or reset from the bench, and the bench's driver
    (:class:`~..running.driver.CycleDriver` with the :class:`~..running.driver.PreviewDriver` on the cycle) seeing
    the car's speed on the truth frames it records.  Returns the :class:`~..running.drive.DriveResult` read back
    from the log and the exit code the children give (None: every one ended cleanly)."""
    from ...dbc import contract
    from ...errors import UsageError
    from ..logs.reading import read_log
    from ..running.drive import BRAKE_FORCE, CarSpeed, drive_from_log
    from ..running.driver import CycleDriver, PreviewDriver
    from ..running.runargs import NODE_OPTIONS, setup_argv
    from . import bench
    sc = setup.scenario
    if not sc.truth:
        raise UsageError("drive --bench: the bench's driver sees the car's speed on the truth frames, which "
                         "--no-truth turns off")
    start = copy.copy(args)   # the children load the drive's setup: its start and window as options
    for field in ("speed", "shift", "pedal", "duration", "t_shift", "gearbox"):
        setattr(start, field, getattr(sc, field))
    start.faults = None   # a drive runs without faults (drive_setup's)
    c = contract()
    dt = sc.loop_time or c.loop_time
    speed, model = CarSpeed(c, sc.speed), PreviewDriver(cycle)
    plan = bench.BenchPlan(
        options=setup_argv(start, NODE_OPTIONS), plant=("--brake-max", repr(BRAKE_FORCE * setup.plant.h_f)),
        tcu=("--schedule", args.schedule, "--launch"), events=[],
        driver=lambda port, cycles: CycleDriver(port, lambda: cycles.newest, model, speed, dt), watch=(speed,),
        provenance={**setup.provenance(), "cycle": cycle.name, "cycle_duration": cycle.duration})
    if args.timeout is None:
        args.timeout = 60.0 + 2.0 * cycle.duration
    _, children = bench.run_bench(args, setup, plan)
    code = bench.report_children(children)
    return drive_from_log(read_log(args.log), cycle, setup, args.log), code


def run(args):
    from tqdm import tqdm

    from ...errors import UsageError
    from ...tcu.schedule import load_schedule
    from ..running.cycles import load_cycle
    from ..running.drive import drive, drive_report, drive_shifts
    if args.shifts_out and not args.shifts_out.endswith((".csv", ".parquet")):
        raise UsageError(f"--shifts-out {args.shifts_out}: give a .csv or .parquet file")
    if args.mode == "realtime" and not args.bench:
        raise UsageError("--mode realtime is a bench's: give --bench too (one process runs in lockstep)")
    cycle = load_cycle(args.cycle).window(args.start, args.end)
    schedule = load_schedule(args.schedule)
    setup = drive_setup(args, cycle, schedule)
    said, code, saved = [], None, None
    if args.bench:
        if getattr(args, "adapt", False):
            raise UsageError("drive --adapt learns in this process: it runs without --bench")
        # the bench's and its nodes' lines go to stderr with --json: stdout is the JSON document alone
        with contextlib.redirect_stdout(sys.stderr if args.json else sys.stdout):
            result, code = on_bench(args, cycle, setup)
    else:
        key, _ = prepare_run(args, setup, args.log)
        dt = setup.scenario.loop_time or 0.016
        adaptation = adaptation_from_args(args, setup, dt, said.append)
        with tqdm(total=int(cycle.duration / dt), unit="cycle", disable=None, leave=False, file=sys.stderr) as bar:
            result = drive(cycle, setup, schedule, log=args.log, progress=bar.update, secoc_key=key,
                           say=said.append, adaptation=adaptation)
        saved = adaptation.save()   # the end of the drive is a clean stop: the memory goes back to its file
    shifts = drive_shifts(result)
    report = drive_report(result, shifts)
    if args.shifts_out:
        _write_rows(args.shifts_out, shifts)
    if args.figures:
        from ..running.drive_figures import write_drive_figures
        write_drive_figures(result, shifts, args.figures, report["worst_shift"])
    ok = report["trace"]["outside_s"] == 0 and not report["aborted"] and not report["safe_state_cycles"]
    exit_code = code or (0 if ok else 1)
    if args.json:
        summaries = {} if args.bench else {"plant": result.plant_summary.line(), "tcu": result.tcu_summary.line()}
        json.dump({**report, "log": result.log, **summaries, "tcu_said": said, "adaptation_file": saved}, sys.stdout,
                  indent=2)
        print()
        return exit_code
    print(report_text(report, setup.plant_gearbox().name, result.log))
    for line in said[:10]:
        print("  " + line)
    if report["adaptation"] is not None:
        print(adaptation_lines(report["adaptation"]) + (f"\n  {saved}" if saved else ""))
    return exit_code


def report_text(report: dict, gearbox: str, log) -> str:
    """The drive report (:func:`~..running.drive.drive_report`) as the lines ``drive`` and ``analyze`` print."""
    from ..running.drive import WORST
    t = report["trace"]
    kinds = ", ".join(f"{n} {k}" for k, n in sorted(report["shifts_by_type"].items())) or "none"
    lines = [f"drive: {report['cycle']}, {report['duration_s']:g} s, {report['distance_km']:.3f} km "
             f"(cycle {report['cycle_distance_km']:.3f} km) on {gearbox} -> {log}",
             f"  trace: RMS {t['rms_kmh']:.2f} km/h, {t['outside_s']:.2f} s outside the band "
             f"(worst {t['worst_kmh']:.2f} km/h beyond it)",
             f"  shifts: {report['shifts']} ({kinds}), {report['shifts_per_km'] or 0:.2f} per km, "
             f"{report['hunting']} hunting, {report['aborted']} aborted, {report['unfinished']} unfinished; "
             f"{report['safe_state_cycles']} cycles in a safe state",
             f"  launches: {report['launches']} ({report['launch_energy_j'] / 1e3:.1f} kJ on the launch element)",
             f"  fuel: {report['fuel_kg'] * 1e3:.1f} g, {report['fuel_l_per_100km'] or 0:.2f} L/100 km",
             "  clutch energy: " + (", ".join(f"{k} {v:.0f} J" for k, v in report["clutch_energy_j"].items())
                                    or "none")]
    for kind, w in sorted(report["worst_shift"].items()):
        metric = WORST[kind][0]
        lines.append(f"  worst {kind}: {w['from']}-{w['to']} at {w['t_cmd']:.2f} s, {metric} {w[metric]:.3f}")
    return "\n".join(lines)


def adaptation_lines(adapt) -> str:
    """The report's adaptation memory per element, one line each."""
    head = f"  adaptation {'on' if adapt['enabled'] else 'off (detecting only)'}" + \
        (f", memory from {adapt['file']}" if adapt["file"] and not adapt["refused"] else "")
    lines = [head + (":" if adapt["elements"] else ": no shift evaluated")]
    for name, e in adapt["elements"].items():
        others = ", ".join(f"{n} {o}" for o, n in e["outcomes"].items())
        lines.append(f"    {name}: fill time {e['fill_time_s']:.4f} s ({e['offset_s'] * 1e3:+.1f} ms on "
                     f"{e['calibrated_s']:.3f} s), friction x{e['friction']:.3f}, {e['learned']} learned"
                     + (f", {others}" if others else ""))
    return "\n".join(lines)
