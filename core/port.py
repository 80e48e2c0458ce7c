"""A node's attachment to the bus: contract frames out, checked frames in.

Both nodes (plant and TCU) talk to a python-can ``Bus`` through a
:class:`Port`: it encodes with the contract's :class:`Sender`, checks with its
:class:`Receiver`, optionally copies every frame it sends (and, for a node
that keeps its own log, every frame it receives) to a ``tap`` (a python-can
``Listener`` such as ``can.Logger``) and counts what went through.  Truth
frames may go to a separate bus.  With a SecOC layer (:class:`~shiftbench.dbc.secoc.SecOC`)
the frames it secures leave as secured PDUs and the secured PDUs it verifies
are checked before the E2E check; a bus that records what it really sends
(a fault layer: ``records_sent``) is its own tap for sent frames.
"""
from __future__ import annotations

import dataclasses
import time

import can
import numpy as np

from .dbc.codec import Receiver, Sender
from .dbc.spec import contract
from .dbc.vector import GroupPacker
from .errors import TransportLost

__all__ = ["Port", "NodeSummary", "percentiles_ms", "shut"]


def shut(bus):
    """Shut a bus down; a transport that is already gone (a stopped hub) is not an error here.

    When the interface's own shutdown fails (it writes to a dead socket), the bus
    is still marked shut down, so that python-can does not try again, noisily,
    when the object is collected.
    """
    try:
        bus.shutdown()
    except Exception:  # OSError, a closed websocket, CanError: whatever a gone transport raises on closing
        can.BusABC.shutdown(bus)


def _anyone(arbitration_id):
    """A bus that cannot tell who hears a frame: anyone may."""
    return True


@dataclasses.dataclass
class NodeSummary:
    """What every node reports when it stops (subclasses add their own counters)."""

    cycles: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    rejected: int = 0

    gaps: list = dataclasses.field(default_factory=list)   # s, transport outages ended by a reconnect
    unsent: int = 0               # frames not sent while the transport was down
    withheld: int = 0             # SecOC: secured frames not sent before the verifier's session value was known

    def take_counts(self, port):
        """Copy the frame and transport counters of ``port``; returns self."""
        self.frames_sent, self.frames_received, self.rejected = port.sent, port.received, port.rejected()
        self.gaps, self.unsent = list(port.gaps), port.unsent
        self.withheld = port.secoc.withheld if port.secoc is not None else 0
        return self

    def head(self, node, misses):
        text = (f"{node}: {self.cycles} cycles, {self.frames_sent} frames sent, {self.frames_received} received, "
                f"{self.rejected} rejected, {misses} deadline misses")
        if self.gaps:
            text += f", transport lost and back {len(self.gaps)}x ({', '.join(f'{1e3 * g:.0f} ms' for g in self.gaps)})"
        if self.unsent:
            text += f", {self.unsent} frames unsent (transport down)"
        if self.withheld:
            text += f", {self.withheld} secured frames withheld (no SecOC session of their receiver yet)"
        return text


class Port:
    """Send and receive contract frames on ``bus`` (and truth frames on ``truth_bus``)."""

    def __init__(self, bus: can.BusABC, consumes, truth_bus: can.BusABC | None = None, tap=None,
                 deadline_cycles: int = 3, tap_received: bool = False, reopen=None, reconnect_s: float = 5.0,
                 secoc=None):
        self.bus = bus
        self.truth_bus = truth_bus if truth_bus is not None else bus
        self.tap = tap
        self.tap_received = tap_received and tap is not None
        self.contract = contract()
        self.sender = Sender(self.contract)
        self.secoc = secoc
        self.receiver = Receiver(consumes, self.contract, deadline_cycles=deadline_cycles)
        self.consumes = tuple(consumes)
        self.sent = 0
        self.received = 0
        self.reopen = reopen          # "control"/"truth" -> a new bus as configured (real time: reconnect), or None
        self.reconnect_s = reconnect_s
        self.unsent = 0               # frames not sent while the transport was down
        self.gaps = []                # s, each transport outage that ended in a reconnect
        self.lost = None              # why the transport went down (None: it is up)
        self._down_at = self._tried_at = 0.0
        self._own = set()             # IDs this node sent: one sender per ID (the contract), so these are echoes
        self.hosted = {}              # frame ID -> the Port of a node run on this attachment that consumes it
        self.transport = self         # the port whose attachment sends this port's frames (its host's, if hosted)
        self.echoes = 0               # own frames heard back (udp_multicast loops every datagram back)
        self.side = {}                # standard ID -> callable(msg): frames outside the contract for another layer (UDS)

    def host(self, port: "Port"):
        """Receive for ``port`` too: a node run in this node's process on its bus attachment (the engine
        controller in the plant's).  The frames it consumes are checked by its receiver and returned by
        :meth:`recv` as its frames; what this port's SecOC layer verifies, it verifies for both.  Its frames
        go out through this port's attachment (counted, tapped and reconnected with this port's)."""
        self.hosted.update({self.contract.spec(name).frame_id: port for name in port.consumes})
        port.transport = self

    # --- the transport ----------------------------------------------------------------------------
    def fail(self, exc):
        """The bus raised: TransportLost, or (with ``reopen``) the transport is down until :meth:`maintain`."""
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if self.reopen is None:
            raise TransportLost(f"the bus failed ({type(exc).__name__}: {reason})") from None
        if self.lost is None:
            self.lost = f"{type(exc).__name__}: {reason}"
            self._down_at = self._tried_at = time.monotonic()

    def maintain(self, retry_every: float = 0.2) -> bool:
        """While the transport is down, reopen it (at most every ``retry_every`` s); True when it is up.

        A transport down for more than ``reconnect_s`` s is :class:`TransportLost`;
        a reconnect records the outage in :attr:`gaps`.
        """
        if self.lost is None:
            return True
        now = time.monotonic()
        if now - self._down_at > self.reconnect_s:
            raise TransportLost(f"the bus failed ({self.lost}) and did not come back within {self.reconnect_s:g} s")
        if now - self._tried_at < retry_every:
            return False
        self._tried_at = now
        old = (self.bus, self.truth_bus)
        try:
            bus = self.reopen("control")
            truth = bus if self.truth_bus is self.bus else self.reopen("truth")
        except Exception:  # still down (the hub not back yet): try again later
            return False
        for b in set(old):
            shut(b)
        self.bus, self.truth_bus = bus, truth
        self.gaps.append(time.monotonic() - self._down_at)
        self.lost = None
        return True

    def _transmit(self, bus, messages):
        """Send ``messages`` (frames of one ID) on ``bus``, the sent ones also to the tap (stamped with the wall clock
        if unstamped; all at once to a tap with ``on_messages_received``) unless the bus records what it sends
        itself.  While the transport is down, or from the frame it fails on (:meth:`fail`), the frames are
        counted as unsent."""
        if self.transport is not self:
            return self.transport._transmit(self.transport.bus, messages)
        if self.lost is not None:
            self.unsent += len(messages)
            return
        send = bus.send
        sent, failure = 0, None
        for msg in messages:
            try:
                send(msg)
            except Exception as exc:  # any interface's failure (OSError, CanError, a closed websocket)
                failure = exc
                break
            sent += 1
        if sent:
            tap = self.tap
            if tap is not None and not getattr(bus, "records_sent", False):
                done = messages if sent == len(messages) else messages[:sent]
                for msg in done:
                    if not msg.timestamp:
                        msg.timestamp = time.time()
                # a log writer takes the frames of one call at once (a truth group is 40 frames a cycle)
                many = getattr(tap, "on_messages_received", None)
                if many is not None:
                    many(done)
                else:
                    for msg in done:
                        tap.on_message_received(msg)
            self.sent += sent
            self._own.add(messages[0].arbitration_id)
        if failure is not None:
            self.unsent += len(messages) - sent
            self.fail(failure)

    def send(self, name: str, signals: dict):
        """Encode and send one frame of the contract (as its secured PDUs where SecOC secures it)."""
        msg = self.sender.encode(name, signals)
        if self.secoc is None:
            self._transmit(self.bus, (msg,))
            return
        for frame in self.secoc.protect(msg):
            self._transmit(self.bus, (frame,))
        self._secoc_out()

    def send_frame(self, msg: can.Message):
        """Send a frame outside the contract as it is (another layer's: ISO-TP), to the tap too."""
        self._transmit(self.bus, (msg,))

    def announce(self):
        """Announce this node's SecOC session value (a no-op without SecOC)."""
        if self.secoc is not None:
            self.secoc.announce()
            self._secoc_out()

    def hear(self, msg):
        """Pass a frame received elsewhere (a recorder reading the bus itself) to the SecOC layer: its sessions;
        None: nothing arrived (an idle node re-announces)."""
        if self.secoc is not None:
            if msg is None:
                self.secoc.idle()
            else:
                self.secoc.accept(msg, self.receiver.rejects)
            self._secoc_out()

    def _secoc_out(self):
        while self.secoc is not None and self.secoc.outbox:
            self._transmit(self.bus, (self.secoc.outbox.pop(0),))

    def describe(self, name: str, document: dict):
        """Send a provenance document as the segments of message ``name`` (see :mod:`shiftbench.dbc.provenance`);
        with SecOC, the document carries the layer's settings and the key's fingerprint (``secoc``)."""
        from .dbc.provenance import segments
        if self.secoc is not None:
            document = {**document, "secoc": self.secoc.describe()}
        for signals in segments(document):
            self.send(name, signals)

    def group(self, names, sources) -> GroupPacker:
        """A :class:`GroupPacker` of messages ``names`` cut from matrices whose columns are ``sources``.

        As :meth:`Sender.encode`: the contract's wrap-around counters are taken
        modulo their width, other values saturate to their signal's range.
        """
        specs = [self.contract.spec(name) for name in names]
        return GroupPacker((spec.message for spec in specs), sources,
                           {k: bits for spec in specs for k, bits in spec.wrap_bits.items()})

    def send_group(self, packer: GroupPacker, matrix):
        """Send a frame of each message of ``packer`` per row of ``matrix`` (truth frames go to the truth bus).

        Frames that no attachment of an in-process bus would queue (its ``heard``,
        :class:`~shiftbench.tools.running.lockstep.SharedBus`) are counted as sent but not
        built when the port has no tap: truth frames a sweep's TCU does not read.
        """
        for message, frames in zip(packer.messages, packer.pack(matrix)):
            spec = self.contract.by_name[message.name]
            bus = self.truth_bus if spec.group == "Truth" else self.bus
            if self.tap is None and self.lost is None and not getattr(bus, "heard", _anyone)(spec.frame_id):
                # an in-process bus on which no attachment would queue them, and no log: sent, never built
                self.sent += len(frames)
                self._own.add(spec.frame_id)
                continue
            self._transmit(bus, [can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False,
                                             dlc=spec.length, is_fd=spec.fd, bitrate_switch=spec.brs)
                                 for data in frames])

    def recv(self, timeout: float | None, bus: can.BusABC | None = None):
        """The next accepted frame within ``timeout`` s, or None (rejected frames are counted and skipped).

        Once ``timeout`` (> 0) has run out it returns None even while frames keep coming (a flood of frames
        it rejects must not hold a real-time cycle); ``timeout`` 0 takes what is queued, None waits for ever.
        """
        bus = self.bus if bus is None else bus
        # a python-can Bus, or a BufferedReader fed by a Notifier (several buses into one queue)
        get = bus.recv if hasattr(bus, "recv") else bus.get_message
        deadline = None if not timeout else time.monotonic() + timeout
        left = timeout   # 0 (what is queued) or None (for ever) without a deadline
        tried = False
        hosted, side, secoc = self.hosted, self.side, self.secoc
        while True:
            if deadline is not None:
                left = max(0.0, deadline - time.monotonic())
                if tried and left == 0.0:
                    return None
                tried = True
            if self.lost is not None:   # nothing arrives while the transport is down
                time.sleep(left if left is not None else 0.05)
                return None
            try:
                msg = get(left)
            except Exception as exc:  # any interface's failure (OSError, CanError, a closed websocket)
                self.fail(exc)
                continue
            if msg is None:
                self.hear(None)
                return None
            if self.echo(msg):
                continue
            self.received += 1
            if self.tap_received:
                self.tap.on_message_received(msg)
            if side and not msg.is_extended_id and msg.arbitration_id in side:
                side[msg.arbitration_id](msg)
                continue
            if secoc is not None:
                msg = secoc.accept(msg, self.receiver.rejects)
                self._secoc_out()
                if msg is None:
                    continue
            port = hosted.get(msg.arbitration_id) if hosted else None
            frame = (self if port is None else port).receiver.receive(msg)
            if frame is not None:
                return frame

    def echo(self, msg) -> bool:
        """True (and counted) for one of this node's own frames heard back.

        Every ID has one sender in the contract, so a standard-ID frame with an ID
        this node sends is its own, looped back by the transport (``udp_multicast``
        does; the hub and SocketCAN do not).
        """
        if msg.is_extended_id or msg.arbitration_id not in self._own:
            return False
        self.echoes += 1
        return True

    def rejected(self) -> int:
        return self.receiver.reject_count()


def percentiles_ms(seconds):
    """p50 / p99 / max of durations in s, as a dict in ms (empty for no data): node timing reports."""
    if not len(seconds):
        return {}
    a = np.asarray(seconds) * 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}
