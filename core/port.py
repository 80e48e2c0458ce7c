"""A node's attachment to the bus: contract frames out, checked frames in.

Both nodes (plant and TCU) talk to a python-can ``Bus`` through a
:class:`Port`: it encodes with the contract's :class:`Sender`, checks with its
:class:`Receiver`, optionally copies every frame it sends (and, for a node
that keeps its own log, every frame it receives) to a ``tap`` (a python-can
``Listener`` such as ``can.Logger``) and counts what went through.  Truth
frames may go to a separate bus.
"""
from __future__ import annotations

import dataclasses
import time

import can
import numpy as np

from .dbc.codec import Receiver, Sender
from .dbc.spec import contract
from .dbc.vector import GroupPacker

__all__ = ["Port", "NodeSummary", "percentiles_ms"]


@dataclasses.dataclass
class NodeSummary:
    """What every node reports when it stops (subclasses add their own counters)."""

    cycles: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    rejected: int = 0

    def take_counts(self, port):
        """Copy the frame counters of ``port``; returns self."""
        self.frames_sent, self.frames_received, self.rejected = port.sent, port.received, port.rejected()
        return self

    def head(self, node, misses):
        return (f"{node}: {self.cycles} cycles, {self.frames_sent} frames sent, {self.frames_received} received, "
                f"{self.rejected} rejected, {misses} deadline misses")


class Port:
    """Send and receive contract frames on ``bus`` (and truth frames on ``truth_bus``)."""

    def __init__(self, bus: can.BusABC, consumes, truth_bus: can.BusABC | None = None, tap=None,
                 deadline_cycles: int = 3, tap_received: bool = False):
        self.bus = bus
        self.truth_bus = truth_bus if truth_bus is not None else bus
        self.tap = tap
        self.tap_received = tap_received and tap is not None
        self.contract = contract()
        self.sender = Sender(self.contract)
        self.receiver = Receiver(consumes, self.contract, deadline_cycles=deadline_cycles)
        self.sent = 0
        self.received = 0

    def _transmit(self, bus, messages):
        """Send ``messages`` on ``bus``, each also to the tap (stamped with the wall clock if unstamped)."""
        send, tap = bus.send, self.tap
        for msg in messages:
            send(msg)
            if tap is not None:
                if not msg.timestamp:
                    msg.timestamp = time.time()
                tap.on_message_received(msg)
        self.sent += len(messages)

    def send(self, name: str, signals: dict):
        """Encode and send one frame of the contract."""
        self._transmit(self.bus, (self.sender.encode(name, signals),))

    def describe(self, name: str, document: dict):
        """Send a provenance document as the segments of message ``name`` (see :mod:`shiftbench.dbc.provenance`)."""
        from .dbc.provenance import segments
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
        """Send a frame of each message of ``packer`` per row of ``matrix`` (truth frames go to the truth bus)."""
        for message, frames in zip(packer.messages, packer.pack(matrix)):
            spec = self.contract.by_name[message.name]
            self._transmit(self.truth_bus if spec.group == "Truth" else self.bus,
                           [can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False,
                                        dlc=spec.length) for data in frames])

    def recv(self, timeout: float | None, bus: can.BusABC | None = None):
        """The next accepted frame within ``timeout`` s, or None (rejected frames are counted and skipped)."""
        bus = self.bus if bus is None else bus
        # a python-can Bus, or a BufferedReader fed by a Notifier (several buses into one queue)
        get = bus.recv if hasattr(bus, "recv") else bus.get_message
        deadline = None if not timeout else time.monotonic() + timeout
        while True:
            left = timeout if deadline is None else max(0.0, deadline - time.monotonic())
            msg = get(left)
            if msg is None:
                return None
            self.received += 1
            if self.tap_received:
                self.tap.on_message_received(msg)
            frame = self.receiver.receive(msg)
            if frame is not None:
                return frame

    def rejected(self) -> int:
        return self.receiver.reject_count()


def percentiles_ms(seconds):
    """p50 / p99 / max of durations in s, as a dict in ms (empty for no data): node timing reports."""
    if not len(seconds):
        return {}
    a = np.asarray(seconds) * 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}
