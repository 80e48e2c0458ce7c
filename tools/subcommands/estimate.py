"""shiftbench estimate: Examples 5.1-5.3 -- base-line, direct difference and Scheme A/B against truth.

Runs Example 5.1, 5.2 or 5.3 over CAN and prints the max and RMS error of the
base-line, the direct difference and the scheme against the true output
acceleration (its mean over each cycle), scored from the log alone.  Example
5.1 runs the chapter-2 model with the noisy-speed sensors (white noise of
variance 0.22 (rad/s)^2 on the output speed); Examples 5.2 and 5.3 the
test-cell configuration with pulse-count sensors of 16 and 69 teeth; each with
an open-loop commander in lockstep.  --sensors runs an example on another
sensor kind.
"""
from __future__ import annotations

import json

from ...dbc.enums import SENSOR_KINDS
from ...errors import UsageError
from ..estimation import EXAMPLES

NOTE = ("CAN run: plant node ({kind} sensors) and the open-loop commander in lockstep on a virtual bus, scored "
        "from the log alone (the output-shaft speed sensor; truth frames); errors against the plant's true "
        "output acceleration averaged over each cycle")


def add_arguments(p):
    p.add_argument("--example", required=True, metavar="|".join(EXAMPLES), help="the example of §5.3")
    p.add_argument("--scheme", default="A", type=str.upper, choices=("A", "B"))
    p.add_argument("--seed", type=int, default=0, help="sensor seed (Example 5.1: its noise)")
    p.add_argument("--sensors", choices=SENSOR_KINDS,
                   help="sensor kind on the bus (default: the example's own, 5.1 noisy-speed, 5.2/5.3 pulse-count)")
    p.add_argument("--log", metavar="FILE",
                   help="CAN log of the run, any python-can format by extension (default example-5.x.blf)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args):
    from ..estimation import evaluate_example, example_data
    if args.example not in EXAMPLES:
        raise UsageError(f"unknown example {args.example!r} (known: {', '.join(EXAMPLES)})")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}: must be >= 0")
    log = args.log or f"example-{args.example}.blf"
    data = example_data(args.example, args.seed, log=log, kind=args.sensors)
    result = evaluate_example(args.example, args.scheme, args.seed, data=data)
    result["sensors"] = data.kind
    result["note"] = NOTE.format(kind=data.kind)
    result["log"] = log
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"estimate: Example {args.example}, Scheme {args.scheme} ({result['note']})")
    for role in ("baseline", "direct", "scheme"):
        r = result[role]
        extra = f", noise RMS {r['noise_rms']:.3f}" if "noise_rms" in r else ""
        print(f"  {role:8s} {r['preset']:16s} max {r['max']:9.3f}  RMS {r['rms']:9.3f} rad/s^2{extra}")
    print(f"estimate: wrote {log}")
    return 0
