"""shiftbench replay: send a CAN log onto a bus at its recorded timing; with --against, a TCU's regression test.

Sends the log's frames (any python-can format) with python-can's MessageSync at
their recorded timestamps (--speed FACTOR: faster or slower), only some of them
with --ids (IDs or message names) or --sender (the DBC's nodes), --loop to
repeat, and prints how late the frames went out against the recorded schedule
(p50/p99/max).  --against tcu starts a TCU node in this process on the same bus,
built from the log's TcuProvenance (--strategy, --calibration: another TCU);
--against bus takes the commands of whatever TCU answers on the bus.  Either way
the replay sends the TCU's inputs (by default: the frames the TCU under test
consumes, or for a TCU on the bus those of PLANT and BENCH, the sensor frames
and the shift request) and compares the TcuPressureCmd the TCU
answers with the recorded ones, cycle by cycle: exit code 0 when they are the
same, 1 with the first divergence.
"""
from __future__ import annotations

from ..running.canbus import add_bus_arguments, bus_config, close_bus, node_bus_config, open_bus

#: the senders replayed to a TCU on the bus (--against bus) when neither --sender nor --ids is given: its inputs
TCU_INPUTS = ("PLANT", "BENCH")


def _nodes(text):
    return tuple(filter(None, (n.strip() for n in text.split(","))))


def add_arguments(p):
    p.add_argument("log", metavar="LOG", help="the CAN log to replay (any python-can format, .gz too)")
    add_bus_arguments(p)
    p.add_argument("--ids", metavar="LIST", help="replay only these frames: IDs (0x110, 272) or message names, "
                                                 "comma-separated")
    p.add_argument("--sender", metavar="NODE", action="append", type=_nodes,
                   help="replay only the frames of these DBC nodes (TCU, PLANT, BENCH, ECM; comma-separated or "
                        "repeated; a node's frames include those it simulates: PLANT's the ECM's)")
    p.add_argument("--loop", nargs="?", type=int, const=0, metavar="N",
                   help="replay the log N times (no N: until SIGINT/SIGTERM)")
    p.add_argument("--speed", type=float, default=1.0, metavar="FACTOR",
                   help="timing factor: 2 replays twice as fast, 0.5 at half speed (default: %(default)s)")
    g = p.add_argument_group("regression test of a TCU (open loop)")
    g.add_argument("--against", choices=("tcu", "bus"),
                   help="compare the TCU's TcuPressureCmd with the log's: tcu starts one in this process from "
                        "the log's provenance; bus: a TCU already on the bus answers")
    g.add_argument("--strategy", help="--against tcu: this shift strategy instead of the log's")
    g.add_argument("--calibration", metavar="TOML", help="--against tcu: the [tcu] keys of this file over the log's "
                                                         "calibration")
    g.add_argument("--nn-weights", metavar="NPZ", help="--against tcu: the weights of a TCU with estimator nn")
    g.add_argument("--idle", type=float, default=2.0, metavar="SECONDS",
                   help="after the replay, wait this long for the TCU's last commands (default: %(default)s)")


def run(args):
    import can

    from ...dbc import contract
    from ...errors import UsageError
    from ..logs.reading import read_log
    from ..logs.replay import COMMAND, CommandRecord, TcuUnderTest, first_divergence, frame_ids, replay, sender_ids, \
        tcu_setup
    from ...tcu.node import consumed_frames
    from ..running.noderun import StopFlag
    c = contract()
    if args.loop is not None and args.loop < 0:
        raise UsageError(f"--loop {args.loop}: a number of passes >= 1 (or none: until stopped)")
    if args.against is None and (args.strategy or args.calibration or args.nn_weights):
        raise UsageError("--strategy, --calibration and --nn-weights choose the TCU of --against tcu")
    if args.against == "bus" and (args.strategy or args.calibration or args.nn_weights):
        raise UsageError("--strategy, --calibration and --nn-weights choose the TCU of --against tcu, not one on the bus")
    if args.against is not None and args.loop is not None:
        raise UsageError("--against compares one pass: a second one restarts the cycles the TCU has answered")
    if not args.idle > 0:
        raise UsageError(f"--idle {args.idle:g}: must be > 0 s")
    if args.log == "-":
        raise UsageError("replay reads its log from a file (each pass reads it again), not from standard input")
    decoded = read_log(args.log, progress=False)   # a log that is no log is refused here, before any bus opens
    senders = tuple(n for group in args.sender or () for n in group)
    setup = tcu_setup(decoded, args.log, args.strategy, args.calibration, args.nn_weights) \
        if args.against == "tcu" else None
    files = setup.read_files() if setup is not None else None   # its NN weights, before any bus opens
    if setup is not None and not senders and not args.ids:   # the frames the TCU under test consumes
        ids = frozenset(c.spec(n).frame_id for n in consumed_frames(setup.scenario.estimator))
    else:
        if args.against is not None and not senders and not args.ids:
            senders = TCU_INPUTS
        ids = sender_ids(senders, c) if senders else None
    if args.ids:
        ids = frame_ids(args.ids, c) if ids is None else ids & frame_ids(args.ids, c)
    if args.against is not None:
        if COMMAND not in decoded.messages:
            raise UsageError(f"{args.log}: no {COMMAND} in the log: nothing to compare a TCU's commands with")
        command_id = c.spec(COMMAND).frame_id
        if ids is None or command_id in ids:
            raise UsageError(f"--against: the log's own {COMMAND} would be replayed too; replay the TCU's inputs "
                             f"(--sender PLANT,BENCH)")
        if c.spec("BenchShiftRequest").frame_id not in ids:
            print("replay: the log's BenchShiftRequest is not replayed: the TCU under test gets no shift request",
                  flush=True)
    config = bus_config(args)
    if args.against is not None and not config.get("can_filters"):
        # the replay hears the TCU's commands only (a hub then forwards it nothing else)
        config["can_filters"] = [{"can_id": c.spec(COMMAND).frame_id, "can_mask": 0x7FF, "extended": False}]
    stop = StopFlag()
    recorded = live = notifier = tcu = None
    bus = open_bus(config, "replay bus")
    try:
        if args.against is not None:
            recorded, live = CommandRecord(c), CommandRecord(c)
            notifier = can.Notifier(bus, [live], timeout=0.05)
        if setup is not None:
            tcu_config = node_bus_config(args, consumed_frames(setup.scenario.estimator))   # its inputs only
            tcu_bus = open_bus(tcu_config, "TCU bus")
            try:
                tcu = TcuUnderTest(setup, tcu_bus, files).start()
            except BaseException:
                close_bus(tcu_bus)
                raise
            sc = setup.scenario
            print(f"replay: TCU under test {sc.strategy}/{sc.quality}/{sc.estimator}, fill time "
                  f"{setup.calibration.fill_time:g} s", flush=True)
        passes = 1 if args.loop is None else (args.loop or None)
        result = replay(bus, args.log, ids, args.speed, passes, recorded, stop)
        if live is not None and recorded.cycles:
            live.wait(max(recorded.cycles), args.idle)
    finally:
        if notifier is not None:
            notifier.stop()
        summary = None
        try:
            if tcu is not None:
                summary = tcu.stop()
        finally:
            if tcu is not None:
                close_bus(tcu.node.port.bus)
            close_bus(bus)
    jitter = result.jitter.report()
    late = ", late p50/p99/max {p50:.3f}/{p99:.3f}/{max:.3f} ms".format(**jitter) if jitter else ""
    print(f"replay: {result.sent} frames of {args.log} sent on {bus.channel_info}, {result.passes} "
          f"pass{'es' if result.passes != 1 else ''} at speed {args.speed:g}{late}", flush=True)
    if summary is not None:
        print(summary.line(), flush=True)
    if recorded is None:
        return 0
    divergence = first_divergence(recorded, live)
    dt = decoded.loop_time
    if divergence is None:
        print(f"replay: {COMMAND} of {len(recorded.cycles)} cycles compared: no divergence", flush=True)
        return 0
    differ = sum(live.cycles.get(k) != v for k, v in recorded.cycles.items())
    print(f"replay: {COMMAND}: {divergence.line(dt)}; {differ} of {len(recorded.cycles)} cycles differ", flush=True)
    return 1
