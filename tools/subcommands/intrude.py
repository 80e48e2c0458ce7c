"""shiftbench intrude: a third sender on the bus that forges and replays frames (faults forge and replay).

Listens to every frame, learns the plant's cycle and each message's last frame,
and at each new plant cycle inside a fault's window sends its forged or replayed
frames at once, each announced by a FaultInjection frame (``--faults FILE``: its
``forge`` and ``replay`` faults; a ``bench --faults`` starts one itself).  Stops on
SIGINT/SIGTERM, or --idle-exit seconds after the last plant frame, with a
summary line.
"""
from __future__ import annotations

import time

from ..running.canbus import add_bus_arguments, bus_config, close_bus, open_bus, open_log


def add_arguments(p):
    add_bus_arguments(p)
    p.add_argument("--faults", metavar="TOML", required=True, help="the faults: a file with a [faults] table")
    p.add_argument("--loop-time", type=float, metavar="SECONDS", help="plant cycle (default: the DBC's)")
    p.add_argument("--secoc", choices=("on", "off"), default="off",
                   help="the run's SecOC (a message named in a fault is forged as the run carries it: secured or not)")
    p.add_argument("--log", metavar="FILE", help="log the frames this node sends (any python-can format)")
    p.add_argument("--idle-exit", type=float, metavar="SECONDS", help="exit this long after the last plant frame")


def run(args):
    from ...dbc.spec import contract
    from ...errors import UsageError
    from ..faults.layer import Intruder, load_faults, replay_sources
    from ..running.noderun import StopFlag
    plan = load_faults(args.faults)
    if not plan.third_sender():
        raise UsageError(f"{args.faults}: no forge or replay fault: nothing for an intruder to do")
    c = contract()
    sources = replay_sources(plan, c)
    stop = StopFlag()
    log = open_log(args.log) if args.log else None
    bus = open_bus(bus_config(args), "intruder bus")
    try:
        intruder = Intruder(bus, plan, c, args.loop_time, tap=log, sources=sources, secoc=args.secoc == "on")
        print(f"intrude: ready on {bus.channel_info}, {len(intruder.faults)} faults", flush=True)
        last = None
        while not stop():
            heard = intruder.heard
            intruder.service(0.05)
            now = time.monotonic()
            if intruder.heard != heard:
                last = now
            elif args.idle_exit is not None and last is not None and now - last > args.idle_exit:
                break
    finally:
        close_bus(bus)
        if log is not None:
            log.stop()
    sent = ", ".join(f"{n} {kind.name.lower()} {c.by_id[fid].name if fid in c.by_id else hex(fid)}"
                     for (kind, fid), n in sorted(intruder.injected.items())) or "nothing"
    print(f"intrude: {intruder.heard} frames heard, sent {sent}", flush=True)
    return 0
