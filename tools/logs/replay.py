"""Replaying a CAN log onto a bus at its recorded timing, and the open-loop regression test of a TCU.

:func:`replay` reads a log with python-can's :class:`can.LogReader` and sends
its frames with :class:`can.MessageSync` at the log's timestamps (divided by
``speed``; python-can skips pauses longer than 60 s), optionally only some IDs
(:func:`frame_ids`: IDs or message names) or some senders' frames
(:func:`sender_ids`: the DBC's senders, a node's frames including those it
simulates, e.g. the plant's ``EcmEngineStatus``).  Each frame's send time is
measured against the recorded schedule: the :class:`Jitter` report (how late,
p50/p99/max in ms; early frames count as 0).

Open-loop regression (:class:`CommandRecord`, :func:`first_divergence`): the
recorded ``TcuPressureCmd`` frames are collected while the replay runs, the
commands a TCU under test answers on the bus too, each per cycle (the unwrapped
``CycleEcho``, its first frame), both decoded by the contract's compiled
decoder; the first cycle where they differ is a :class:`Divergence`.  The TCU
under test is another one on the bus, or (:class:`TcuUnderTest`) a TCU node run
in this process from the log's own provenance (:func:`tcu_setup`), optionally
with another strategy or calibration.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time

import can

from ...errors import BusError, LogError, UsageError
from ...port import percentiles_ms

__all__ = ["frame_ids", "sender_ids", "Jitter", "CommandRecord", "Divergence", "first_divergence", "replay", "ReplayResult",
           "tcu_setup", "TcuUnderTest", "COMMAND"]

#: the message the regression test compares
COMMAND = "TcuPressureCmd"


def frame_ids(text: str, contract) -> frozenset:
    """The 11-bit IDs of a comma-separated list of IDs (``0x100``, ``256``) or message names of ``contract``."""
    ids = set()
    for item in filter(None, (part.strip() for part in text.split(","))):
        if item in contract.by_name:
            ids.add(contract.spec(item).frame_id)
            continue
        try:
            value = int(item, 0)
        except ValueError:
            raise UsageError(f"--ids {item}: neither a frame ID (0x100, 256) nor a message of the DBC") from None
        if not 0 <= value <= 0x7FF:
            raise UsageError(f"--ids {item}: a standard CAN ID is 0..0x7FF")
        ids.add(value)
    if not ids:
        raise UsageError("--ids: no ID given")
    return frozenset(ids)


def sender_ids(nodes, contract) -> frozenset:
    """The IDs of the messages the DBC nodes ``nodes`` send, or simulate (a message's ``host``)."""
    known = sorted({spec.sender for spec in contract.messages} | {spec.host for spec in contract.messages})
    for node in nodes:
        if node not in known:
            raise UsageError(f"--sender {node}: not a sender of the DBC ({', '.join(known)})")
    return frozenset(spec.frame_id for spec in contract.messages if spec.sender in nodes or spec.host in nodes)


class Jitter:
    """How late each frame went out against the recorded schedule (s; a frame sent early counts as 0)."""

    def __init__(self):
        self.late = []

    def add(self, seconds: float):
        self.late.append(max(0.0, seconds))

    def report(self) -> dict:
        """p50 / p99 / max in ms (empty before the first frame)."""
        return percentiles_ms(self.late)


class CommandRecord(can.Listener):
    """The TCU's pressure commands per cycle: unwrapped ``CycleEcho`` -> decoded payload (its first frame only).

    A python-can listener (a :class:`can.Notifier` feeds it the bus) or fed with :meth:`add`; frames of other IDs
    and commands of a wrong length are ignored.  :meth:`wait` blocks until a cycle's command is in.
    """

    def __init__(self, contract):
        from ...dbc.codec import compile_decoder
        from ...dbc.counters import Unwrapper
        self.spec = contract.spec(COMMAND)
        self.decode = compile_decoder(self.spec)
        self.cycles = {}
        self._unwrap = Unwrapper(16)
        self._changed = threading.Condition()

    def add(self, msg) -> bool:
        """Take one frame; True when it was a command of a new cycle."""
        if msg.arbitration_id != self.spec.frame_id or msg.is_extended_id or len(msg.data) != self.spec.length:
            return False
        values = self.decode(bytes(msg.data))
        if values is None:
            return False
        cycle = self._unwrap.update(int(values["CycleEcho"]))
        with self._changed:
            if cycle in self.cycles:
                return False   # a repeated answer (a plant re-publishing its first cycle)
            self.cycles[cycle] = {name: values[name] for name in self.spec.payload if name != "CycleEcho"}
            self._changed.notify_all()
        return True

    def on_message_received(self, msg):
        self.add(msg)

    def wait(self, cycle: int, idle: float) -> bool:
        """Wait until ``cycle`` is in, giving up once no new command came for ``idle`` s; True if it came."""
        with self._changed:
            while cycle not in self.cycles:
                count = len(self.cycles)
                self._changed.wait(idle)
                if len(self.cycles) == count:
                    return cycle in self.cycles
        return True


@dataclasses.dataclass(frozen=True)
class Divergence:
    """The first cycle whose command differs: the signal, the recorded value, the value now (None: no command)."""

    cycle: int
    signal: str
    recorded: float
    now: float | None

    def line(self, loop_time: float) -> str:
        now = "no command" if self.now is None else f"{self.now:g}"
        return (f"first divergence at cycle {self.cycle} (t = {self.cycle * loop_time:.3f} s): {self.signal} "
                f"recorded {self.recorded:g}, now {now}")


def first_divergence(recorded: CommandRecord, now: CommandRecord) -> Divergence | None:
    """The first recorded cycle whose command the TCU under test answered differently, or not at all."""
    for cycle in sorted(recorded.cycles):
        answer = now.cycles.get(cycle)
        for signal, value in recorded.cycles[cycle].items():
            if answer is None or answer[signal] != value:
                return Divergence(cycle, signal, value, None if answer is None else answer[signal])
    return None


def _scaled(messages, speed, ids, recorded):
    """The frames of a log with the IDs ``ids`` (None: all), their timestamps divided by ``speed``; every
    recorded command goes to ``recorded`` on the way (a TcuPressureCmd not replayed is what the TCU sent then)."""
    for msg in messages:
        if recorded is not None:
            recorded.add(msg)
        if msg.is_error_frame or msg.is_remote_frame or (ids is not None and msg.arbitration_id not in ids):
            continue
        msg.timestamp /= speed
        yield msg


@dataclasses.dataclass
class ReplayResult:
    sent: int = 0            # frames sent
    passes: int = 0          # passes through the log completed
    jitter: Jitter = dataclasses.field(default_factory=Jitter)


def replay(bus, path, ids=None, speed: float = 1.0, passes: int | None = 1, recorded: CommandRecord | None = None,
           stop=lambda: False, skip: float = 60.0) -> ReplayResult:
    """Send the log at ``path`` onto ``bus`` at its recorded timing (:class:`can.MessageSync`), ``passes`` times
    (None: until ``stop()``); ``ids``: only these frame IDs; ``speed``: the timing's factor (2: twice as fast).

    ``recorded``: collects the log's ``TcuPressureCmd`` frames (first pass only).  Each pass starts its
    schedule anew; a frame's lateness is its send time against the schedule (:class:`Jitter`).
    """
    if not speed > 0 or math.isinf(speed):
        raise UsageError(f"--speed {speed:g}: must be a positive factor")
    result = ReplayResult()
    while passes is None or result.passes < passes:
        try:
            reader = can.LogReader(path)
        except Exception as exc:  # python-can raises the reader's own types on a file not of its format
            raise LogError(f"{path}: not a readable log ({type(exc).__name__}: {exc})") from None
        with reader:
            start = origin = None
            skipped = previous = 0.0
            for msg in can.MessageSync(_scaled(reader, speed, ids, recorded if result.passes == 0 else None),
                                       timestamps=True, skip=skip):
                if start is None:
                    start, origin, previous = time.perf_counter(), msg.timestamp, msg.timestamp
                # MessageSync leaves out pauses longer than ``skip``: so does the schedule
                skipped += max(0.0, msg.timestamp - previous - skip)
                previous = msg.timestamp
                try:
                    bus.send(msg)
                except can.CanError as exc:   # a transport gone (a hub stopped) or a full send queue
                    raise BusError(f"the bus failed after {result.sent} frames of {path} "
                                   f"({type(exc).__name__}: {exc})") from None
                result.jitter.add(time.perf_counter() - start - (msg.timestamp - origin - skipped))
                result.sent += 1
                if stop():
                    return result
        result.passes += 1
        if stop():
            break
    return result


def tcu_setup(decoded, path, strategy=None, calibration_file=None, nn_weights=None):
    """The :class:`~..running.scenario.Setup` of the TCU that produced a decoded log (its ``TcuProvenance``),
    with ``strategy`` and the ``[tcu]`` keys of ``calibration_file`` over it when given."""
    from ...params import read_toml
    from ...plant.sensors import SensorParams
    from ...tcu.calibration import Calibration
    from ..running.scenario import Scenario, make_setup
    docs = decoded.provenance.get("tcu")
    if not docs:
        raise UsageError(f"{path}: no TcuProvenance in the log: it does not say which TCU to start")
    doc = docs[-1]
    missing = [key for key in ("Calibration", "strategy", "quality", "source") if key not in doc]
    if missing:
        raise UsageError(f"{path}: its TcuProvenance has no {', '.join(missing)} (another version's): "
                         f"no TCU to start from it")
    if doc.get("secoc"):
        raise UsageError(f"{path}: the log's TCU ran with SecOC: its replayed commands cannot be verified here")
    table = dict(doc["Calibration"].get("set", {}))
    if calibration_file is not None:
        table.update(read_toml(calibration_file).get("tcu", {}))
    calibration = Calibration.from_mapping(table, where=calibration_file or f"{path}: Calibration in the provenance")
    run = doc.get("run", {})
    scenario = Scenario.from_mapping({"strategy": strategy or doc["strategy"], "quality": doc["quality"],
                                      "estimator": doc["source"], "loop_time": run.get("loop_time"),
                                      "truth_per_cycle": run.get("truth_per_cycle"), "nn_weights": nn_weights or ""},
                                     where=f"{path}: TcuProvenance")
    return make_setup(scenario, sensors=SensorParams(kind=calibration.sensor_kind), calibration=calibration)


class TcuUnderTest:
    """A TCU node of ``setup`` serving ``bus`` in a thread of this process, until :meth:`stop`; ``files``: what
    ``setup.read_files()`` read (its NN weights; default: the TCU reads them itself).

    A cycle is answered once all its frames are in, or when the next cycle begins (a frame the log lacks):
    never on a timer, so how fast the replay runs does not change what it answers.
    """

    def __init__(self, setup, bus, files=None):
        from ...port import Port
        from ...tcu.node import consumed_frames
        self.node = setup.tcu_node(Port(bus, consumed_frames(setup.scenario.estimator)), files=files,
                                   partial_wait=math.inf)
        self.error = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="tcu-under-test", daemon=True)

    def _serve(self):
        try:
            while not self._stop.is_set():
                self.node.service(0.05)
        except Exception as exc:  # handed to the caller's thread (stop)
            self.error = exc

    def start(self):
        self._thread.start()
        return self

    def stop(self):
        """Stop serving; the TCU's own error (a ShiftbenchError such as a sensor kind it refuses) is raised here."""
        self._stop.set()
        self._thread.join()
        if self.error is not None:
            raise self.error
        return self.node.finish()
