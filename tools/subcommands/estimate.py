"""shiftbench estimate: Examples 5.1-5.3 -- base-line, direct difference and Scheme A/B, noise and distortion apart.

Runs Example 5.1, 5.2 or 5.3 over CAN and scores, from the log alone, the
base-line, the direct difference and the scheme against the true output
acceleration (its mean over each cycle): the noise (RMS of the high part of
the estimate above the band split), the distortion (RMS error of its low part
and its lag behind the truth by cross-correlation) and the whole error, and
the fair scores (the noise beyond the truth's own high part, the low-pass
error beyond the direct difference's); then the thesis's claims about the
example and scheme, met or not, with the numbers, judged on the fair scoring
(``--json`` also gives the earlier scoring's verdicts, ``claims_earlier``;
docs/estimation.md).  Example 5.1 runs the chapter-2 model with the
noisy-speed sensors (white noise of variance 0.22 (rad/s)^2 on the output
speed); Examples 5.2 and 5.3 the test-cell configuration with pulse-count
sensors of 16 and 69 teeth; each with an open-loop commander in lockstep.
--sensors runs an example on another sensor kind, --preset the scheme with
another estimator preset (e.g. the retuned ones of docs/estimation.md).
"""
from __future__ import annotations

import json

from ...dbc.enums import SENSOR_KINDS
from ...errors import UsageError
from ..thesis.estimation import EARLIER, EXAMPLES, FAIR, LITTLE_LAG_CYCLES, SPLIT_HZ, VERDICTS

NOTE = ("CAN run: plant node ({kind} sensors) and the open-loop commander in lockstep on a virtual bus, scored "
        "from the log alone (the output-shaft speed sensor; truth frames) against the plant's true output "
        "acceleration averaged over each cycle, from {t0:g} s to {t1:g} s; noise above and distortion below "
        "{split:g} Hz (docs/estimation.md)")
ROLES = {"baseline": "base-line", "direct": "direct difference", "scheme": "scheme"}


def add_arguments(p):
    p.add_argument("--example", required=True, metavar="|".join(EXAMPLES), help="the example of §5.3")
    p.add_argument("--scheme", default="A", type=str.upper, choices=("A", "B"))
    p.add_argument("--preset", metavar="NAME",
                   help="estimator preset for the scheme (default: the example's printed one, e.g. 5.2-B)")
    p.add_argument("--seed", type=int, default=0, help="sensor seed (Example 5.1: its noise)")
    p.add_argument("--sensors", choices=SENSOR_KINDS,
                   help="sensor kind on the bus (default: the example's own, 5.1 noisy-speed, 5.2/5.3 pulse-count)")
    p.add_argument("--split-hz", type=float, default=SPLIT_HZ, metavar="HZ",
                   help=f"band split between distortion (below) and noise (above), Hz (default {SPLIT_HZ:g})")
    p.add_argument("--log", metavar="FILE",
                   help="CAN log of the run, any python-can format by extension (default example-5.x.blf)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args):
    from ...dbc import contract
    from ..thesis.estimation import check_split, evaluate_example, example_data, example_roles
    if args.example not in EXAMPLES:
        raise UsageError(f"unknown example {args.example!r} (known: {', '.join(EXAMPLES)})")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}: must be >= 0")
    example_roles(args.example, args.scheme, args.preset)   # a bad preset or split is refused before the run
    check_split(args.split_hz, contract().loop_time)
    log = args.log or f"example-{args.example}.blf"
    data = example_data(args.example, args.seed, log=log, kind=args.sensors)
    result = evaluate_example(args.example, args.scheme, args.seed, data=data, preset=args.preset,
                              f_c=args.split_hz)
    t0, t1 = result["scored_s"]
    result.update(sensors=data.kind, scoring=FAIR, note=NOTE.format(kind=data.kind, t0=t0, t1=t1, split=args.split_hz),
                  log=log)
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"estimate: Example {args.example}, Scheme {args.scheme} ({result['note']})")
    print(f"  {'':18s} {'preset':15s} {'noise':>8s} {'excess':>7s} {'low-pass err':>12s} {'excess':>7s} "
          f"{'lag ms':>7s} {'RMS err':>8s} {'max err':>8s}  rad/s^2")
    for role, what in ROLES.items():
        r = result[role]
        print(f"  {what:18s} {r['preset']:15s} {r['noise']:8.1f} {r['noise_excess']:7.1f} {r['lowpass_rms']:12.1f} "
              f"{r['lowpass_excess']:7.1f} {r['lag_ms']:7.1f} {r['rms']:8.1f} {r['max']:8.1f}")
    truth = result["truth"]
    print(f"  {'true A_o':18s} {'':15s} {truth['noise']:8.1f} (a perfect estimate's noise; the truth's low part "
          f"varies by {truth['lowpass_std']:.1f} RMS, and is {truth['delay_lowpass_rms']:.1f} RMS off when "
          f"{LITTLE_LAG_CYCLES} cycles late)")
    print(f"  claims judged on the {FAIR} scoring: the excesses above, and the lags (docs/estimation.md, "
          f"\"The fair scores\"; --json claims_earlier: the {EARLIER} scoring's)")
    for c in result[VERDICTS[FAIR]]:
        print(f"  claim {c['claim']} (against the {ROLES[c['versus']]}): {'met' if c['met'] else 'NOT met'} -- "
              f"{c['measured']}")
    print(f"estimate: wrote {log}")
    return 0
