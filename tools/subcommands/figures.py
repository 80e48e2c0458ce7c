"""shiftbench figures: simulate the thesis's scenarios and redraw its figures from the CAN logs.

Writes every CAN log, each figure as a PNG next to the logs it was drawn from,
and index.md (figure -> PNG -> logs -> thesis caption -> metric values).
Figures whose producing capability is not in this tree are listed as missing.
"""
from __future__ import annotations

import sys

from tqdm import tqdm

from ..logs.figures import PAIR_KINDS, THESIS_FIGURES, figure_spec, make_figures, pair_figures, run_slug


def add_arguments(p):
    p.add_argument("--out", metavar="DIR", default="figures", help="output directory (default: %(default)s)")
    p.add_argument("--only", nargs="+", metavar="NUMBER", help="only these thesis figures (e.g. 6.4 6.9)")
    p.add_argument("--format", default="blf", choices=("blf", "asc", "log", "csv", "trc"),
                   help="CAN log format (default: %(default)s)")
    pair = p.add_argument_group("another gear pair: the thesis's shift figures on any power-on upshift")
    pair.add_argument("--gearbox", metavar="NAME|TOML", help="a gearbox file (e.g. six-speed): its --shift instead "
                      "of the thesis's 1-2 (the figures of the shift; the estimators' and the NN's stay the thesis's)")
    pair.add_argument("--shift", metavar="FROM-TO", help="the single-step upshift of --gearbox (e.g. 3-4)")
    pair.add_argument("--pedal", type=float, default=0.8, help="accelerator pedal of that shift, in (0, 1] "
                      "(default %(default)g); its start speed is the matrix's (docs/shift-types.md)")


def _on_pair(args, specs):
    """``specs`` on the pair --gearbox/--shift names (:func:`~..logs.figures.pair_figures`)."""
    from ...errors import ParameterError, UsageError
    from ...gearbox import load_gearbox
    from ..running.shift_matrix import single_steps, start_speed
    if not (args.gearbox and args.shift):
        raise UsageError("--gearbox and --shift go together: the gearbox file and its upshift, e.g. "
                         "--gearbox six-speed --shift 3-4")
    if not 0 < args.pedal <= 1:
        raise UsageError(f"--pedal {args.pedal:g}: a power-on upshift's pedal, in (0, 1]")
    try:
        box = load_gearbox(args.gearbox)
    except ParameterError as exc:
        raise UsageError(str(exc)) from None
    ups = single_steps(box)[:box.top - 1]
    if args.shift not in ups:
        raise UsageError(f"--shift {args.shift}: not a single-step upshift of {box.name} ({', '.join(ups)})")
    chosen = pair_figures(specs, args.gearbox, args.shift, args.pedal, start_speed(box, args.shift, args.pedal))
    if not chosen:
        raise UsageError("none of these figures is a shift's (kinds: " + ", ".join(PAIR_KINDS) + ")")
    return chosen


def run(args):
    specs = [figure_spec(n) for n in args.only] if args.only else list(THESIS_FIGURES)
    if args.gearbox or args.shift:
        specs = _on_pair(args, specs)
    runs = {run_slug(kw) for s in specs for _, kw in s.runs}
    with tqdm(total=len(runs), unit="run", disable=None, leave=False, file=sys.stderr) as bar:
        entries = make_figures(args.out, specs, "." + args.format, progress=bar.update)
    made = [e for e in entries if e["png"]]
    missing = [e for e in entries if not e["png"]]
    for e in made:
        print(f"Figure {e['number']:5s} {args.out}/{e['png']}  <- {', '.join(e['logs'])}")
    if missing:
        print(f"missing ({len(missing)}): {', '.join(e['number'] for e in missing)} (reasons in {args.out}/index.md)")
    print(f"{len(made)} figures, {len(runs)} CAN logs, index: {args.out}/index.md")
    return 0
