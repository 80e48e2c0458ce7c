"""shiftbench simulate: plant and TCU in one process over python-can's virtual bus, in lockstep.

The fast, deterministic path used by tests, figures and sweeps; writes the CAN
log (format by extension) with the run's provenance and prints the
shift-quality metrics of the plant's truth taken in-process (analyze of the log
measures its truth frames: docs/metrics.md says how far the two may differ).
"""
from __future__ import annotations

import json
import sys

from ..logs.metrics import METRIC_NAMES
from ..running.runargs import ONE_SHIFT_OPTIONS, add_setup_arguments, prepare_run, setup_from_args



#: what simulate's metrics are measured on (docs/metrics.md: how far analyze of the log may differ)
IN_PROCESS = ("metrics of the plant's truth rows in-process, in full precision (analyze of the log: the truth "
              "frames, within their resolution)")


def add_arguments(p):
    add_setup_arguments(p, ONE_SHIFT_OPTIONS)
    p.add_argument("--log", default="simulate.blf", help="CAN log file, any python-can format (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")


def run(args):
    from tqdm import tqdm

    from ...dbc import contract
    from ..running.simulation import simulate
    setup = setup_from_args(args)
    key, files = prepare_run(args, setup, args.log)
    sc = setup.scenario
    cycles = sc.timing(contract())[2]
    with tqdm(total=cycles, unit="cycle", disable=None, leave=False, file=sys.stderr) as bar:
        result = simulate(setup, log=args.log, progress=bar.update, secoc_key=key, files=files)
    m = result.metrics
    injected = {f"{kind.name} {contract().by_id[fid].name if fid in contract().by_id else f'0x{fid:03X}'}": n
                for (kind, fid), n in sorted(result.injected.items())}
    if args.json:
        out = {"scenario": sc.values(), "fill_time_error": setup.fill_time_error, "log": result.log,
               "metrics": m, "plant": result.plant_summary.line(), "tcu": result.tcu_summary.line(),
               "injected": injected, "secoc": setup.secoc.enabled, "metrics_from": IN_PROCESS}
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
    print(f"  {IN_PROCESS}" + ("" if sc.truth else "; the log has no truth frames, so analyze has no metrics of it"))
    for name in METRIC_NAMES:
        print(f"  {name:24s} {m[name]:10.4f}")
    return 0
