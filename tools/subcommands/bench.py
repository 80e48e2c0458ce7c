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

import dataclasses
import time

from ...errors import TransportLost, UsageError
from ..running.canbus import Tee, add_bus_arguments, bus_argv, bus_config, close_bus, open_bus, open_log
from ..running.noderun import add_priority_argument, add_reconnect_argument
from ..running.runargs import (NODE_OPTIONS, ONE_SHIFT_OPTIONS, add_setup_arguments, node_layers, prepare_run,
                               setup_argv, setup_from_args)

FIRST_COMMAND_WAIT = 60.0   # s: a TCU start-up on a loaded machine, its first answer included
DRAIN_QUIET, DRAIN_MAX = 0.3, 10.0   # s: the recording ends this long after the last frame, at the latest


def add_arguments(p):
    add_bus_arguments(p)
    add_setup_arguments(p, ONE_SHIFT_OPTIONS)
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    add_priority_argument(p, "bench")
    p.add_argument("--log", default="bench.blf", help="log file, any python-can format (default: %(default)s)")
    p.add_argument("--timeout", type=float, default=120.0, help="wall seconds before the run is abandoned")
    add_reconnect_argument(p)


def run(args):
    setup = setup_from_args(args)   # refuse bad parameters before anything starts
    table, children = run_bench(args, setup)
    return report(args, table, children)


@dataclasses.dataclass
class BenchPlan:
    """What a run puts on a bench of processes beyond its setup; the defaults are a shift's or a series'.

    ``options``: the nodes' setup options (default: those of ``args``, ``runargs.NODE_OPTIONS``); ``plant``,
    ``tcu``: options for the one node only; ``events``: the bench's requests and resets (default: the setup's
    shift or series, :func:`~..running.series.schedule`); ``driver(port, cycles)``: the ``BenchDriver`` sender,
    whose ``send(k)`` the bench calls with the newest plant cycle (default: ``ConstantDriver`` at the setup's
    pedal); ``watch``: what else sees each frame the bench records (``see(msg)``); ``provenance``: the
    ``BenchProvenance`` document (default: the setup's)."""

    options: list | None = None
    plant: tuple = ()
    tcu: tuple = ()
    events: list | None = None
    driver: object = None
    watch: tuple = ()
    provenance: dict | None = None


def run_bench(args, setup, plan: BenchPlan | None = None):
    """Run ``setup`` (and ``plan``) on a bench of processes; (the recorded :class:`FrameTable`, the children)."""
    from ..running.children import Child
    from ..running.driver import ConstantDriver
    from ..logs.decode import FrameTable
    from ..running.hub import start_hub, stop_hub
    from ..running.noderun import go_realtime, settle
    from ..running.series import PlantCycles, Scheduler, schedule, send_event
    from ...port import Port
    config = bus_config(args)
    if config.get("interface") == "virtual":
        raise UsageError("a python-can virtual bus lives inside one process and cannot carry a bench of processes: "
                         "use the hub (no --interface), --interface socketcan --channel vcan0, or "
                         "shiftbench simulate for one process")
    key, _ = prepare_run(args, setup, args.log)   # what the children will read, too: checked before the log opens
    sc = setup.scenario
    plan = plan or BenchPlan()
    children = []
    table = FrameTable()
    logger = port = hub = None
    # this process serves the hub: a full garbage collection over the libraries it imported (numba, scipy,
    # pyarrow, cantools) paused it for 24-92 ms, every node missing its cycles meanwhile
    settle()
    try:
        logger = open_log(args.log)
        recording = Tee(logger, table)   # what the log gets, the report decodes: the bench's own frames too
        own = config
        if "interface" not in config:
            hub = start_hub()
            # the nodes connect to the hub; the bench attaches to the hub's virtual channel in its own process (a
            # client of its own hub cost a websocket session: a third of this process's CPU in real time)
            config, own = {"interface": "remote", "channel": hub.url}, {"interface": "virtual", "channel": hub.channel}
        wrap, secoc = node_layers(setup, "BENCH", key, recording)
        realtime = args.mode == "realtime"
        port = Port(wrap(open_bus(own, "bench bus")), (), tap=recording, secoc=secoc, reconnect_s=args.reconnect,
                    reopen=(lambda which: wrap(open_bus(own, "bench bus"))) if realtime and hub is None else None)
        cycles = PlantCycles(port.contract)
        recorder = Recorder(port, recording, cycles, plan.watch)
        # real time: each node takes its own default priority (noderun.RT_PRIORITY: the plant, the clock, above
        # the TCU, so a burst of frames being forwarded never delays the cycle itself), or none with the bench's
        # 0; and reopens its bus for as long as the bench does
        node_args = bus_argv(config) + ["--mode", args.mode] + (
            ["--reconnect", str(args.reconnect)] + (["--rt-priority", "0"] if not args.rt_priority else [])
            if realtime else [])
        # the plant starts last, in both modes: once the TCU and an intruder are on the bus and the request is
        # scheduled, its cycle 0 is everyone's (a lockstep plant started beside the TCU ran ahead of a late
        # intruder and of the request: faults and the shift then came cycles later than in simulate)
        memory = ["--adaptation", args.adaptation] if getattr(args, "adaptation", None) else []
        # every option to both: each child loads the whole setup
        options = setup_argv(args, NODE_OPTIONS) if plan.options is None else plan.options
        tcu = Child("tcu", ["tcu", *node_args, *options, *memory, *plan.tcu])
        children.append(tcu)
        intruder = None
        if setup.faults is not None and setup.faults.third_sender():
            intruder = Child("intrude", ["intrude", *bus_argv(config), "--faults", args.faults or args.scenario,
                                         "--secoc", "on" if setup.secoc.enabled else "off"])
            children.append(intruder)
        tcu.wait_for(r"^tcu: ready", FIRST_COMMAND_WAIT)
        if intruder is not None:
            intruder.wait_for(r"^intrude: ready", FIRST_COMMAND_WAIT)
        port.announce()   # SecOC: the bench's session value, which the TCU's and the plant's answer
        deadline = time.monotonic() + FIRST_COMMAND_WAIT
        while secoc is not None and not secoc.knows("BenchShiftRequest") and time.monotonic() < deadline:
            recorder()   # the TCU's SecOC session: the request must carry it
        # the TCU is on the bus now: it hears the request (a hub forwards to connected clients only)
        port.describe("BenchProvenance", setup.provenance() if plan.provenance is None else plan.provenance)
        scheduler = Scheduler(schedule(sc, port.contract) if plan.events is None else plan.events)
        driver = ConstantDriver(port, lambda: cycles.newest, pedal=sc.pedal) if plan.driver is None else \
            plan.driver(port, cycles)
        for event in scheduler.due(-1):
            send_event(port, event)
        # the lockstep plant waits up to FIRST_COMMAND_WAIT s for its first answer; the real-time one starts its clock
        lockstep = ["--first-timeout", str(FIRST_COMMAND_WAIT)] if args.mode == "lockstep" else []
        plant = Child("plant", ["plant", *node_args, *options, *lockstep, *plan.plant])
        children.append(plant)
        if realtime:   # the hub's threads and the recorder: after the last child started, which must not inherit it
            go_realtime(args.rt_priority, "bench")
        deadline = time.monotonic() + args.timeout
        reported = set()
        while plant.poll() is None:
            recorder()
            driver.send(cycles.newest)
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
        while recorder.recording and time.monotonic() - quiet_from < DRAIN_QUIET and time.monotonic() < give_up:
            seen = table.count + table.skipped
            recorder()
            if table.count + table.skipped != seen:
                quiet_from = time.monotonic()
    finally:
        if logger is not None:
            logger.stop()
        if port is not None:
            close_bus(port.bus)   # the one it reopened last
        for child in reversed(children):
            child.stop()
        if hub is not None:
            stop_hub(hub)
    return table, children


class Recorder:
    """The bench's recording: each frame that arrives on the bench's port (not its own, looped back: the port
    recorded those) into ``recording`` (the log and the frame table), following the plant's cycle (``cycles``);
    the port's SecOC layer hears them too (the nodes' sessions, which the requests and resets must carry), and
    each of ``watch`` (``see(msg)``: a drive's driver its car's speed).

    A transport that fails (a hub stopped) is reopened as the port does it (real time: every 0.2 s for up to its
    ``reconnect_s``); the gap goes into the log as a ``BenchRecordingGap`` frame just before the first plant
    frame after it, so the log's health counts it.  Without a reopen, or when it does not come back, recording
    stops with one line (the nodes report their own fate).
    """

    def __init__(self, port, recording, cycles, watch=()):
        self.port, self.listener, self.cycles, self.watch = port, recording, cycles, tuple(watch)
        self.recording = True
        self._gaps = 0     # outages of the port noted so far
        self._gap = None   # (newest plant cycle before the gap, its length in s) until a plant frame after it

    def __call__(self):
        """Record what arrives within 50 ms."""
        port = self.port
        try:
            if not self.recording or not port.maintain():
                time.sleep(0.05)
                return
            if len(port.gaps) > self._gaps:
                self._gaps = len(port.gaps)
                self._gap = (self.cycles.newest, port.gaps[-1])
                print(f"bench: the bench bus is back after {1e3 * port.gaps[-1]:.0f} ms; recording again", flush=True)
            try:
                msg = port.bus.recv(0.05)
            except Exception as exc:  # the transport went away (a hub stopped); TransportLost without a reopen
                port.fail(exc)
                print(f"bench: the bench bus failed ({port.lost}); reopening it for up to {port.reconnect_s:g} s",
                      flush=True)
                return
        except TransportLost as exc:
            print(f"bench: {exc}; recording stopped", flush=True)
            self.recording = False
            return
        if msg is not None and port.echo(msg):
            return
        port.hear(msg)   # the nodes' SecOC sessions; None: the bench idle (it re-announces)
        if msg is None:
            return
        cycle = self.cycles.see(msg)
        for watcher in self.watch:
            watcher.see(msg)
        if cycle is not None and self._gap is not None:
            (last, seconds), self._gap = self._gap, None
            self._write(port.sender.encode("BenchRecordingGap", {
                "LastCycle": last % 65536, "FirstCycle": cycle % 65536, "GapMs": min(round(1e3 * seconds), 65535)}),
                msg.timestamp)
        self._write(msg)

    def _write(self, msg, timestamp=None):
        if timestamp is not None:
            msg.timestamp = timestamp
        self.listener.on_message_received(msg)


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
    from ..logs.analysis import fault_summary, shift_rows
    from ..logs.decode import decode_frames
    from ..logs.metrics import METRIC_NAMES
    from ..logs.report import fault_lines, recording_gaps
    code = report_children(children)
    decoded = decode_frames(table)
    row = shift_rows(decoded, args.log)[0]
    print(f"bench: {decoded.frames} frames recorded -> {args.log}")   # the log's frames, the bench's own too
    if decoded.recording_gaps:
        print(f"bench: {recording_gaps(decoded.recording_gaps)}")
    for line in fault_lines("bench", fault_summary(decoded)):
        print(line)
    if not row["complete"]:
        print(f"bench: no complete shift ({row['reason']})")
        return code or 1
    for name in METRIC_NAMES:
        value = row[name]
        print(f"  {name:24s} {value:10.4f}" if value is not None else f"  {name:24s} {'n/a':>10s}")
    return code or 0
