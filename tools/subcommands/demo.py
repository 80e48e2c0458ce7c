"""shiftbench demo: the main job on a machine without CAN hardware.

Simulates the 3 strategies (hybrid, Control Schemes I and II, true
acceleration) x 3 fill cases (fill-time error -0.1, 0, +0.1 s) in lockstep over
python-can's virtual bus, writes the 9 CAN logs, the shift metrics table
analysed back from those logs (metrics.csv) and the key figures (index.md).
"""
from __future__ import annotations

import csv
import os
import sys

from tqdm import tqdm

from ..logs.analysis import ROW_KEYS, shift_rows
from ..logs.figures import FILL_CASES, demo_figures, make_figures, run_slug
from ..logs.reading import read_log
from ...tcu.strategies import STRATEGIES
from ..logs.report import print_table


def add_arguments(p):
    p.add_argument("--out", metavar="DIR", default="shiftbench-demo", help="output directory (default: %(default)s)")


def run(args):
    specs = demo_figures()
    runs = [{"strategy": s, "fill_time_error": e} for s in STRATEGIES for e, _ in FILL_CASES]
    with tqdm(total=len(runs), unit="run", disable=None, leave=False, file=sys.stderr) as bar:
        entries = make_figures(args.out, specs, ".blf", progress=bar.update)
    rows, health = [], {}
    for kwargs in runs:   # the table is analysed back from the logs, as `shiftbench analyze` does
        log = os.path.join(args.out, run_slug(kwargs) + ".blf")
        decoded = read_log(log, progress=False)
        rows.extend(shift_rows(decoded, os.path.basename(log)))
        health[os.path.basename(log)] = decoded.health()
    table = os.path.join(args.out, "metrics.csv")
    with open(table, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=ROW_KEYS)
        w.writeheader()
        w.writerows(rows)
    print_table(rows, health)
    print()
    print(f"{len(runs)} CAN logs (.blf) in {args.out}/, metrics table {table}")
    for e in entries:
        print(f"  Figure {e['number']:8s} {args.out}/{e['png']}")
    print(f"figure index: {args.out}/index.md; next: shiftbench analyze {args.out}/*.blf, "
          f"shiftbench figures --out figures")
    return 0
