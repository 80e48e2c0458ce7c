"""shiftbench busload: worst-case load of the contract's messages on the bus, per sensor kind.

Prints each repeating message's worst-case load (Davis et al. bit stuffing) and,
for each sensor kind (or the one given with --sensors), the load of its control
set -- the plant's sensor frames of that kind, the TCU's command and the shift
request, what the closed loop needs -- with the TCU status and the truth frames
apart; the messages sent once per run (provenance, the diagnostic group) are
listed apart.  ``--secoc on``: the frames of a run with SecOC on (the secured CAN FD
commands and the session values).  Exit code 1 when a control set exceeds the contract's
limit at this bitrate.
"""
import json

from ...dbc import Contract, contract
from ...dbc.busload import GROUPS, LOAD_LIMIT, group_loads, message_loads, once_per_run
from ...dbc.enums import SENSOR_KINDS
from ...errors import UsageError


def add_arguments(p):
    p.add_argument("--dbc", metavar="FILE", help="DBC file (default: the packaged shiftbench.dbc)")
    p.add_argument("--bitrate", type=int, default=500_000, metavar="N", help="bit/s (default 500000)")
    p.add_argument("--secoc", choices=("on", "off"), default="off",
                   help="the frames of a run with SecOC on (secured CAN FD commands, session values) or off")
    p.add_argument("--sensors", choices=SENSOR_KINDS, help="one sensor kind (default: each)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def run(args):
    if args.bitrate <= 0:
        raise UsageError(f"--bitrate {args.bitrate} must be > 0")
    c = Contract.from_file(args.dbc) if args.dbc else contract()
    secoc = args.secoc == "on"
    kinds = [args.sensors] if args.sensors else list(SENSOR_KINDS)
    rows = message_loads(args.bitrate, c, args.sensors, secoc)
    loads = {kind: group_loads(kind, args.bitrate, c, secoc) for kind in kinds}
    over = [kind for kind in kinds if loads[kind]["Control"] > LOAD_LIMIT]
    if args.json:
        print(json.dumps({
            "bitrate": args.bitrate, "secoc": secoc, "limit_control": LOAD_LIMIT,
            "messages": [dict(name=n, group=g, dlc=d, period_s=p, frame_bits=b, load=l,
                              sensor_kinds=list(c.spec(n).sensor_kinds)) for n, g, d, p, b, l in rows],
            "sensor_kinds": {kind: {"control_set": c.control_set(kind, secoc), **{g.lower(): loads[kind][g] for g in GROUPS},
                                    "within_limit": kind not in over} for kind in kinds},
            "once_per_run": once_per_run(c),
        }, indent=2))
        return 1 if over else 0
    print(f"{'message':<24} {'group':<8} {'dlc':>3} {'period ms':>9} {'bits':>5} {'load %':>7}  sensor kinds")
    for name, group, dlc, period, bits, load in rows:
        kinds_of = " ".join(c.spec(name).sensor_kinds) or "all"
        print(f"{name:<24} {group:<8} {dlc:>3} {period * 1000:>9.1f} {bits:>5g} {load * 100:>7.3f}  {kinds_of}")
    print(f"once per run (diagnostic, not a load): {', '.join(once_per_run(c))}")
    print(f"{'sensor kind':<12} {'control %':>9} {'status %':>9} {'truth %':>9}   (limit on control: "
          f"{LOAD_LIMIT * 100:.0f} % of {args.bitrate} bit/s)")
    for kind in kinds:
        g = loads[kind]
        print(f"{kind:<12} {g['Control'] * 100:>9.2f} {g['Status'] * 100:>9.2f} {g['Truth'] * 100:>9.2f}")
    for kind in over:
        print(f"busload: over the limit: the {kind} control set is {loads[kind]['Control'] * 100:.2f} % > "
              f"{LOAD_LIMIT * 100:.0f} % at {args.bitrate} bit/s")
    return 1 if over else 0
