"""shiftbench matrix: every single-step shift of a gearbox x pedal x fill-time error x strategy, in lockstep or
in real time.

Every single-step shift of the gearbox (default the six-speed), up and down, at each pedal (0: coast) and
fill-time error, on every strategy that applies (the power-on upshift's three), each simulated in lockstep
and measured against the shift bounds (``--mode realtime``: each run a real-time bench of processes); writes
DIR/matrix.csv, DIR/matrix.md and one figure page per shift
type (speeds, pressures, torques, the torque request and its acknowledgement). --torque-cut runs the
power-on upshifts again with the TCU's torque intervention and tabulates clutch energy and shift time with
and without. Exit code 0 when every run is within every bound, 1 otherwise.
"""
from __future__ import annotations


def _numbers(text):
    from ...errors import UsageError
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"{text!r}: give numbers separated by commas, e.g. 0,0.3,0.8") from None


def add_arguments(p):
    from ..running.shift_matrix import FILL_ERRORS, PEDALS
    p.add_argument("--out", metavar="DIR", default="matrix", help="output directory (default: %(default)s)")
    p.add_argument("--gearbox", default="six-speed", metavar="NAME|TOML", help="gearbox (default: %(default)s)")
    p.add_argument("--pedals", default=",".join(f"{v:g}" for v in PEDALS), metavar="LIST",
                   help="accelerator pedals, 0 = coast (default: %(default)s)")
    p.add_argument("--fill-errors", default=",".join(f"{v:g}" for v in FILL_ERRORS), metavar="LIST",
                   help="fill-time errors in s (default: %(default)s)")
    p.add_argument("--shifts", metavar="LIST", help="a subset of the shifts, FROM-TO,... (default: every single step)")
    p.add_argument("--torque-cut", type=float, default=0.0, metavar="FRACTION",
                   help="run the power-on upshifts again with this torque intervention (Calibration.torque_cut)")
    p.add_argument("--no-figures", dest="figures", action="store_false", help="the table only")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: each run simulated in this process; realtime: each run a real-time bench of "
                        "processes over a hub on 127.0.0.1 (shiftbench bench --mode realtime; a column says the "
                        "cycles the nodes missed); default %(default)s")


def run(args):
    from ..running.shift_matrix import run_matrix
    from ...errors import UsageError
    pedals, errors = _numbers(args.pedals), _numbers(args.fill_errors)
    if not all(0 <= v <= 1 for v in pedals):
        raise UsageError(f"--pedals {args.pedals}: each pedal within [0, 1]")
    if not 0 <= args.torque_cut < 1:
        raise UsageError(f"--torque-cut {args.torque_cut:g}: a fraction in [0, 1)")
    if args.torque_cut and args.mode == "realtime":
        raise UsageError("--torque-cut runs in lockstep only (a real-time bench takes its calibration from a file: "
                         "bench --calibration)")
    shifts = args.shifts.split(",") if args.shifts else None
    rows = run_matrix(args.out, args.gearbox, pedals, errors, shifts, args.torque_cut, figures=args.figures,
                      mode=args.mode)
    ok = sum(r["verdict"] == "ok" for r in rows)
    print(f"matrix: {ok} of {len(rows)} runs within every bound -> {args.out}/matrix.md, {args.out}/matrix.csv")
    return 0 if ok == len(rows) else 1
