"""shiftbench figures: simulate the thesis's scenarios and redraw its figures from the CAN logs.

Writes every CAN log, each figure as a PNG next to the logs it was drawn from,
and index.md (figure -> PNG -> logs -> thesis caption -> metric values).
Figures whose producing capability is not in this tree are listed as missing.
"""
from __future__ import annotations

import sys

from tqdm import tqdm

from ..logs.figures import THESIS_FIGURES, figure_spec, make_figures, run_slug


def add_arguments(p):
    p.add_argument("--out", metavar="DIR", default="figures", help="output directory (default: %(default)s)")
    p.add_argument("--only", nargs="+", metavar="NUMBER", help="only these thesis figures (e.g. 6.4 6.9)")
    p.add_argument("--format", default="blf", choices=("blf", "asc", "log", "csv", "trc"),
                   help="CAN log format (default: %(default)s)")


def run(args):
    specs = [figure_spec(n) for n in args.only] if args.only else list(THESIS_FIGURES)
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
