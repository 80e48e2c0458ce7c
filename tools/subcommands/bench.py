"""shiftbench bench: a bench run with plant and TCU as separate processes on one CAN bus.

Serves a loopback hub from its own process when no bus is given (otherwise uses
the bus, e.g. ``--interface socketcan --channel vcan0``), starts the TCU and the
plant as subprocesses with the same scenario and calibration, records the bus
to a log (its own provenance first), schedules the shift request (a series'
resets and requests as the plant's cycles pass: shiftbench series --bench),
waits for the plant to finish (or --timeout), stops everything and prints the
metrics decoded from what it recorded.
"""
from __future__ import annotations

import time

from ..canbus import add_bus_arguments, bus_argv, bus_config, close_bus, open_bus, open_log
from ..runargs import add_setup_arguments, check_log_format, node_layers, secoc_key, setup_argv, setup_from_args
from . import plant as plant_command
from . import tcu as tcu_command

FIRST_COMMAND_WAIT = 60.0   # s: a TCU start-up on a loaded machine, its first answer included
DRAIN_QUIET, DRAIN_MAX = 0.3, 10.0   # s: the recording ends this long after the last frame, at the latest
FIELDS = ("sensors", "strategy", "quality", "estimator", "nn_weights", "fill_time_error", "duration", "t_shift",
          "speed", "loop_time", "truth", "torque_sensor", "tip_in")


def add_arguments(p):
    add_bus_arguments(p)
    add_setup_arguments(p, FIELDS)
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--log", default="bench.blf", help="log file, any python-can format (default: %(default)s)")
    p.add_argument("--timeout", type=float, default=120.0, help="wall seconds before the run is abandoned")


def run(args):
    setup = setup_from_args(args)   # refuse bad parameters before anything starts
    table, children = run_bench(args, setup)
    return report(args, table, children)


def run_bench(args, setup):
    """Run ``setup`` on a bench of processes; (the recorded :class:`FrameTable`, the children)."""
    from ...errors import UsageError
    from ..children import Child
    from ..decode import FrameTable
    from ..hub import start_hub, stop_hub
    from ..noderun import settle
    from ..series import PlantCycles, Scheduler, schedule, send_event
    from ...port import Port
    config = bus_config(args)
    if config.get("interface") == "virtual":
        raise UsageError("a python-can virtual bus lives inside one process and cannot carry a bench of processes: "
                         "use the hub (no --interface), --interface socketcan --channel vcan0, or "
                         "shiftbench simulate for one process")
    key = secoc_key(args, setup.secoc.enabled)
    check_log_format(args.log, setup.secoc.enabled)
    sc = setup.scenario
    children = []
    table = FrameTable()
    logger = bus = hub = None
    # this process serves the hub: a full garbage collection over the libraries it imported (numba, scipy,
    # pyarrow, cantools) paused it for 24-92 ms, every node missing its cycles meanwhile
    settle()
    try:
        logger = open_log(args.log)
        if "interface" not in config:
            hub = start_hub()
            config = {"interface": "remote", "channel": hub.url}
        wrap, secoc = node_layers(setup, "BENCH", key, logger)
        bus = wrap(open_bus(config, "bench bus"))
        port = Port(bus, (), tap=logger, secoc=secoc)
        node_args = bus_argv(config) + ["--mode", args.mode]
        # the lockstep plant starts with the TCU (an interpreter start-up each) and waits up to
        # FIRST_COMMAND_WAIT s for its first answer; the real-time plant starts its clock at once, so
        # it comes after the TCU.  Real time: the plant (the clock) runs above the TCU, so a burst of
        # frames being forwarded never delays the cycle itself
        memory = ["--adaptation", args.adaptation] if getattr(args, "adaptation", None) else []
        tcu = Child("tcu", ["tcu", *node_args, "--rt-priority", "15", *setup_argv(args, tcu_command.FIELDS), *memory])
        children.append(tcu)
        plant_args = ["plant", *node_args, "--rt-priority", "20", *setup_argv(args, plant_command.FIELDS)]
        plant = None
        if args.mode == "lockstep":
            plant = Child("plant", plant_args + ["--first-timeout", str(FIRST_COMMAND_WAIT)])
            children.append(plant)
        tcu.wait_for(r"^tcu: ready", FIRST_COMMAND_WAIT)
        if setup.faults is not None and setup.faults.third_sender():
            intruder = Child("intrude", ["intrude", *bus_argv(config), "--faults", args.faults or args.scenario])
            children.append(intruder)
            intruder.wait_for(r"^intrude: ready", FIRST_COMMAND_WAIT)
        deadline = time.monotonic() + FIRST_COMMAND_WAIT
        while secoc is not None and not secoc.heard and time.monotonic() < deadline:
            bus = record(bus, table, logger, port)   # the TCU's SecOC session: the request must carry it
        # the TCU is on the bus now: it hears the request (a hub forwards to connected clients only)
        port.describe("BenchProvenance", setup.provenance())
        scheduler, cycles = Scheduler(schedule(sc, port.contract)), PlantCycles(port.contract)
        for event in scheduler.due(-1):
            send_event(port, event)
        if plant is None:
            plant = Child("plant", plant_args)
            children.append(plant)
        deadline = time.monotonic() + args.timeout
        reported = set()
        while plant.poll() is None:
            bus = record(bus, table, logger, port, cycles)
            for event in scheduler.due(cycles.newest):
                send_event(port, event)
            for child in children:   # a child that ends on its own is said at once, with its last line
                if child.poll() is not None and child not in reported and child is not plant:
                    reported.add(child)
                    print(f"bench: {child.name} {child.fate()} while the plant runs ({child.lines[-1] if child.lines else 'no output'})",
                          flush=True)
            if time.monotonic() > deadline:
                raise UsageError(f"the plant did not finish within {args.timeout:g} s (raise --timeout?)")
        # the last frames still on their way (a loaded machine: a backlog behind the recorder): until
        # DRAIN_QUIET s pass without one, within DRAIN_MAX s
        quiet_from, give_up = time.monotonic(), time.monotonic() + DRAIN_MAX
        while bus is not None and time.monotonic() - quiet_from < DRAIN_QUIET and time.monotonic() < give_up:
            seen = table.count + table.skipped
            bus = record(bus, table, logger, port)
            if table.count + table.skipped != seen:
                quiet_from = time.monotonic()
    finally:
        if logger is not None:
            logger.stop()
        if bus is not None:
            close_bus(bus)
        for child in reversed(children):
            child.stop()
        if hub is not None:
            stop_hub(hub)
    return table, children


def record(bus, table, logger, port, cycles=None):
    """Record what arrives within 50 ms (not the bench's own frames looped back: ``port`` logged them).

    ``cycles``: a :class:`~..series.PlantCycles` that follows the plant's cycle.  Returns the bus, or None
    once its transport failed (said in one line).
    """
    if bus is None:
        time.sleep(0.05)
        return None
    try:
        msg = bus.recv(0.05)
    except Exception as exc:  # the transport went away (a hub stopped): the nodes report their own fate
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"bench: the bench bus failed ({type(exc).__name__}: {reason}); recording stopped", flush=True)
        close_bus(bus)
        return None
    if msg is not None and not port.echo(msg):
        table.on_message_received(msg)
        logger.on_message_received(msg)
        if port.secoc is not None and msg.arbitration_id in {port.contract.spec(n).frame_id for n in port.secoc.consumes}:
            frame = port.receiver.receive(msg)   # the TCU's SecOC session value
            if frame is not None:
                port.secoc.hear(frame)
        if cycles is not None:
            cycles.see(msg)
    return bus


def first_code(children):
    """The bench's exit code from its children: the first (in exit order) that ended on its own with an error.

    Its exit code, or 3 (a lost peer) for one killed by a signal; None when every
    child ended cleanly or was stopped by the bench.
    """
    ended = sorted((c for c in children if c.exited_at is not None and not c.stopped and c.proc.returncode),
                   key=lambda c: c.exited_at)
    if not ended:
        return None
    code = ended[0].proc.returncode
    return code if code > 0 else 3


def report_children(children):
    """Print the children's summaries and fates; the exit code they give (see :func:`first_code`)."""
    for child in children:
        for line in child.lines:
            if line.startswith(("plant: ", "tcu: ", "intrude: ", "shiftbench ")) and "ready" not in line:
                print(line)
    for child in children:
        print(f"bench: {child.name} {child.fate()}")
    return first_code(children)


def report(args, table, children):
    """Print the children's summaries and fates, the recorded shift's metrics; the exit code."""
    from ..analysis import fault_summary, shift_rows
    from ..decode import decode_frames
    from ..metrics import METRIC_NAMES
    from ..report import fault_lines
    code = report_children(children)
    decoded = decode_frames(table)
    row = shift_rows(decoded, args.log)[0]
    print(f"bench: {decoded.frames} frames recorded -> {args.log}")
    for line in fault_lines("bench", fault_summary(decoded)):
        print(line)
    if not row["complete"]:
        print(f"bench: no complete shift ({row['reason']})")
        return code or 1
    for name in METRIC_NAMES:
        value = row[name]
        print(f"  {name:24s} {value:10.4f}" if value is not None else f"  {name:24s} {'n/a':>10s}")
    return code or 0
