"""shiftbench estimate: Examples 5.1-5.3 -- base-line, direct difference and Scheme A/B against truth."""
from __future__ import annotations

import json

from ...dbc.params import ParameterError
from ..errors import UserError
from ..estimation import EXAMPLES, evaluate_example, example_data

NOTES = {
    "5.1": "bus-free: the chapter-2 model stepped in-process with white noise added to its output speed "
           "(no CAN run: the bus has no additive speed-noise sensor)",
    "bus": "CAN run: plant node on the test-cell configuration and the open-loop commander in lockstep on a "
           "virtual bus, scored from the log alone (PlantPulses output-shaft counter; truth frames)",
}
TRUTH = "errors against the plant's true output acceleration averaged over each cycle"


def add_subparser(sub):
    p = sub.add_parser("estimate", help="run an acceleration-estimation example (5.1, 5.2, 5.3)",
                       description="Run Example 5.1, 5.2 or 5.3 and print the max and RMS error of the base-line, "
                                   "the direct difference and the scheme against the true acceleration. "
                                   f"Example 5.1 is {NOTES['5.1']}; Examples 5.2 and 5.3 are a {NOTES['bus']}.")
    p.add_argument("--example", required=True, metavar="|".join(EXAMPLES), help="the example of §5.3")
    p.add_argument("--scheme", default="A", type=str.upper, choices=("A", "B"))
    p.add_argument("--seed", type=int, default=0, help="noise seed (Example 5.1)")
    p.add_argument("--log", metavar="FILE",
                   help="CAN log of Examples 5.2/5.3, any python-can format by extension (default example-5.x.blf)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args):
    if args.example not in EXAMPLES:
        raise UserError(f"unknown example {args.example!r} (known: {', '.join(EXAMPLES)})")
    on_bus = args.example != "5.1"
    if not on_bus and args.log:
        raise UserError(f"Example 5.1 runs bus-free and writes no CAN log; drop --log {args.log}")
    log = (args.log or f"example-{args.example}.blf") if on_bus else None
    try:
        data = example_data(args.example, args.seed, log=log)
        result = evaluate_example(args.example, args.scheme, args.seed, data=data)
    except ParameterError as exc:
        raise UserError(str(exc)) from None
    note = f"{NOTES['bus' if on_bus else '5.1']}; {TRUTH}"
    result["note"] = note
    result["log"] = log
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"estimate: Example {args.example}, Scheme {args.scheme} ({note})")
    for role in ("baseline", "direct", "scheme"):
        r = result[role]
        extra = f", noise RMS {r['noise_rms']:.3f}" if "noise_rms" in r else ""
        print(f"  {role:8s} {r['preset']:16s} max {r['max']:9.3f}  RMS {r['rms']:9.3f} rad/s^2{extra}")
    if log:
        print(f"estimate: wrote {log}")
    return 0
