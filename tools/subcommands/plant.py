"""shiftbench plant: the powertrain model as a CAN node on any python-can bus.

Describes itself (PlantProvenance), publishes the sensor frames (the speed
sensors of its kind, --sensors; torques, pressures) and the truth frames each
cycle and applies the
TCU's pressure commands, in lockstep (waits for the command that echoes each
cycle, at most --timeout s, the first one too: start the TCU first) or in real
time (on the clock, latest valid command).  Stops after the scenario's duration
or on SIGINT/SIGTERM with a summary line; exit code 3 when the TCU was lost.
A series (--shifts N) runs N segments of --duration; BenchReset frames put the
plant back in first gear with the truth of the shift they name.  --brake-max gives
the driver's brake pedal (BenchDriver.Brake) its wheel brakes (shiftbench drive --bench).
"""
from __future__ import annotations

import sys

from ..running.canbus import add_bus_arguments, close_bus, node_bus_config, open_bus, open_log
from ..running.noderun import StopFlag, add_node_arguments, add_priority_argument, add_reconnect_argument, go_realtime, settle
from ..running.runargs import NODE_OPTIONS, add_setup_arguments, node_layers, prepare_run, setup_from_args



def add_arguments(p):
    add_bus_arguments(p)
    add_node_arguments(p)
    add_priority_argument(p, "plant")
    add_setup_arguments(p, NODE_OPTIONS)
    p.add_argument("--timeout", type=float, default=2.0,
                   help="lockstep: seconds to wait for each TCU command before giving up (default: %(default)s)")
    p.add_argument("--first-timeout", type=float, metavar="SECONDS",
                   help="lockstep: seconds to wait for the TCU's first command (default: --timeout)")
    p.add_argument("--miss-after", type=float, metavar="SECONDS",
                   help="lockstep: a command not come within this long is lost, the cycle runs without it "
                        "(default with --faults: 0.25; without: a lost command ends the run after --timeout)")
    p.add_argument("--brake-max", type=float, metavar="N_M",
                   help="the wheel brake torque (N m) at full brake pedal (BenchDriver.Brake; a drive's: "
                        "15 kN at the tyres; default: no brake pedal)")
    add_reconnect_argument(p)


def run(args):
    from ...errors import PeerLost, UsageError
    from ...plant.node import CONSUMES, HEARS
    from ...port import Port
    for name in ("timeout", "first_timeout", "reconnect", "miss_after"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise UsageError(f"--{name.replace('_', '-')} {value:g}: must be > 0 s")
    if args.brake_max is not None and not args.brake_max >= 0:
        raise UsageError(f"--brake-max {args.brake_max:g}: a brake torque is >= 0 N m")
    stop = StopFlag()
    setup = setup_from_args(args)
    key, _ = prepare_run(args, setup, args.log)
    sc = setup.scenario
    log = open_log(args.log) if args.log else None
    bus = truth_bus = node = None
    wrap, secoc = node_layers(setup, "PLANT", key, log)
    # the acceptance filter: the plant's frames and those of the engine controller it runs
    config = node_bus_config(args, HEARS + (secoc.consumes if secoc is not None else ()))
    truth_config = {**config, "channel": args.truth_channel} if args.truth_channel else None
    miss_after = args.miss_after if args.miss_after is not None else 0.25 if setup.faults is not None else None

    def reopen(which):
        bus = open_bus(truth_config if which == "truth" else config, f"plant {which} bus")
        return bus if which == "truth" else wrap(bus)
    try:
        bus = wrap(open_bus(config, "plant bus"))
        if truth_config:
            truth_bus = open_bus(truth_config, "truth bus")
        port = Port(bus, CONSUMES, truth_bus=truth_bus, tap=log, tap_received=True,
                    reopen=reopen if args.mode == "realtime" else None, reconnect_s=args.reconnect, secoc=secoc)
        node = setup.plant_node(port, **({"brake_max": args.brake_max} if args.brake_max else {}))
        cycles = sc.timing(node.port.contract)[2] * sc.shifts
        settle()
        if args.mode == "realtime":
            go_realtime(args.rt_priority, "plant")
        print(f"plant: ready on {bus.channel_info}, {args.mode}, {cycles} cycles, fill-time error "
              f"{setup.fill_time_error:+.3g} s", flush=True)
        try:
            if args.mode == "lockstep":
                summary = node.run_lockstep(cycles, timeout=args.timeout, stop=stop, first_timeout=args.first_timeout,
                                            miss_after=miss_after)
            else:
                def lost(cycle, why):
                    print(f"plant: TCU lost at cycle {cycle} (3 cycles without a valid command: {why}); "
                          f"running on the last command", file=sys.stderr, flush=True)
                summary = node.run_realtime(cycles, stop=stop, on_lost=lost)
        except PeerLost:   # the TCU or the transport: the summary, then the one line
            print(node.finish().line(), flush=True)
            raise
    finally:
        held = (node.port.bus, node.port.truth_bus) if node is not None else (bus, truth_bus)   # reopened ones too
        for b in dict.fromkeys(b for b in held if b is not None):
            close_bus(b)
        if log is not None:
            log.stop()
    print(summary.line(), flush=True)
    return 3 if summary.tcu_lost else 0
