"""Fault injection between a node and its bus: seeded, deterministic in lockstep, recorded in the log.

A ``[faults]`` table (in a scenario file, or the file of ``--faults FILE``) has
a ``seed`` and one sub-table per fault::

    [faults]
    seed = 1

    [faults.sensor_loss]
    kind = "drop"                       # drop delay duplicate flip freeze replay forge babble
    message = "PlantEdgesOutputShaft PlantPressures"   # names (or id = 0x115)
    p = 0.05                            # per frame
    start = 0.0                         # s, window of simulated time [start, stop)
    stop = 3600.0

Who injects what (the *host*):

* ``drop``, ``delay`` (``cycles``), ``duplicate``, ``flip`` (``bits`` per frame),
  ``freeze`` (the E2E alive counter stuck, CRC recomputed) act on a message's own
  frames and are applied by the :class:`FaultLayer` of the node that sends it
  (the contract's sender: plant, TCU or bench), on the wire: below SecOC, so a
  secured frame that was changed fails its MAC;
* ``forge`` (``values``: the signals set, the rest copied from the last genuine
  frame, the cycle counter set to the current cycle and the alive counter to the
  last one seen + 1, CRC right; a secured frame keeps its stale MAC: the intruder
  has no key) and ``replay`` (the frame of ``cycles`` cycles ago, or with
  ``source`` the frame of the same cycle from another run's log) come from a
  third sender, the :class:`Intruder`: a node of its own on the bus (in
  ``simulate`` the first to answer each cycle, ``shiftbench intrude`` as a process);
* ``babble``: a babbling node floods ``id`` (default 0x000, the highest priority)
  with ``per_cycle`` frames per cycle (0: as many as fill the bus).  A flood that
  fills the bus wins every arbitration: every node's layer then holds its lower-
  priority frames in their transmit mailbox (the newest per ID, sent when the flood
  ends; truth frames, the test cell's own channel, are not held).  The plant's
  layer sends the flood: it keeps the simulated time while the bus is blocked.

Cycles are counted from the frames a layer passes (their ``PlantCycle`` or
``CycleEcho``), never from a clock, and every random choice comes from a
generator seeded with the plan's seed and the fault's name, so a lockstep run
with the same seed gives the same frames.  Every injection is recorded in the
log as a ``FaultInjection`` frame (kind, host, frame ID, cycle, count, detail).
"""
from __future__ import annotations

import collections
import dataclasses
import math
import random
import time

import can

from ...dbc.busload import spec_bits
from ...dbc.codec import Sender
from ...dbc.counters import Unwrapper
from ...dbc.e2e import COUNTER_MODULO, protect
from ...dbc.enums import FaultHost, FaultKind
from ...errors import ParameterError
from ...params import ParameterSet, param, read_toml

__all__ = ["Fault", "FaultSettings", "FaultPlan", "FaultLayer", "FaultBus", "Intruder", "InProcessFaults", "load_faults",
           "replay_sources", "replay_frames", "KINDS", "THIRD_SENDER", "annotations"]

KINDS = ("drop", "delay", "duplicate", "flip", "freeze", "replay", "forge", "babble")
THIRD_SENDER = ("replay", "forge")
_KIND = {name: FaultKind[name.capitalize()] for name in KINDS}
_HOST = {"BENCH": FaultHost.Bench, "PLANT": FaultHost.Plant, "TCU": FaultHost.Tcu}


@dataclasses.dataclass(frozen=True)
class Fault(ParameterSet):
    """One fault of a ``[faults]`` table (its sub-table ``[faults.NAME]``)."""

    kind: str = param("drop", check=None, doc="drop, delay, duplicate, flip, freeze, replay, forge or babble")
    message: str = param("", check=None, doc="the message(s) affected, names separated by spaces (or give id)")
    id: int = param(None, "", "index", "frame ID instead of message (babble: the flooded ID, default 0)",
                    kind=int, lo=0, hi=0x7FF)
    p: float = param(1.0, "", "fraction", "probability per frame (forge, replay: per cycle)")
    start: float = param(0.0, "s", "nonnegative", "window start, simulated time of the frame's cycle", lo=0, hi=3600)
    stop: float = param(3600.0, "s", "positive", "window end (exclusive)", lo=0, hi=3600)
    cycles: int = param(1, "cycles", "count", "delay: cycles a frame is held back; replay: age of the frame replayed",
                        lo=1, hi=1000)
    bits: int = param(1, "bits", "count", "flip: bits flipped in an affected frame", lo=1, hi=64)
    per_cycle: int = param(0, "frames", "index", "babble: frames per cycle (0: as many as fill the bus)",
                           lo=0, hi=10000)
    values: dict = param(None, "", None, "forge: signal = value of the forged frames (others as the last genuine one)",
                         kind=dict)
    source: str = param("", check=None, doc="replay: a CAN log of another run to take the frames from (same cycle)")

    def check(self):
        if self.kind not in KINDS:
            raise ParameterError(f"Fault.kind = {self.kind!r}: choose from {', '.join(KINDS)}")
        if self.stop <= self.start:
            raise ParameterError(f"Fault.stop = {self.stop:g} s must exceed start = {self.start:g} s")
        if self.kind != "babble" and not self.message.split() and self.id is None:
            raise ParameterError(f"Fault: a {self.kind} fault needs message = NAME(S) or id = FRAME_ID")
        if self.kind == "forge" and not self.values:
            raise ParameterError("Fault: a forge fault needs values = {SIGNAL = number, ...}")

    TOML_SUBTABLE = "faults.NAME"   # one sub-table per fault (docs/parameters.md)


@dataclasses.dataclass(frozen=True)
class FaultSettings(ParameterSet):
    """The keys of the ``[faults]`` table itself (each sub-table is a :class:`Fault`)."""

    seed: int = param(1, "", "index", "seed of every random choice of the fault layers", lo=0, hi=2 ** 32 - 1)

    TOML_TABLE = "faults"


@dataclasses.dataclass(frozen=True)
class FaultPlan:
    """A ``[faults]`` table: the settings and the faults by name (in the table's order)."""

    settings: FaultSettings = FaultSettings()
    faults: tuple = ()          # (name, Fault)

    @classmethod
    def from_mapping(cls, table, where="[faults]"):
        """The plan of a ``[faults]`` table; every message it names is checked against the contract here,
        so a misspelt one is refused with the table, before anything runs."""
        from ...dbc.spec import contract
        if not isinstance(table, dict):
            raise ParameterError(f"{where} must be a table")
        own = {k: v for k, v in table.items() if not isinstance(v, dict)}
        faults = []
        for name, sub in table.items():
            if isinstance(sub, dict):
                fault = Fault.from_mapping(sub, where=f"{where} [faults.{name}]")
                _check_frames(fault, f"{where} [faults.{name}]", contract())
                faults.append((name, fault))
        return cls(FaultSettings.from_mapping(own, where=where), tuple(faults))

    def describe(self) -> dict:
        """For the provenance: the seed and every fault's non-default values."""
        return {"seed": self.settings.seed, "faults": {name: f.non_default() for name, f in self.faults}}

    def third_sender(self):
        return [(n, f) for n, f in self.faults if f.kind in THIRD_SENDER]


def _check_frames(fault, where, c):
    """A fault's messages, its frame ID and its forged values as the contract has them (ParameterError naming them)."""
    names = fault.message.split()
    unknown = [n for n in names if n not in c.by_name]
    if unknown:
        raise ParameterError(f"{where}: message = {' '.join(unknown)}: no such message in the contract")
    if fault.kind in THIRD_SENDER and fault.id is not None and fault.id not in c.by_id:
        raise ParameterError(f"{where}: id = 0x{fault.id:03X}: no message of the contract has it (an intruder "
                             f"builds its frames from the DBC)")
    if fault.kind != "forge":
        return
    for spec in [c.spec(n) for n in names] or [c.by_id[fault.id]]:
        inner = c.spec(spec.secoc.authentic) if spec.secoc is not None else spec
        for signal, value in fault.values.items():
            if signal not in inner.payload:
                raise ParameterError(f"{where}: values.{signal}: {inner.name} has no such signal to forge "
                                     f"(its signals: {', '.join(inner.payload)})")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f"{where}: values.{signal} = {value!r} is not a finite number")


def load_faults(path) -> FaultPlan:
    """The plan of a ``--faults FILE`` (its ``[faults]`` table)."""
    data = read_toml(path)
    if "faults" not in data:
        raise ParameterError(f"{path}: no [faults] table")
    return FaultPlan.from_mapping(data["faults"], where=f"{path} [faults]")


# --- what a layer needs to know about the frames it passes ----------------------------------------
class _Frames:
    """Per frame ID: the spec, where its cycle counter is, the authentic data ID (E2E) of its first bytes."""

    def __init__(self, contract):
        self.contract = contract
        self.cycle_field = {}
        self.e2e = {}
        for spec in contract.messages:
            for sig in spec.message.signals:
                if sig.name in ("PlantCycle", "CycleEcho"):
                    self.cycle_field[spec.frame_id] = (sig.start, (1 << sig.length) - 1)
            inner = contract.spec(spec.secoc.authentic) if spec.secoc is not None else spec
            if inner.protected:
                self.e2e[spec.frame_id] = inner.data_id

    def ids(self, fault, secoc=None):
        """The frame IDs a fault acts on: its ``id``, or its messages as they travel with SecOC on and off
        (``secoc`` True/False: only as they travel in such a run)."""
        if fault.id is not None:
            return {fault.id}
        out = set()
        for name in fault.message.split():
            for spec in (self.contract.spec(name),) + self.contract.secured.get(name, ()):
                if secoc is None or spec.on_bus_with(secoc):
                    out.add(spec.frame_id)
        return out

    def cycle_of(self, msg):
        where = self.cycle_field.get(msg.arbitration_id)
        if where is None or len(msg.data) < 8:
            return None
        start, mask = where
        return (int.from_bytes(bytes(msg.data[:8]), "little") >> start) & mask


class _Active:
    """One fault as a layer applies it: its frame IDs, window in cycles and random generator."""

    def __init__(self, name, fault, frames, seed, host, loop_time, secoc=None):
        self.name, self.fault, self.kind = name, fault, fault.kind
        self.ids = frames.ids(fault, secoc) if fault.kind != "babble" else {fault.id or 0}
        self.first = math.ceil(fault.start / loop_time - 1e-9)
        self.last = math.ceil(fault.stop / loop_time - 1e-9)   # exclusive
        self.rng = random.Random(f"shiftbench faults/{seed}/{name}/{host.name}")
        self.frozen = None      # freeze: the counter value the frames keep

    def active(self, cycle):
        return cycle is not None and self.first <= cycle < self.last


def _copy(msg, data=None):
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data if data is None else data),
                       is_extended_id=msg.is_extended_id, dlc=len(msg.data if data is None else data),
                       is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, timestamp=msg.timestamp)


def saturating_per_cycle(contract, loop_time):
    """Frames of a classic 8-byte flood that fill the bus for one cycle (worst-case stuffing, 500 kbit/s)."""
    bits = spec_bits(contract.spec("TcuStatus"))   # any 8-byte classic frame
    return math.ceil(loop_time * 500_000 / bits)


class FaultLayer:
    """The faults one host applies to the frames it sends; survives reconnects (:class:`FaultBus` is its adapter).

    ``host``: ``PLANT``, ``TCU`` or ``BENCH``: the faults on the messages that node
    sends; the plant's layer also sends a babbling node's flood.  ``tap``: where the
    frames really sent and the annotations are recorded (a node's log).
    """

    def __init__(self, plan: FaultPlan, host: str, contract, loop_time: float | None = None, tap=None):
        self.contract, self.host, self.tap = contract, _HOST[host], tap
        self.loop_time = loop_time or contract.loop_time
        self.frames = _Frames(contract)
        seed = plan.settings.seed
        sent_by = {s.frame_id for s in contract.messages if s.host == host}
        self.faults = []
        for name, fault in plan.faults:
            if fault.kind in THIRD_SENDER or fault.kind == "babble":
                continue
            active = _Active(name, fault, self.frames, seed, self.host, self.loop_time)
            if active.ids & sent_by:
                active.ids &= sent_by
                self.faults.append(active)
        self.babble = [_Active(n, f, self.frames, seed, self.host, self.loop_time) for n, f in plan.faults
                       if f.kind == "babble"]
        self.floods = host == "PLANT"
        self._saturating = saturating_per_cycle(contract, self.loop_time)
        self.cycle = None                   # unwrapped cycle of the newest frame passed
        self._unwrap = Unwrapper(16)
        self._held = []                     # delay: (due cycle, frame)
        self._mailbox = {}                  # babble: frame ID -> newest blocked frame
        self._flooded = None                # the last cycle flooded
        self._sender = Sender(contract)
        self.injected = collections.Counter()   # (kind, frame ID) -> frames
        self.records = []                       # (kind, frame ID, cycle, count, detail) of every injection
        self.pending = []                       # annotations not yet sent

    # --- the frames of one send --------------------------------------------------------------------
    def outgoing(self, msg):
        """The frames to put on the bus (in order) for one frame the node sends."""
        raw = self.frames.cycle_of(msg)
        if raw is not None:
            self.cycle = self._unwrap.update(raw)
        cycle = self.cycle
        out = []
        if self.floods:
            out += self._flood(cycle)
        blocking = self._blocking(cycle)
        if blocking is None and self._mailbox:  # the flood is over: the mailboxes go out, in priority order
            out += [self._mailbox.pop(k) for k in sorted(self._mailbox)]
        due = [f for c, f in self._held if c <= (cycle if cycle is not None else -1)]
        if due:
            self._held = [(c, f) for c, f in self._held if c > cycle]
            out += due
        frames = [msg]
        for f in self.faults:
            if msg.arbitration_id in f.ids and f.active(cycle):
                frames = self._apply(f, frames, cycle)
        spec = self.contract.by_id.get(msg.arbitration_id)
        for frame in frames:
            if blocking is not None and frame.arbitration_id > blocking and (spec is None or spec.group != "Truth"):
                if frame.arbitration_id in self._mailbox:
                    self._note(FaultKind.Blocked, frame.arbitration_id, cycle)
                self._mailbox[frame.arbitration_id] = frame   # the newest overwrites the one waiting
            else:
                out.append(frame)
        return out

    def _apply(self, f, frames, cycle):
        kind, rng = f.kind, f.rng
        if kind == "freeze":
            return [self._freeze(f, m, cycle) for m in frames]
        # draw for every frame, even one an earlier fault took away: each fault's choices stay its own
        if not rng.random() < f.fault.p or not frames:
            return frames
        msg = frames[0]
        if kind == "drop":
            self._note(FaultKind.Drop, msg.arbitration_id, cycle)
            return frames[1:]
        if kind == "delay":
            self._held.append((cycle + f.fault.cycles, msg))
            self._note(FaultKind.Delay, msg.arbitration_id, cycle, detail=f.fault.cycles)
            return frames[1:]
        if kind == "duplicate":
            self._note(FaultKind.Duplicate, msg.arbitration_id, cycle)
            return [msg, _copy(msg)] + frames[1:]
        if kind == "flip":
            data = bytearray(msg.data)
            for bit in rng.sample(range(8 * len(data)), min(f.fault.bits, 8 * len(data))):
                data[bit // 8] ^= 1 << (bit % 8)
            self._note(FaultKind.Flip, msg.arbitration_id, cycle, detail=f.fault.bits)
            return [_copy(msg, data)] + frames[1:]
        raise AssertionError(kind)

    def _freeze(self, f, msg, cycle):
        data_id = self.frames.e2e.get(msg.arbitration_id)
        if data_id is None or len(msg.data) < 2:
            return msg
        counter = msg.data[1] & 0x0F
        if f.frozen is None:
            f.frozen = counter
        if counter == f.frozen:
            return msg
        data = bytearray(msg.data)
        length = self.contract.spec(self.contract.by_id[msg.arbitration_id].secoc.authentic).length \
            if self.contract.by_id[msg.arbitration_id].secoc is not None else len(data)
        inner = data[:length]
        protect(inner, data_id, f.frozen)
        data[:length] = inner
        self._note(FaultKind.Freeze, msg.arbitration_id, cycle, detail=f.frozen)
        return _copy(msg, data)

    def _blocking(self, cycle):
        """The flooded ID while a flood fills the bus, else None."""
        for b in self.babble:
            if b.active(cycle) and (b.fault.per_cycle or self._saturating) >= self._saturating:
                return min(b.ids)
        return None

    def _flood(self, cycle):
        if cycle is None or cycle == self._flooded:
            return []
        self._flooded = cycle
        out = []
        for b in self.babble:
            if not b.active(cycle):
                continue
            n = b.fault.per_cycle or self._saturating
            (fid,) = b.ids
            out += [can.Message(arbitration_id=fid, data=bytes(b.rng.getrandbits(8) for _ in range(8)),
                                is_extended_id=False) for _ in range(n)]
            self._note(FaultKind.Babble, fid, cycle, count=n, host=FaultHost.Intruder)
        return out

    # --- annotations -------------------------------------------------------------------------------
    def _note(self, kind, frame_id, cycle, count=1, detail=0, host=None):
        self.injected[(kind, frame_id)] += count
        self.records.append((kind, frame_id, cycle, count, detail))
        self.pending.append({"Kind": int(kind), "Host": int(self.host if host is None else host),
                             "FrameId": frame_id, "Cycle": (cycle or 0) % 65536, "Count": count, "Detail": detail})

    def annotations(self):
        """The FaultInjection frames of the injections since the last call."""
        out = [self._sender.encode("FaultInjection", signals) for signals in self.pending]
        self.pending.clear()
        return out


class FaultBus(can.BusABC):
    """A node's bus with its :class:`FaultLayer`: what the node sends passes the layer; what it receives, as is.

    It records what it really puts on the bus (and the annotations) in the layer's
    tap, so a :class:`~shiftbench.port.Port` on it does not tap sent frames itself.
    """

    records_sent = True

    def __init__(self, bus: can.BusABC, layer: FaultLayer):
        self.inner, self.layer = bus, layer
        self.channel_info = f"{getattr(bus, 'channel_info', 'bus')} (+ faults)"
        super().__init__(channel=None)

    def send(self, msg, timeout=None):
        for frame in self.layer.outgoing(msg) + self.layer.annotations():
            self.inner.send(frame, timeout)
            if self.layer.tap is not None:
                if not frame.timestamp:
                    frame.timestamp = time.time()
                self.layer.tap.on_message_received(frame)

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), False

    def shutdown(self):
        super().shutdown()
        self.inner.shutdown()


def annotations(decoded):
    """The injections recorded in a decoded log: rows (kind, host, frame ID, cycle, count, detail)."""
    cols = decoded.messages.get("FaultInjection")
    if cols is None:
        return []
    keys = ("Kind", "Host", "FrameId", "Cycle", "Count", "Detail")
    return [tuple(int(cols[k][i]) for k in keys) for i in range(len(cols["Kind"]))]


class Intruder:
    """A third sender on the bus: forges and replays frames of the plan's ``forge`` and ``replay`` faults.

    It listens to everything, learns the current plant cycle from the plant's frames
    and each message's last frame, and when a new cycle starts sends its frames for
    that cycle at once (in lockstep, as the first controller: before the TCU answers).
    A message a fault names is forged and replayed as the run carries it (``secoc``:
    the run's SecOC, on or off), a frame ID a fault gives as it is.
    ``source``: frames of another run by path (a replay's ``source``), as (frame ID,
    cycle) -> [data]; read with :func:`replay_frames`.
    """

    def __init__(self, bus: can.BusABC, plan: FaultPlan, contract, loop_time: float | None = None, tap=None,
                 sources=None, secoc: bool = False):
        self.bus, self.contract, self.tap = bus, contract, tap
        self.loop_time = loop_time or contract.loop_time
        self.frames = _Frames(contract)
        self.faults = [_Active(n, f, self.frames, plan.settings.seed, FaultHost.Intruder, self.loop_time, secoc)
                       for n, f in plan.third_sender()]
        self.sources = sources or {}
        self._unwrap = Unwrapper(16)
        self.cycle = None
        self._last = {}                                   # frame ID -> newest frame heard
        self._history = collections.defaultdict(lambda: collections.deque(maxlen=1001))   # ID -> (cycle, frame)
        self._sender = Sender(contract)
        self.injected = collections.Counter()
        self.records = []
        self.heard = 0                                    # frames heard
        plant_cyclic = [s for s in contract.messages if s.host == "PLANT" and s.cycle_time is not None
                        and s.frame_id in self.frames.cycle_field]
        self._clock_ids = {s.frame_id for s in plant_cyclic}

    def service(self, timeout: float = 0.0) -> int:
        """Take what arrived; act on each new plant cycle.  Returns 0 (it answers no cycle)."""
        while True:
            msg = self.bus.recv(timeout)
            if msg is None:
                return 0
            timeout = 0.0
            self.hear(msg)

    def hear(self, msg):
        self.heard += 1
        raw = self.frames.cycle_of(msg)
        cycle = self._unwrap.update(raw) if raw is not None and msg.arbitration_id in self._clock_ids else None
        frame_cycle = raw
        self._last[msg.arbitration_id] = msg
        if frame_cycle is not None:
            self._history[msg.arbitration_id].append((frame_cycle, msg))
        if cycle is not None and (self.cycle is None or cycle > self.cycle):
            self.cycle = cycle
            self.act(cycle)

    def act(self, cycle):
        for f in self.faults:
            if not f.active(cycle) or not f.rng.random() < f.fault.p:
                continue
            for fid in sorted(f.ids):
                frame = self._forge(f, fid, cycle) if f.kind == "forge" else self._replay(f, fid, cycle)
                if frame is None:
                    continue
                self._send(frame)
                if f.kind == "forge":   # the next forgery goes on from it until the sender's next frame
                    self._last[fid] = frame
                kind = FaultKind.Forge if f.kind == "forge" else FaultKind.Replay
                detail = 0 if f.kind == "forge" or f.fault.source else f.fault.cycles
                self.injected[(kind, fid)] += 1
                self.records.append((kind, fid, cycle, 1, detail))
                self._send(self._sender.encode("FaultInjection", {
                    "Kind": int(kind), "Host": int(FaultHost.Intruder), "FrameId": fid, "Cycle": cycle % 65536,
                    "Count": 1, "Detail": detail}))

    def _send(self, frame):
        self.bus.send(frame)
        if self.tap is not None:
            if not frame.timestamp:
                frame.timestamp = time.time()
            self.tap.on_message_received(frame)

    def _forge(self, f, fid, cycle):
        """The last genuine frame of ``fid`` with the forged values, this cycle and the next alive counter.

        A message not seen yet is built from the DBC: the forged values, zeros elsewhere (what anyone who
        knows the DBC can send, e.g. a test-cell reset that was never requested).
        """
        spec = self.contract.by_id[fid]
        inner = self.contract.spec(spec.secoc.authentic) if spec.secoc is not None else spec
        last = self._last.get(fid) or can.Message(arbitration_id=fid, data=bytes(spec.length), is_extended_id=False,
                                                  dlc=spec.length, is_fd=spec.fd, bitrate_switch=spec.brs)
        data = bytearray(last.data)
        values = inner.message.decode(bytes(data[:inner.length]), decode_choices=False)
        values.update(f.fault.values)
        for name in ("PlantCycle", "CycleEcho"):
            if name in values:
                values[name] = cycle % 65536
        payload = {k: v for k, v in values.items() if k in inner.payload}
        if inner.protected:
            self._sender.counters[inner.name] = ((last.data[1] & 0x0F) + 1) % COUNTER_MODULO
        forged = self._sender.encode(inner.name, payload)
        data[:inner.length] = forged.data
        if spec.secoc is not None:   # no key: the freshness value stepped on, the MAC left as it was
            sc = spec.secoc
            data[sc.fv_byte] = (data[sc.fv_byte] + 1) % 256
        return _copy(last, data)

    def _replay(self, f, fid, cycle):
        """The frame of ``fid`` for this cycle from another run, or the one ``cycles`` cycles old of this run."""
        if f.fault.source:
            data = self.sources.get(f.fault.source, {}).get((fid, cycle % 65536))
            if data is None:
                return None
            spec = self.contract.by_id[fid]
            return can.Message(arbitration_id=fid, data=data, is_extended_id=False, dlc=len(data),
                               is_fd=spec.fd, bitrate_switch=spec.brs)
        want = (cycle - f.fault.cycles) % 65536
        for c, msg in reversed(self._history.get(fid, ())):
            if c == want:
                return _copy(msg)
        return None


def replay_sources(plan: FaultPlan, contract) -> dict:
    """The frames of every replay fault's ``source`` log (:func:`replay_frames`), by path: read before a run starts."""
    from ...errors import LogError
    sources = {}
    for name, fault in plan.third_sender():
        if fault.source and fault.source not in sources:
            try:
                sources[fault.source] = replay_frames(fault.source, contract)
            except LogError as exc:
                raise LogError(f"[faults.{name}] source: {exc}") from None
    return sources


def replay_frames(path, contract):
    """(frame ID, cycle) -> data of every frame with a cycle counter in a log (a replay's ``source``)."""
    from ..logs.reading import read_frames
    table, _, _ = read_frames(path)
    frames = _Frames(contract)
    out = {}
    for key in table.keys():
        data, lengths, _, _ = table.columns(key)
        if key not in frames.cycle_field:
            continue
        for row, n in zip(data, lengths):
            msg = can.Message(arbitration_id=key, data=bytes(row[:n]), is_extended_id=False)
            out.setdefault((key, frames.cycle_of(msg)), bytes(row[:n]))
    return out


class InProcessFaults:
    """The faults of a plan in a run of nodes in one process (``simulate``, ``series``).

    :meth:`attach` puts a node's bus behind that node's :class:`FaultLayer` (one layer per node, kept
    across attachments: a bench that attaches for each frame it sends keeps its faults' state);
    :meth:`controllers` puts the :class:`Intruder` (forge, replay) first, so it answers each cycle
    before the TCU; :attr:`injected` and :attr:`records` are what they all injected.  Without a plan
    (None) every bus is returned as it is.
    """

    def __init__(self, plan: FaultPlan | None, contract, loop_time: float, tap=None):
        self.plan, self.contract, self.loop_time, self.tap = plan, contract, loop_time, tap
        self.layers = {}            # node -> FaultLayer
        self.wrappers = []
        self.intruder = None

    def attach(self, bus, node: str):
        """``bus`` behind the fault layer of ``node`` (``PLANT``, ``TCU``, ``BENCH``)."""
        if self.plan is None:
            return bus
        layer = self.layers.get(node)
        if layer is None:
            layer = self.layers[node] = FaultLayer(self.plan, node, self.contract, self.loop_time, tap=self.tap)
        self.wrappers.append(FaultBus(bus, layer))
        return self.wrappers[-1]

    def add_intruder(self, new_bus, sources=None, secoc: bool = False):
        """An :class:`Intruder` on a bus from ``new_bus()`` when the plan has third-sender faults; ``sources``
        and ``secoc`` as the intruder's (the replay sources read before the run: :func:`replay_sources`)."""
        if self.plan is not None and self.plan.third_sender():
            self.intruder = Intruder(new_bus(), self.plan, self.contract, self.loop_time, tap=self.tap,
                                     sources=sources, secoc=secoc)

    def controllers(self, tcu) -> list:
        """The controllers of :func:`~shiftbench.tools.running.lockstep.run_lockstep`: the intruder first."""
        return [tcu] if self.intruder is None else [self.intruder, tcu]

    @property
    def injected(self) -> collections.Counter:
        out = collections.Counter()
        for source in self._sources():
            out.update(source.injected)
        return out

    @property
    def records(self) -> list:
        return [r for source in self._sources() for r in source.records]

    def _sources(self):
        return list(self.layers.values()) + ([self.intruder] if self.intruder is not None else [])

    def shutdown(self):
        for bus in self.wrappers:
            bus.shutdown()
