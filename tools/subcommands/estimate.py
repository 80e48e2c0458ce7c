"""shiftbench estimate: Examples 5.1-5.3 -- base-line, direct difference and Scheme A/B against truth.

Runs Example 5.1, 5.2 or 5.3 and prints the max and RMS error of the base-line,
the direct difference and the scheme against the true output acceleration
(its mean over each cycle).  Example 5.1 steps the chapter-2 model in-process
with white noise on its output speed; Examples 5.2 and 5.3 run the plant node
on the test-cell configuration with an open-loop commander over CAN and are
scored from the log alone.
"""
from __future__ import annotations

import json

from ...errors import UsageError
from ..estimation import EXAMPLES

NOTES = {
    "5.1": "bus-free: the chapter-2 model stepped in-process with white noise added to its output speed "
           "(no CAN run: the bus has no additive speed-noise sensor)",
    "bus": "CAN run: plant node on the test-cell configuration and the open-loop commander in lockstep on a "
           "virtual bus, scored from the log alone (PlantPulses output-shaft counter; truth frames)",
}
TRUTH = "errors against the plant's true output acceleration averaged over each cycle"


def add_arguments(p):
    p.add_argument("--example", required=True, metavar="|".join(EXAMPLES), help="the example of §5.3")
    p.add_argument("--scheme", default="A", type=str.upper, choices=("A", "B"))
    p.add_argument("--seed", type=int, default=0, help="noise seed (Example 5.1)")
    p.add_argument("--log", metavar="FILE",
                   help="CAN log of Examples 5.2/5.3, any python-can format by extension (default example-5.x.blf)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args):
    from ..estimation import evaluate_example, example_data
    if args.example not in EXAMPLES:
        raise UsageError(f"unknown example {args.example!r} (known: {', '.join(EXAMPLES)})")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}: must be >= 0")
    on_bus = args.example != "5.1"
    if not on_bus and args.log:
        raise UsageError(f"Example 5.1 runs bus-free and writes no CAN log; drop --log {args.log}")
    log = (args.log or f"example-{args.example}.blf") if on_bus else None
    data = example_data(args.example, args.seed, log=log)
    result = evaluate_example(args.example, args.scheme, args.seed, data=data)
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
