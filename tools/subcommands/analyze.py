"""shiftbench analyze: every shift of CAN logs, its metrics (docs/metrics.md), provenance and health.

Reads any python-can log (.blf .asc .log .trc .csv .mf4, gzip too; - reads
candump lines from stdin), decodes it with the DBC and rebuilds simulated time
from the frame counters.  Several logs give one row per shift per log; each
log's provenance (what produced it) is printed with it, and the faults: those
injected (the log's FaultInjection frames) against what the log shows of them,
the TCU's fault memory and safe states, the plant's command watchdog; a drive's log (``shiftbench drive``)
its per-drive report too, as ``drive`` prints it.  Exit codes: 0
complete shifts found, 1 no complete shift, 2 not a log, 3 a log is truncated
or corrupt (what was readable is reported).
"""
from __future__ import annotations

import argparse
import csv
import json
import sys

from ..logs.analysis import ROW_KEYS, exit_code, fault_summary, run_description, shift_rows
from ..logs.reading import load_dbc, read_log
from ..logs.report import print_table

def add_arguments(p):
    p.add_argument("logs", nargs="+", metavar="LOG", help="CAN log file(s), or - for candump lines on stdin")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true",
                     help='print {"shifts": [row, ...], "health": {log: {...}}, "provenance": {log: {...}}}')
    fmt.add_argument("--csv", action="store_true", help="print one CSV row per shift")
    p.add_argument("--dbc", metavar="FILE", help="decode with this DBC instead of the packaged shiftbench.dbc")
    p.add_argument("--cycle", metavar="CSV", help="a drive log of a cycle of your own: its CSV (a shipped cycle "
                   "is found by the name the log keeps)")
    p.add_argument("--secoc-key", metavar="FILE", help="verify the SecOC MACs with this key (32 hex digits)")
    p.add_argument("--secoc-key-env", metavar="NAME", help="verify the SecOC MACs with the key in this variable")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar (default: on a terminal)")


def run(args):
    from ..running.runargs import secoc_key
    dbc = load_dbc(args.dbc)
    key = secoc_key(args, bool(args.secoc_key or args.secoc_key_env))
    from ..running.drive import report_from_log
    rows, health, provenance, faults, decoded_logs, drives = [], {}, {}, {}, [], {}
    for path in args.logs:
        decoded = read_log(path, dbc=dbc, progress=args.progress, secoc_key=key)
        decoded_logs.append(decoded)
        name = "stdin" if path == "-" else path
        rows.extend(shift_rows(decoded, name))
        health[name] = decoded.health()
        provenance[name] = run_description(decoded)
        faults[name] = fault_summary(decoded, dbc)
        drive = report_from_log(decoded, args.cycle) if decoded.truth is not None else None
        if drive is not None:   # a drive's log: its per-drive report, as drive gives it
            drives[name] = drive
    if args.json:
        json.dump({"shifts": rows, "health": health, "provenance": provenance, "faults": faults,
                   **({"drives": {name: report for name, (report, _) in drives.items()}} if drives else {})},
                  sys.stdout, indent=2)
        print()
    elif args.csv:
        w = csv.DictWriter(sys.stdout, fieldnames=ROW_KEYS, lineterminator="\n", extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
        for name, h in health.items():
            if h["damage"]:
                print(f"shiftbench analyze: {name}: {h['damage']}", file=sys.stderr)
    else:
        print_table(rows, health, provenance=provenance, faults=faults)
        from .drive import report_text
        for name, (report, gearbox) in drives.items():
            print(report_text(report, gearbox, name))
    return exit_code(rows, decoded_logs)
