"""shiftbench busload: worst-case load of the contract's messages on the bus."""
import json

from ...dbc import Contract, contract
from ...dbc.busload import LOAD_LIMIT, bus_load, message_loads
from ...errors import UsageError


def add_arguments(p):
    p.add_argument("--dbc", metavar="FILE", help="DBC file (default: the packaged shiftbench.dbc)")
    p.add_argument("--bitrate", type=int, default=500_000, metavar="N", help="bit/s (default 500000)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def run(args):
    if args.bitrate <= 0:
        raise UsageError(f"--bitrate {args.bitrate} must be > 0")
    c = Contract.from_file(args.dbc) if args.dbc else contract()
    rows = message_loads(args.bitrate, c)
    without = bus_load(args.bitrate, False, c)
    with_truth = bus_load(args.bitrate, True, c)
    if args.json:
        print(json.dumps({
            "bitrate": args.bitrate,
            "messages": [dict(name=n, group=g, dlc=d, period_s=p, frame_bits=b, load=l) for n, g, d, p, b, l in rows],
            "load_without_truth": without, "load_with_truth": with_truth, "limit_without_truth": LOAD_LIMIT,
        }, indent=2))
        return 0
    print(f"{'message':<24} {'group':<8} {'dlc':>3} {'period ms':>9} {'bits':>5} {'load %':>7}")
    for name, group, dlc, period, bits, load in rows:
        print(f"{name:<24} {group:<8} {dlc:>3} {period * 1000:>9.1f} {bits:>5} {load * 100:>7.3f}")
    print(f"total without truth: {without * 100:.2f} % of {args.bitrate} bit/s (limit {LOAD_LIMIT * 100:.0f} %)")
    print(f"total with truth:    {with_truth * 100:.2f} %")
    return 0
