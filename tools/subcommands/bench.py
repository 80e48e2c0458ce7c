"""shiftbench bench: a bench run with plant and TCU as separate processes on one CAN bus.

Starts a loopback hub when no bus is given (otherwise uses it, e.g.
``--interface socketcan --channel vcan0``), then the TCU and the plant as
subprocesses, records the bus to a log, schedules the shift request, waits
for the plant to finish (or --timeout), stops everything and prints the
metrics decoded from what it recorded.
"""
from __future__ import annotations

import time

import can

from ...dbc.port import Port
from ..canbus import add_bus_arguments, bus_kwargs, open_bus, open_log
from ..children import Child
from ..decode import FrameTable, decode_frames
from ..errors import UserError
from ..analysis import shift_rows
from ..metrics import METRIC_NAMES
from ..simulation import STRATEGIES


def add_subparser(sub):
    p = sub.add_parser("bench", help="hub + plant + TCU as processes, logged, with a shift request",
                       description=__doc__.split("\n\n")[1])
    add_bus_arguments(p)
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--loop-time", type=float, default=0.016)
    p.add_argument("--strategy", choices=STRATEGIES, default="hybrid")
    p.add_argument("--quality", choices=("accel", "torque"), default="accel")
    p.add_argument("--estimator", default="true")
    p.add_argument("--fill-time-error", type=float, default=0.0, metavar="SECONDS")
    p.add_argument("--duration", type=float, default=2.6, help="simulated seconds (default: %(default)s)")
    p.add_argument("--t-shift", type=float, default=0.5, help="shift request time, s (default: %(default)s)")
    p.add_argument("--no-truth", dest="truth", action="store_false",
                   help="the plant sends no truth frames (no metrics then; the TCU needs an estimator)")
    p.add_argument("--log", default="bench.blf", help="log file, any python-can format (default: %(default)s)")
    p.add_argument("--timeout", type=float, default=120.0, help="wall seconds before the run is abandoned")
    p.set_defaults(func=run)


def bus_args(kwargs):
    out = []
    for key in ("interface", "channel", "bitrate"):
        if kwargs.get(key) is not None:
            out += [f"--{key}", str(kwargs[key])]
    return out


def run(args):
    kwargs = bus_kwargs(args)
    children = []
    hub = None
    try:
        if "interface" not in kwargs:
            hub = Child("hub", ["hub", "--port", "0"] + (["--realtime"] if args.mode == "realtime" else []))
            children.append(hub)
            url = hub.wait_for(r"listening on (ws://\S+)", 20).group(1)
            kwargs = {"interface": "remote", "channel": url}
        bus = open_bus(kwargs, "bench bus")
        table = FrameTable()
        logger = open_log(args.log)
        notifier = can.Notifier(bus, [table, logger], timeout=0.1)
        port = Port(bus, (), tap=logger)
        node_args = bus_args(kwargs) + ["--mode", args.mode, "--loop-time", str(args.loop_time)]
        # real time: the plant (the clock) above the TCU above the hub, so a burst of frames
        # being forwarded never delays the cycle itself
        tcu = Child("tcu", ["tcu", *node_args, "--strategy", args.strategy, "--quality", args.quality,
                            "--estimator", args.estimator, "--rt-priority", "15"])
        children.append(tcu)
        tcu.wait_for(r"^tcu: ready", 30)
        port.send("BenchShiftRequest", {"TargetGear": 2, "RequestCounter": 1,
                                         "AtCycle": int(round(args.t_shift / args.loop_time))})
        plant = Child("plant", ["plant", *node_args, "--rt-priority", "20", "--duration", str(args.duration),
                                "--fill-time-error", str(args.fill_time_error)] + ([] if args.truth else ["--no-truth"]))
        children.append(plant)
        try:
            code = plant.proc.wait(args.timeout)
        except Exception:
            raise UserError(f"the plant did not finish within {args.timeout:g} s") from None
        time.sleep(0.2)   # let the last frames reach the recorder
        tcu.stop()
        notifier.stop()   # stops the listeners too: the log is closed here
        bus.shutdown()
    finally:
        for child in reversed(children):
            child.stop()
    for child in (tcu, plant):
        for line in child.lines:
            if line.startswith(("plant: ", "tcu: ")) and "ready" not in line:
                print(line)
    if code != 0:
        print(f"bench: the plant exited with code {code}")
    decoded = decode_frames(table, loop_time=args.loop_time)
    row = shift_rows(decoded, args.log)[0]
    print(f"bench: {decoded.frames} frames recorded -> {args.log}")
    if not row["complete"]:
        print(f"bench: no complete shift ({row['reason']})")
        return 1
    for name in METRIC_NAMES:
        value = row[name]
        print(f"  {name:24s} {value:10.4f}" if value is not None else f"  {name:24s} {'n/a':>10s}")
    return 0 if code == 0 else code
