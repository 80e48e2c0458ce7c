"""shiftbench plot: a PNG of chosen signals of a CAN log, or one thesis-style figure of it.

--signals takes Signal or Message.Signal names (e.g. a_v TcuPressureCmd.P_d2),
plotted against the simulated time rebuilt from the frame counters; --figure
takes a figure kind (accel, torque, pressures, phases, trajectory, estimation)
or a thesis figure number whose kind applies to one log (e.g. 6.9, 3.1).
Legends name each signal by its meaning and thesis symbol (the figures' one
label table, ``figures.SIGNAL_LABELS``); samples at their signal's DBC range
limit are marked as clipped, and each panel against simulated time marks the
shift request t_cmd, as on every figure (one legend, below the panels).
"""
from __future__ import annotations

import os

from ..logs.analysis import write_output
from ...errors import UsageError
from ..logs.figures import KINDS, draw, figure_spec, signal_figure
from ..logs.reading import load_dbc, read_log


def add_arguments(p):
    p.add_argument("log", metavar="LOG", help="CAN log file, or - for candump lines on stdin")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--signals", nargs="+", metavar="SIGNAL", help="signals to plot (Signal or Message.Signal)")
    what.add_argument("--figure", metavar="NAME", help=f"figure kind ({', '.join(KINDS)}) or thesis figure number")
    p.add_argument("--out", metavar="PNG", help="output file (default: LOG's name with .png or -NAME.png)")
    p.add_argument("--dbc", metavar="FILE", help="decode with this DBC instead of the packaged shiftbench.dbc")


def figure_kind(name):
    """(kind, options) of a figure kind or thesis figure number (an example figure's example, scheme, ...)."""
    if name in KINDS:
        return name, {}
    spec = figure_spec(name)
    if spec.kind is None:
        raise UsageError(f"figure {name} cannot be drawn here: {spec.missing}")
    return spec.kind, dict(spec.options)


def run(args):
    kind, options = figure_kind(args.figure) if args.figure else (None, {})
    decoded = read_log(args.log, dbc=load_dbc(args.dbc))
    base = "stdin" if args.log == "-" else args.log
    base = os.path.splitext(base[:-3] if base.lower().endswith(".gz") else base)[0]
    title = os.path.basename(base)

    def write():
        if kind:
            fig = draw(kind, [("", decoded)], title=f"{title}: {args.figure}", **options)
            out = args.out or f"{base}-{args.figure.replace('.', '_')}.png"
        else:
            fig = signal_figure(decoded, args.signals, title=title)
            out = args.out or f"{base}.png"
        try:
            fig.savefig(out, dpi=100)
        except OSError as exc:
            raise UsageError(f"cannot write {out}: {exc.strerror or exc}") from None
        return out
    return write_output("plot", args.log, decoded, write)
