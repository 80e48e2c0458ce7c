"""shiftbench reproduce: the thesis's closed-loop claims (Figs. 4.9, 6.1-6.8) over CAN, per sensor kind and profile.

Runs the chapter-6 matrix (estimators x fill cases under noisy-speed and edge-time
sensors, the three strategies with Scheme A on edge times) and the NN's Fig. 4.9 in
lockstep over the virtual bus, each claim under the shipped and the thesis profile and,
on noisy speed, both readings of Example 5.1's noise at five sensor seeds; measures
eq. (30) per sensor kind and scores Examples 5.1-5.3, and writes every CAN log, the
figures and report.md: per claim the thesis's statement, the sensor kind, the measured
numbers per profile and reading, met or not, and the figures next to it.  --claims runs
only some claims (no measurements then), --profile only one profile's readings.
"""
from __future__ import annotations

import sys

from tqdm import tqdm

from ...tcu.calibration import PROFILES


def add_arguments(p):
    p.add_argument("--out", metavar="DIR", default="shiftbench-reproduce",
                   help="output directory for logs, figures and report.md (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the outcomes and measurements as JSON")
    p.add_argument("--claims", nargs="+", metavar="KEY",
                   help="only these claims: a key such as 6.1/edge-time, or a figure number such as 6.1")
    p.add_argument("--profile", choices=PROFILES, help="only this profile's readings (default: both)")
    p.add_argument("--doc", metavar="FILE", help="also write the summary table into FILE's reproduce block "
                                                    "(docs/results.md)")


def run(args):
    from ..thesis import reproduce as rp
    keys, profiles = args.claims, [args.profile] if args.profile else None
    with tqdm(total=rp.steps(keys, profiles=profiles), unit="step", disable=None, leave=False,
              file=sys.stderr) as bar:
        result = rp.reproduce(args.out, keys, progress=bar.update, profiles=profiles)
    if args.doc:
        rp.update_doc(args.doc, result["summary"])
    if args.json:
        print(rp.to_json(result))
        return 0
    missed = [o for o in result["outcomes"] if not o["met"]]
    print(result["summary"])
    print()
    print(f"{len(result['outcomes']) - len(missed)} of {len(result['outcomes'])} claim cases met; "
          f"{result['runs']} runs, {len(result['figures'])} figures, {result['wall_s']:.0f} s")
    print(f"report: {result['report']}" + (f"; summary written into {args.doc}" if args.doc else ""))
    return 0
