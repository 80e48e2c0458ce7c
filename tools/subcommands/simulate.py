"""shiftbench simulate: plant and TCU in one process over python-can's virtual bus, in lockstep.

The fast, deterministic path used by tests, figures and sweeps; writes the CAN
log (format by extension) and prints the shift-quality metrics.
"""
from __future__ import annotations

import dataclasses
import json
import sys

from tqdm import tqdm

from ...dbc.params import ParameterError
from ...plant import PlantParams
from ...plant.node import NodeTimeout
from ...plant.sensors import SensorParams
from ...tcu.calibration import Calibration
from ..errors import UserError
from ..metrics import METRIC_NAMES
from ..simulation import STRATEGIES, load_scenario, simulate


def add_subparser(sub):
    p = sub.add_parser("simulate", help="plant + TCU in one process over the virtual bus (lockstep), log + metrics",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("--scenario", metavar="TOML", help="scenario file: tables [simulate], [plant], [sensors], [tcu]")
    p.add_argument("--strategy", choices=STRATEGIES, help="shift strategy (default hybrid)")
    p.add_argument("--quality", choices=("accel", "torque"), help="quality indicator (default accel)")
    p.add_argument("--estimator", help="quality-indicator source: true, sensor, direct, baseline-a, baseline-b, "
                                       "scheme-a, scheme-b, nn (default true)")
    p.add_argument("--nn-weights", metavar="NPZ", help="NN torque-estimator weights for --estimator nn (from nn-train)")
    p.add_argument("--fill-time-error", type=float, metavar="SECONDS",
                   help="plant's true fill time minus the TCU's calibrated one (default 0)")
    p.add_argument("--duration", type=float, help="simulated seconds (default 2.6)")
    p.add_argument("--no-truth", dest="truth", action="store_false", default=None,
                   help="send no truth/instrumentation frames")
    p.add_argument("--log", default="simulate.blf", help="CAN log file, any python-can format (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=run)


def run(args):
    try:
        scenario = load_scenario(args.scenario, strategy=args.strategy, quality=args.quality,
                                 estimator=args.estimator, fill_time_error=args.fill_time_error,
                                 duration=args.duration, truth=args.truth, nn_weights=args.nn_weights)
        files = args.scenario
        plant = PlantParams.from_toml(files) if files else PlantParams()
        sensors = SensorParams.from_toml(files) if files else SensorParams()
        cal = Calibration.from_toml(files, "tcu") if files else Calibration()
        cycles = int(round(scenario.duration / scenario.loop_time))
        with tqdm(total=cycles, unit="cycle", disable=None, leave=False, file=sys.stderr) as bar:
            result = simulate(scenario, plant, cal, sensors, log=args.log, progress=bar.update)
    except (ParameterError, NodeTimeout) as exc:
        raise UserError(str(exc)) from None
    m = result.metrics
    if args.json:
        out = {"scenario": dataclasses.asdict(scenario), "log": result.log,
               "metrics": m, "plant": result.plant_summary.line(), "tcu": result.tcu_summary.line()}
        json.dump(out, sys.stdout, indent=2)
        print()
        return 0 if m["complete"] else 1
    sc = scenario
    print(f"simulate: {sc.strategy} ({sc.quality}, estimator {sc.estimator}), fill-time error "
          f"{sc.fill_time_error:+g} s, {sc.duration:g} s -> {result.log}")
    print("  " + result.plant_summary.line())
    print("  " + result.tcu_summary.line())
    if not m["complete"]:
        print(f"  no complete shift: {m['reason']}")
        return 1
    for name in METRIC_NAMES:
        print(f"  {name:24s} {m[name]:10.4f}")
    return 0
