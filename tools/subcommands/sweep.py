"""shiftbench sweep: many closed-loop shifts over parameter distributions, on Dask distributed.

Runs every point of a sweep SPEC (a scenario file with a [sweep] table of
axes: lists, ranges or seeded distributions of any scenario, plant, sensor or
calibration key) through the real plant and TCU nodes in lockstep, on a local
Dask cluster (one worker process per core) or an existing scheduler; streams
one row per run to DIR/results (Parquet, or CSV) and writes DIR/summary.json.
Rerunning the same SPEC into the same DIR resumes.  A drive sweep (a [drive] table, drive.KEY axes:
the cycle, its window, the shift lines, the TCU's fill times; docs/drive.md) drives a cycle per run,
one row per drive, and compares its calibrations' fuel, busyness and worst shifts with their Pareto
set of fuel against the worst dip.
"""
from __future__ import annotations

import sys


def add_arguments(p):
    from ..running.sweep import FORMATS, MAX_RUNS
    p.add_argument("spec", metavar="SPEC", help="sweep SPEC: scenario tables + [sweep] (see examples/fill-time.toml)")
    p.add_argument("--out", metavar="DIR", help="results directory (default: sweep-NAME; an existing one of "
                                                "the same SPEC is resumed)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler (tcp://HOST:8786) instead "
                                                          "of a local cluster")
    p.add_argument("--workers", type=int, metavar="N", help="worker processes of the local cluster (default: one "
                                                            "per core; 0: no Dask, run in this process)")
    p.add_argument("--format", choices=FORMATS, default="parquet", help="results table format (default: %(default)s)")
    p.add_argument("--keep-logs", action="store_true", help="write each run's CAN log (with truth and provenance) "
                                                            "to DIR/logs for analyze and plot")
    p.add_argument("--faults", metavar="FILE", help="a [faults] table injected in every run (the SPEC may "
                                                    "hold its own instead; see examples/faults-drop5.toml)")
    p.add_argument("--batch", type=int, metavar="RUNS", help="runs per Dask task (default: automatic)")
    p.add_argument("--max-runs", type=int, metavar="N", default=MAX_RUNS,
                   help="refuse a design of more runs (default: %(default)s; every run's set-up is built and "
                        "checked before the first starts)")


def run(args):
    from tqdm import tqdm

    from ...errors import UsageError
    from ..running.sweep import load_spec, run_sweep
    if args.workers is not None and args.workers < 0 or args.batch is not None and args.batch < 1 or args.max_runs < 1:
        raise UsageError("--workers must be >= 0, --batch and --max-runs >= 1")
    if args.scheduler and args.workers is not None:
        raise UsageError("--workers is for the local cluster; an existing scheduler (--scheduler) has its own")
    spec = load_spec(args.spec, faults_file=args.faults, max_runs=args.max_runs)
    out = args.out or f"sweep-{spec.name}"
    failed = 0
    with tqdm(unit="run", disable=None, file=sys.stderr, dynamic_ncols=True) as bar:
        def progress(rows, total):
            nonlocal failed
            failed += sum(1 for row in rows if row["status"] == "failed")
            bar.total = total
            bar.update(len(rows))
            bar.set_postfix(failed=failed, refresh=False)
        try:
            summary = run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers, fmt=args.format,
                                keep_logs=args.keep_logs, batch=args.batch, progress=progress)
        except KeyboardInterrupt:
            bar.close()
            print(f"shiftbench sweep: every finished run is in {out}; rerun the same command to resume",
                  file=sys.stderr)
            raise
    _print(summary, out)
    return 0


def _number(value, fmt):
    return "-" if value is None else format(value, fmt)


def _print(summary, out):
    s = summary["session"]
    drive = summary.get("drive")
    done = (f"{summary['complete']} drives" if drive else
            f"{summary['complete']} complete shifts, {summary['incomplete']} without a complete shift")
    print(f"sweep {summary['name']}: {summary['runs_done']} of {summary['runs_planned']} runs in {out} "
          f"({done}, {summary['failed']} failed)")
    if s.get("runs"):
        print(f"  this session: {s['runs']} runs ({s['runs_skipped']} already done) on {s['workers'] or 'no'} "
              f"Dask worker(s) at {s['scheduler']}, {s['wall_s']:.1f} s ({s['shifts_per_min']:.1f} "
              f"{'drives' if drive else 'shifts'}/min) "
              f"after a {s['dask_start_s']:.1f} s start-up")
    elif s.get("runs_skipped"):
        print(f"  nothing to run: all {s['runs_skipped']} runs were already done")
    if summary.get("drive"):
        _print_calibrations(summary)
    else:
        _print_strategies(summary)
    for error in summary["first_errors"][:3]:
        print(f"  failed run {error['run']}: {error['reason']}")


def _print_calibrations(summary):
    print(f"  {'#':>2s} {'calibration':34s} {'drives':>6s} {'L/100km':>7s} {'per km':>6s} {'hunt':>4s} "
          f"{'dip':>6s} {'sync':>5s} {'abort':>5s} {'safe':>5s}  Pareto")
    for k, g in enumerate(summary["calibrations"]):
        text = ", ".join(f"{key.partition('.')[2]} {v:g}" if isinstance(v, float) else f"{key.partition('.')[2]} {v}"
                         for key, v in g["calibration"].items()) or "base"
        print(f"  {k:2d} {text:34s} {g['drives']:6d} {_number(g['fuel_l_per_100km'], '7.2f')} "
              f"{_number(g['shifts_per_km'], '6.1f')} {g['hunting']:4d} {_number(g['worst_dip'], '6.3f')} "
              f"{_number(g['worst_sync_error_rpm'], '5.0f')} {g['aborted']:5d} {g['safe_state_cycles']:5d}  "
              f"{'yes' if g['pareto'] else ''}")


def _print_strategies(summary):
    print(f"  {'strategy':10s} {'shifts':>6s} {'bad':>5s} {'share [95 % CI]':>22s} {'dip p50':>8s} "
          f"{'overshoot':>9s} {'shift s':>7s}")
    for name, g in summary["groups"].items():
        m = g["metrics"]
        low, high = g["bad_ci95"]
        share = f"{_number(g['bad_share'], '.3f')} [{_number(low, '.3f')}, {_number(high, '.3f')}]"
        print(f"  {name:10s} {g['shifts']:6d} {g['bad']:5d} {share:>22s} "
              f"{_number(m['torque_phase_dip_ratio'].get('p50'), '8.3f')} "
              f"{_number(m['overshoot_ratio'].get('p50'), '9.3f')} {_number(m['shift_time_s'].get('p50'), '7.3f')}")
