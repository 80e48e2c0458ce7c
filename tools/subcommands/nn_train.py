"""shiftbench nn-train: train the chapter-4 NN torque estimator from test-shift CAN logs."""
from __future__ import annotations

import json

from ...dbc.params import ParameterError
from ...tcu.calibration import Calibration
from ...tcu.nn import load_weights, save_weights
from ..errors import UserError
from ..estimation import train_nn_on_logs


def add_subparser(sub):
    p = sub.add_parser("nn-train", help="train the NN torque estimator from test-shift logs",
                       description="Train NN1-NN6 (chapter 4) on the TCU-side signals of test-shift logs "
                                   "(pulse-count speeds, engine torque, pressures; no truth), retraining "
                                   "after each shift and keeping the better weights per stage.")
    p.add_argument("logs", nargs="+", metavar="LOG", help="test-shift CAN logs, any python-can format")
    p.add_argument("--out", required=True, metavar="NPZ", help="weights file to write")
    p.add_argument("--init", metavar="NPZ", help="start from these weights (default: seeded random)")
    p.add_argument("--calibration", metavar="TOML", help="TCU calibration (teeth counts), table [tcu]")
    p.add_argument("--epochs", type=int, default=150, help="training cycles per stage (default %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the training summary as JSON")
    p.set_defaults(func=run)


def run(args):
    if args.epochs < 1:
        raise UserError(f"--epochs {args.epochs}: must be >= 1")
    try:
        cal = Calibration.from_toml(args.calibration) if args.calibration else Calibration()
        nets = load_weights(args.init) if args.init else None
        nets, summary = train_nn_on_logs(args.logs, cal, nets, args.epochs, args.seed)
        save_weights(args.out, nets)
    except ParameterError as exc:
        raise UserError(str(exc)) from None
    if args.json:
        print(json.dumps({"out": args.out, "shifts": summary}))
    else:
        for s in summary:
            print(f"nn-train: {s['log']}: " + ", ".join(f"stage {k} E {a:.4g} -> {b:.4g}" for k, (a, b) in s["E"].items()))
        print(f"nn-train: wrote {args.out}")
