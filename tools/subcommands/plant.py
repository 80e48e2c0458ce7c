"""shiftbench plant: the powertrain model as a CAN node on any python-can bus.

Publishes the sensor frames (pulse counters, torques, pressures) and the truth
frames each cycle and applies the TCU's pressure commands, in lockstep (waits
for the command that echoes each cycle) or in real time (on the clock, latest
valid command).  Stops after --duration simulated seconds or on SIGINT/SIGTERM
with a summary line.
"""
from __future__ import annotations

import sys

from ...dbc.params import ParameterError
from ...dbc.port import Port
from ...plant import PlantParams
from ...plant.node import CONSUMES, NodeTimeout, PlantNode
from ...plant.sensors import SensorParams
from ..canbus import add_bus_arguments, bus_kwargs, open_bus
from ..errors import UserError
from ..noderun import add_node_arguments, add_priority_argument, node_process, settle

EXIT_PEER_LOST = 3


def add_subparser(sub):
    p = sub.add_parser("plant", help="run the plant node on a CAN bus", description=__doc__.split("\n\n")[1])
    add_bus_arguments(p)
    add_node_arguments(p)
    add_priority_argument(p)
    p.add_argument("--params", metavar="TOML", help="plant parameters ([plant]) and sensors ([sensors])")
    p.add_argument("--duration", type=float, default=3.0, help="simulated seconds to run (default: %(default)s)")
    p.add_argument("--speed", type=float, default=8.0, help="initial vehicle speed, m/s (default: %(default)s)")
    p.add_argument("--hold-pressure", type=float, default=250.0, help="initial off-going pressure, kPa")
    p.add_argument("--fill-time-error", type=float, default=0.0, metavar="SECONDS",
                   help="add this to the plant's fill time (the TCU keeps its calibration)")
    p.add_argument("--no-truth", dest="truth", action="store_false", help="send no truth frames")
    p.add_argument("--no-torque-sensor", dest="torque_sensor", action="store_false",
                   help="the output-shaft torque sensor is switched off")
    p.add_argument("--timeout", type=float, default=2.0,
                   help="lockstep: seconds to wait for the TCU's command before giving up (default: %(default)s)")
    p.set_defaults(func=run)


def run(args):
    stop = node_process(args, "plant")
    try:
        params = PlantParams.from_toml(args.params) if args.params else PlantParams()
        params = params.replace(dt_c2=params.dt_c2 + args.fill_time_error)
        sensors = SensorParams.from_toml(args.params) if args.params else SensorParams()
    except ParameterError as exc:
        raise UserError(str(exc)) from None
    kwargs = bus_kwargs(args)
    bus = open_bus(kwargs, "plant bus")
    truth_bus = open_bus({**kwargs, "channel": args.truth_channel}, "truth bus") if args.truth_channel else None
    try:
        node = PlantNode(Port(bus, CONSUMES, truth_bus=truth_bus), params, sensors, args.loop_time,
                         speed=args.speed, P_hold=args.hold_pressure, torque_sensor=args.torque_sensor,
                         truth=args.truth)
        cycles = int(round(args.duration / args.loop_time))
        settle()
        print(f"plant: ready on {bus.channel_info}, {args.mode}, {cycles} cycles", flush=True)
        if args.mode == "lockstep":
            summary = node.run_lockstep(cycles, timeout=args.timeout, stop=stop)
        else:
            def lost(cycle):
                print(f"plant: TCU lost at cycle {cycle} (3 cycles without a valid command); "
                      f"running on the last command", file=sys.stderr, flush=True)
            summary = node.run_realtime(cycles, stop=stop, on_lost=lost)
    except NodeTimeout as exc:
        print(node.finish().line(), flush=True)
        print(f"shiftbench plant: error: {exc}", file=sys.stderr)
        return EXIT_PEER_LOST
    except ParameterError as exc:
        raise UserError(str(exc)) from None
    finally:
        bus.shutdown()
        if truth_bus is not None:
            truth_bus.shutdown()
    print(summary.line(), flush=True)
    return EXIT_PEER_LOST if summary.tcu_lost else 0
