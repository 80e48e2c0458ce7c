"""shiftbench sweep-report: the figures and report.md of a sweep's results.

Reads the results table of a sweep directory (written by shiftbench sweep)
and writes DIR/report.md with its PNGs in DIR/report/: the distribution of dip
ratio, overshoot, shift time and clutch energy per strategy, each metric
against each varied axis, and the share of bad shifts per strategy with its
Wilson 95 % interval.
"""
from __future__ import annotations


def add_arguments(p):
    p.add_argument("dir", metavar="DIR", help="a sweep's results directory (shiftbench sweep --out DIR)")


def run(args):
    from ..running.sweep_report import make_report
    print(make_report(args.dir))
    return 0
