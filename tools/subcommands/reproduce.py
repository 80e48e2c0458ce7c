"""shiftbench reproduce: the thesis's closed-loop claims (Figs. 4.9, 6.1-6.8) over CAN, per sensor kind.

Runs the chapter-6 matrix (estimators x fill cases under noisy-speed and edge-time
sensors, the three strategies with Scheme A on edge times) and the NN's Fig. 4.9 in
lockstep over the virtual bus, measures eq. (30) per sensor kind and scores
Examples 5.1-5.3, and writes every CAN log, the figures and report.md: per claim
the thesis's statement, the sensor kind, the measured numbers, met or not, and the
figure next to it.  --claims runs only some claims (no measurements then).
"""
from __future__ import annotations

import sys

from tqdm import tqdm


def add_arguments(p):
    p.add_argument("--out", metavar="DIR", default="shiftbench-reproduce",
                   help="output directory for logs, figures and report.md (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the outcomes and measurements as JSON")
    p.add_argument("--claims", nargs="+", metavar="KEY",
                   help="only these claims: a key such as 6.1/edge-time, or a figure number such as 6.1")
    p.add_argument("--readme", metavar="FILE", help="also write the summary table into FILE's reproduce block "
                                                    "(the repository's README.md)")


def run(args):
    from .. import reproduce as rp
    keys = args.claims
    with tqdm(total=rp.steps(keys), unit="step", disable=None, leave=False, file=sys.stderr) as bar:
        result = rp.reproduce(args.out, keys, progress=bar.update)
    if args.readme:
        rp.update_readme(args.readme, result["summary"])
    if args.json:
        print(rp.to_json(result))
        return 0
    missed = [o for o in result["outcomes"] if not o["met"]]
    print(result["summary"])
    print()
    print(f"{len(result['outcomes']) - len(missed)} of {len(result['outcomes'])} claim cases met; "
          f"{result['runs']} runs, {len(result['figures'])} figures, {result['wall_s']:.0f} s")
    print(f"report: {result['report']}" + (f"; summary written into {args.readme}" if args.readme else ""))
    return 0
