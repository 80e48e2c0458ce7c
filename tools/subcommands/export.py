"""shiftbench export: the decoded signals of a CAN log to MF4, CSV or Parquet.

Columns are Message.Signal on the simulated time rebuilt from the frame
counters; MF4 via asammdf (one channel group per message), CSV and Parquet as
one wide table (Parquet with pyarrow).
"""
from __future__ import annotations

import os

from ..logs.analysis import write_output
from ...errors import UsageError
from ...files import check_output
from ..logs.export import FORMATS, export
from ..logs.reading import load_dbc, read_log


def add_arguments(p):
    p.add_argument("log", metavar="LOG", help="CAN log file, or - for candump lines on stdin")
    p.add_argument("--to", choices=FORMATS, required=True, help="output format")
    p.add_argument("--out", metavar="FILE", help="output file (default: LOG's name with .signals.FORMAT, "
                                                 "so that a CAN log of the same format is never overwritten)")
    p.add_argument("--dbc", metavar="FILE", help="decode with this DBC instead of the packaged shiftbench.dbc")


def default_out(log, fmt):
    base = "stdin" if log == "-" else log
    if base.lower().endswith(".gz"):
        base = base[:-3]
    return os.path.splitext(base)[0] + ".signals." + fmt


def run(args):
    dbc = load_dbc(args.dbc)
    out = args.out or default_out(args.log, args.to)
    if args.log != "-" and os.path.abspath(out) == os.path.abspath(args.log):
        raise UsageError(f"{out}: the export would overwrite its own log")
    check_output(out)   # before the log is read, which may take a while
    decoded = read_log(args.log, dbc=dbc)
    return write_output("export", args.log, decoded, lambda: export(decoded, out, args.to, dbc))
