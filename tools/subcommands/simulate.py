"""shiftbench simulate: plant and TCU in one process over python-can's virtual bus, in lockstep.

The fast, deterministic path used by tests, figures and sweeps; writes the CAN
log (format by extension) with the run's provenance and prints the
shift-quality metrics.
"""
from __future__ import annotations

import json
import sys

from ..metrics import METRIC_NAMES
from ..runargs import add_setup_arguments, check_log_format, secoc_key, setup_from_args

FIELDS = ("sensors", "strategy", "quality", "estimator", "nn_weights", "fill_time_error", "duration", "t_shift",
          "speed", "loop_time", "truth", "torque_sensor", "tip_in")


def add_arguments(p):
    add_setup_arguments(p, FIELDS)
    p.add_argument("--log", default="simulate.blf", help="CAN log file, any python-can format (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")


def run(args):
    from tqdm import tqdm

    from ...dbc import contract
    from ..simulation import simulate
    setup = setup_from_args(args)
    key = secoc_key(args, setup.secoc.enabled)
    check_log_format(args.log, setup.secoc.enabled)
    sc = setup.scenario
    cycles = sc.timing(contract())[2]
    with tqdm(total=cycles, unit="cycle", disable=None, leave=False, file=sys.stderr) as bar:
        result = simulate(setup, log=args.log, progress=bar.update, secoc_key=key)
    m = result.metrics
    injected = {f"{kind.name} {contract().by_id[fid].name if fid in contract().by_id else f'0x{fid:03X}'}": n
                for (kind, fid), n in sorted(result.injected.items())}
    if args.json:
        out = {"scenario": sc.values(), "fill_time_error": setup.fill_time_error, "log": result.log,
               "metrics": m, "plant": result.plant_summary.line(), "tcu": result.tcu_summary.line(),
               "injected": injected, "secoc": setup.secoc.enabled}
        json.dump(out, sys.stdout, indent=2)
        print()
        return 0 if m["complete"] else 1
    print(f"simulate: {sc.strategy} ({sc.quality}, estimator {sc.estimator}), fill-time error "
          f"{setup.fill_time_error:+.3g} s, {sc.duration:g} s{', SecOC on' if setup.secoc.enabled else ''} "
          f"-> {result.log}")
    print("  " + result.plant_summary.line())
    print("  " + result.tcu_summary.line())
    if injected:
        print("  injected: " + ", ".join(f"{n} {what}" for what, n in injected.items()))
    if not m["complete"]:
        print(f"  no complete shift: {m['reason']}")
        return 1
    for name in METRIC_NAMES:
        print(f"  {name:24s} {m[name]:10.4f}")
    return 0
