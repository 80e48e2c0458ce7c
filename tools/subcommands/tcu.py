"""shiftbench tcu: the TCU node (strategies and estimators) on any python-can bus.

Answers every complete plant cycle with the pressure commands and its status
frames (describing itself on TcuProvenance before the first), executes shift
requests (BenchShiftRequest: shiftbench request, or a bench) and test-cell
resets (BenchReset), serves UDS diagnostics (0x7E1/0x7DF -> 0x7E9; shiftbench diag),
learns its fill time from shift to shift with --adapt
(--adaptation FILE: its memory, read at start and written back on a clean stop),
chooses every gear itself with --schedule (and launches on first gear's element with --launch:
shiftbench drive --bench), and stops on SIGINT/SIGTERM, or --idle-exit seconds after the last plant cycle,
with a summary line.
"""
from __future__ import annotations

import time

from ..running.canbus import add_bus_arguments, close_bus, node_bus_config, open_bus, open_log
from ..running.noderun import StopFlag, add_node_arguments, add_priority_argument, add_reconnect_argument, go_realtime, settle
from ..running.runargs import (NODE_OPTIONS, add_adaptation_argument, adaptation_from_args, add_setup_arguments,
                               node_layers, prepare_run, setup_from_args)



def add_arguments(p):
    add_bus_arguments(p)
    add_node_arguments(p)
    add_priority_argument(p, "tcu")
    add_setup_arguments(p, NODE_OPTIONS)
    add_adaptation_argument(p)
    p.add_argument("--idle-exit", type=float, metavar="SECONDS",
                   help="exit this long after the last plant cycle, not counting time with the transport "
                        "down (default: run until stopped)")
    add_reconnect_argument(p)
    p.add_argument("--schedule", metavar="NAME|TOML",
                   help="run this shift schedule (a shipped name or a TOML file with [schedule]): the TCU picks every "
                        "gear from the driver's BenchDriver and the output speed (shiftbench drive --bench)")
    p.add_argument("--launch", action="store_true",
                   help="first gear's element is the launch clutch (docs/drive.md; on by itself at --speed 0)")
    p.add_argument("--diag-identifiers", metavar="FILE",
                   help="UDS identifier file: IDs, DIDs, the SecurityAccess secret (default: the installed "
                        "diagnostics.toml; docs/diagnostics.md)")


def run(args):
    import can

    from ...dbc import contract
    from ...dbc.diagnostics import identifiers, load
    from ...errors import PeerLost, UsageError
    from ...port import Port
    from ...tcu.node import consumed_frames
    from ...tcu.uds import attach
    for name in ("idle_exit", "reconnect"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise UsageError(f"--{name.replace('_', '-')} {value:g}: must be > 0 s")
    stop = StopFlag()
    setup = setup_from_args(args)
    schedule = None
    if args.schedule:
        from ...tcu.schedule import load_schedule
        schedule = load_schedule(args.schedule)
    key, files = prepare_run(args, setup, args.log)
    sc = setup.scenario
    adaptation = adaptation_from_args(args, setup, sc.timing(contract())[0], lambda text: print(text, flush=True))
    log = open_log(args.log) if args.log else None
    bus = truth_bus = notifier = node = None
    realtime = args.mode == "realtime"
    wrap, secoc = node_layers(setup, "TCU", key, log)
    diagnostic = load(args.diag_identifiers) if args.diag_identifiers else identifiers()
    config = node_bus_config(args, consumed_frames(sc.estimator) + (secoc.consumes if secoc is not None else ()),
                             (diagnostic.request, diagnostic.functional))
    try:
        bus = wrap(open_bus(config, "TCU bus"))
        reader = None
        if args.truth_channel and sc.estimator == "true":
            truth_bus = open_bus({**config, "channel": args.truth_channel}, "truth bus")
            reader = can.BufferedReader()
            notifier = can.Notifier(truth_bus, [reader] + ([log] if log else []), timeout=0.1)
        port = Port(bus, consumed_frames(sc.estimator), tap=log, tap_received=True,
                    reopen=(lambda which: wrap(open_bus(config, "TCU bus"))) if realtime else None,
                    reconnect_s=args.reconnect, secoc=secoc)
        # the frames of one plant cycle arrive back to back: in real time one missing after a quarter
        # cycle is lost; in lockstep a stall of the transport must not make the TCU answer with stale
        # values (the run would no longer be simulate's), so it waits LOCKSTEP_PARTIAL_WAIT s, within
        # the plant's wait for a command when faults drop frames
        dt = sc.loop_time or port.contract.loop_time
        node = setup.tcu_node(port, log=lambda text: print(text, flush=True), files=files, truth_source=reader,
                              adaptation=adaptation, partial_wait=0.25 * dt if realtime else LOCKSTEP_PARTIAL_WAIT,
                              gap_after=3 * dt if realtime else None, schedule=schedule,
                              **({"launch": True} if args.launch else {}))
        if args.diag_identifiers:
            attach(node, diagnostic)
        settle()
        if realtime:
            go_realtime(args.rt_priority, "tcu")
        print(f"tcu: ready on {bus.channel_info}, {sc.strategy}/{sc.quality}/{sc.estimator}, {args.mode}", flush=True)
        try:
            serve(node, args, stop)
        except PeerLost:   # the transport failed: the summary, then the one line
            print(node.finish().line(), flush=True)
            raise
    finally:
        if notifier is not None:
            notifier.stop()
        for b in dict.fromkeys(b for b in (node.port.bus if node else bus, truth_bus) if b is not None):
            close_bus(b)
        if log is not None:
            log.stop()
    print(node.finish().line(), flush=True)
    if node.diagnostics.server.requests:
        print(node.diagnostics.server.line(), flush=True)
    saved = adaptation.save()   # a clean stop: the adaptation memory goes back to its file
    if saved:
        print(f"tcu: {saved}", flush=True)
    return 0


#: s a lockstep TCU waits for the rest of a plant cycle's frames (the plant's --miss-after default is 0.25 s)
LOCKSTEP_PARTIAL_WAIT = 0.1


def serve(node, args, stop):
    """Answer plant cycles until stopped, or --idle-exit after the last one (the time with the transport down
    not counted)."""
    idle_since = None         # monotonic time of the last cycle answered, or of the transport coming back
    while not stop():
        node.port.maintain()
        node.service(node.loop_time)
        if node.answered_at is None:
            continue
        now = time.monotonic()
        idle_since = now if node.port.lost is not None else max(idle_since or 0.0, node.answered_at)
        if args.idle_exit is not None and now - idle_since > args.idle_exit:
            break
