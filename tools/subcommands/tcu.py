"""shiftbench tcu: the TCU node (strategies and estimators) on any python-can bus.

Answers every complete plant cycle with the pressure commands and its status
frames, executes shift requests, and stops on SIGINT/SIGTERM (or after
--idle-exit seconds without plant frames) with a summary line.
"""
from __future__ import annotations

import time

import can

from ...dbc.params import ParameterError
from ...dbc.port import Port
from ...tcu.calibration import Calibration
from ...tcu.node import QUALITY_SOURCES, TcuNode, consumed_frames
from ..canbus import add_bus_arguments, bus_kwargs, open_bus
from ..errors import UserError
from ..noderun import add_node_arguments, add_priority_argument, node_process, settle
from ..simulation import STRATEGIES


def add_subparser(sub):
    p = sub.add_parser("tcu", help="run the TCU node on a CAN bus", description=__doc__.split("\n\n")[1])
    add_bus_arguments(p)
    add_node_arguments(p)
    add_priority_argument(p)
    p.add_argument("--calibration", metavar="TOML", help="TCU calibration, table [tcu] (default: tcu/calibration.toml)")
    p.add_argument("--strategy", choices=STRATEGIES, default="hybrid")
    p.add_argument("--quality", choices=tuple(QUALITY_SOURCES), default="accel")
    p.add_argument("--estimator", default="true",
                   help="quality-indicator source: " + "; ".join(f"{k}: {', '.join(v)}" for k, v in QUALITY_SOURCES.items()))
    p.add_argument("--nn-weights", metavar="NPZ", help="NN torque-estimator weights for --estimator nn (from nn-train)")
    p.add_argument("--idle-exit", type=float, metavar="SECONDS",
                   help="exit after this long without a plant cycle (default: run until stopped)")
    p.set_defaults(func=run)


def run(args):
    stop = node_process(args, "tcu")
    try:
        cal = Calibration.from_toml(args.calibration) if args.calibration else Calibration()
    except ParameterError as exc:
        raise UserError(str(exc)) from None
    kwargs = bus_kwargs(args)
    bus = open_bus(kwargs, "TCU bus")
    truth_bus = notifier = reader = None
    try:
        if args.truth_channel and args.estimator == "true":
            truth_bus = open_bus({**kwargs, "channel": args.truth_channel}, "truth bus")
            reader = can.BufferedReader()
            notifier = can.Notifier(truth_bus, [reader], timeout=0.1)
        node = TcuNode(Port(bus, consumed_frames(args.estimator)), args.strategy, args.quality, args.estimator,
                       cal, args.loop_time, log=lambda text: print(text, flush=True), nn_weights=args.nn_weights)
    except ParameterError as exc:
        bus.shutdown()
        raise UserError(str(exc)) from None
    settle()
    print(f"tcu: ready on {bus.channel_info}, {args.strategy}/{args.quality}/{args.estimator}, {args.mode}", flush=True)
    silent_since = time.monotonic()
    missed = False
    try:
        while not stop():
            done = node.service(args.loop_time if reader is None else 0.0)
            if reader is not None:
                done += node.service(0.0, reader)
                done += node.service(args.loop_time / 4)
            now = time.monotonic()
            if done:
                silent_since = now
                missed = False
            elif (args.mode == "realtime" and node.summary.cycles and not missed
                  and now - silent_since > 3 * args.loop_time):
                missed = True   # one miss per silence: the plant stopped or the bus is down
                node.summary.deadline_misses += 1
                print(f"tcu: no plant cycle for {3 * args.loop_time * 1e3:.0f} ms after cycle "
                      f"{node.summary.cycles}", flush=True)
            if args.idle_exit is not None and now - silent_since > args.idle_exit:
                break
    finally:
        if notifier is not None:
            notifier.stop()
        for b in (bus, truth_bus):
            if b is not None:
                b.shutdown()
    print(node.finish().line(), flush=True)
    return 0
