"""shiftbench busload: worst-case load of the contract's messages on the bus.

Prints each repeating message's worst-case load (Davis et al. bit stuffing) and
the totals with and without the truth frames; the messages sent once per run
(provenance) are listed apart.  Exit code 1 when the load without truth exceeds
the contract's limit at this bitrate.
"""
import json

from ...dbc import Contract, contract
from ...dbc.busload import LOAD_LIMIT, bus_load, message_loads, once_per_run
from ...errors import UsageError


def add_arguments(p):
    p.add_argument("--dbc", metavar="FILE", help="DBC file (default: the packaged shiftbench.dbc)")
    p.add_argument("--bitrate", type=int, default=500_000, metavar="N", help="bit/s (default 500000)")
    p.add_argument("--secoc", choices=("on", "off"), default="off",
                   help="the frames of a run with SecOC on (secured CAN FD commands, session values) or off")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def run(args):
    if args.bitrate <= 0:
        raise UsageError(f"--bitrate {args.bitrate} must be > 0")
    c = Contract.from_file(args.dbc) if args.dbc else contract()
    secoc = args.secoc == "on"
    rows = message_loads(args.bitrate, c, secoc)
    without = bus_load(args.bitrate, False, c, secoc)
    with_truth = bus_load(args.bitrate, True, c, secoc)
    if args.json:
        print(json.dumps({
            "bitrate": args.bitrate, "secoc": secoc,
            "messages": [dict(name=n, group=g, dlc=d, period_s=p, frame_bits=b, load=l) for n, g, d, p, b, l in rows],
            "load_without_truth": without, "load_with_truth": with_truth, "limit_without_truth": LOAD_LIMIT,
            "within_limit": without <= LOAD_LIMIT, "once_per_run": once_per_run(c),
        }, indent=2))
        return 0 if without <= LOAD_LIMIT else 1
    print(f"{'message':<24} {'group':<8} {'dlc':>3} {'period ms':>9} {'bits':>5} {'load %':>7}")
    for name, group, dlc, period, bits, load in rows:
        print(f"{name:<24} {group:<8} {dlc:>3} {period * 1000:>9.1f} {bits:>5g} {load * 100:>7.3f}")
    print(f"once per run (not a load): {', '.join(once_per_run(c))}")
    print(f"total without truth: {without * 100:.2f} % of {args.bitrate} bit/s (limit {LOAD_LIMIT * 100:.0f} %)")
    print(f"total with truth:    {with_truth * 100:.2f} %")
    if without > LOAD_LIMIT:
        print(f"busload: over the limit: {without * 100:.2f} % > {LOAD_LIMIT * 100:.0f} % at {args.bitrate} bit/s")
        return 1
    return 0
