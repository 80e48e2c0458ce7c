"""shiftbench nn-train: train the chapter-4 NN torque estimator from test-shift CAN logs.

Trains NN1-NN6 (chapter 4) on the TCU-side signals of test-shift logs
(the speed sensors' speeds, engine torque, pressures; no truth), retraining
after each shift and keeping the better weights per stage.  The logs must be of
the calibration's sensor kind (--sensors sets it).
"""
from __future__ import annotations

import json

from ...dbc.enums import SENSOR_KINDS
from ...tcu.calibration import Calibration
from ...tcu.nn import EPOCHS, load_weights, save_weights
from ...errors import UsageError
from ...params import read_toml
from ..thesis.estimation import train_nn_on_logs


def add_arguments(p):
    p.add_argument("logs", nargs="+", metavar="LOG", help="test-shift CAN logs, any python-can format")
    p.add_argument("--out", required=True, metavar="NPZ", help="weights file to write")
    p.add_argument("--init", metavar="NPZ", help="start from these weights (default: seeded random)")
    p.add_argument("--calibration", metavar="TOML", help="TCU calibration (teeth counts), table [tcu]")
    p.add_argument("--sensors", choices=SENSOR_KINDS, help="the logs' sensor kind (default: the calibration's)")
    p.add_argument("--epochs", type=int, default=EPOCHS, help="training cycles per stage (default %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the training summary as JSON")


def run(args):
    if args.epochs < 1:
        raise UsageError(f"--epochs {args.epochs}: must be >= 1")
    table = read_toml(args.calibration).get("tcu", {}) if args.calibration else None
    cal = Calibration.for_kind(args.sensors, table, where=f"{args.calibration} [tcu]" if table is not None else None)
    nets = load_weights(args.init) if args.init else None
    nets, summary = train_nn_on_logs(args.logs, cal, nets, args.epochs, args.seed)
    save_weights(args.out, nets)
    if args.json:
        print(json.dumps({"out": args.out, "shifts": summary}))
    else:
        for s in summary:
            print(f"nn-train: {s['log']}: " + ", ".join(f"stage {k} E {a:.4g} -> {b:.4g}" for k, (a, b) in s["E"].items()))
        print(f"nn-train: wrote {args.out}")
