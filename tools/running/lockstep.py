"""In-process benches: nodes on in-process python-can buses, stepped in lockstep.

The fast, deterministic way to run the real nodes (``simulate``, sweeps, the
estimation examples, the figures, the tests): the plant publishes cycle k,
every controller (the TCU, or an open-loop commander) answers from the frames
it received, the plant takes the command that echoes k and integrates.  One
loop, :func:`run_lockstep`, serves all of them.

The buses are :class:`SharedBus` by default, or python-can's own ``virtual``
interface (``VirtualBuses(interface="virtual")``): both carry the same frames
in the same order (a test compares their logs), the shared one without
copying them.
"""
from __future__ import annotations

import collections
import itertools
import os
import threading

import can

__all__ = ["SharedBus", "VirtualBuses", "run_lockstep", "exchange_sessions", "INTERFACES"]

_channels = itertools.count()


class SharedBus(can.BusABC):
    """A python-can bus inside one process whose attachments share each frame instead of copying it.

    python-can's ``virtual`` interface deep-copies every frame for every
    receiver and stamps the copy (a third of a lockstep cycle went there).  Here
    a sent ``can.Message`` is queued as it is for every other attachment of the
    same ``channel`` whose filters (python-can ``can_filters``) accept it; the
    filters are applied at send time, so a frame an attachment does not consume
    is never queued for it, as a CAN controller's acceptance filter drops it
    before the software sees it (:meth:`heard` tells a sender whether anyone
    would queue an ID: a node with no log to feed need not build the frames).
    Receivers must treat frames as read-only
    (shiftbench's nodes and log writers do); frames keep the sender's
    timestamp, channel and direction fields.  Thread-safe: ``recv`` with a
    timeout waits for a frame.
    """

    _registry: dict = {}                 # channel -> tuple of attachments
    _registry_lock = threading.Lock()

    def __init__(self, channel="shared", can_filters=None, receive_own_messages: bool = False, **kwargs):
        self.channel_info = f"shiftbench shared in-process bus, channel {channel!r}"
        self._channel = channel
        self._queue = collections.deque()
        self._ready = threading.Condition()
        self._waiting = 0
        self._ids = self._accepts = None   # receive filter: a set of 11-bit IDs, or python-can's own matching
        self.receive_own_messages = receive_own_messages
        super().__init__(channel, can_filters=can_filters, **kwargs)
        if can_filters is not None and not can_filters:
            self._ids = frozenset()   # an empty filter list hears nothing (python-can would take it for no filter)
        with self._registry_lock:
            self._registry[channel] = self._registry.get(channel, ()) + (self,)

    def _apply_filters(self, filters):
        exact = filters is not None and all(f.get("can_mask") == 0x7FF and f.get("extended") is False
                                            for f in filters)
        self._ids = frozenset(f["can_id"] for f in filters) if exact else None   # the usual case
        self._accepts = self._matches_filters if filters is not None and not exact else None

    def send(self, msg: can.Message, timeout=None) -> None:
        for bus in self._registry.get(self._channel, ()):
            if bus is self and not self.receive_own_messages:
                continue
            ids = bus._ids
            if (msg.arbitration_id in ids and not msg.is_extended_id) if ids is not None else \
                    (bus._accepts is None or bus._accepts(msg)):
                bus._queue.append(msg)
                if bus._waiting:
                    with bus._ready:
                        bus._ready.notify()

    def heard(self, arbitration_id: int) -> bool:
        """Whether another attachment of this channel would queue a standard frame with this ID (its filters)."""
        probe = None
        for bus in self._registry.get(self._channel, ()):
            if bus is self and not self.receive_own_messages:
                continue
            if bus._ids is not None:
                if arbitration_id in bus._ids:
                    return True
            elif bus._accepts is None:
                return True
            else:
                probe = probe or can.Message(arbitration_id=arbitration_id, is_extended_id=False)
                if bus._accepts(probe):
                    return True
        return False

    def recv(self, timeout=None):
        """As :meth:`can.BusABC.recv`; a frame already queued is taken without its per-call bookkeeping."""
        if self._queue:
            return self._queue.popleft()
        return super().recv(timeout)

    def _recv_internal(self, timeout):
        queue = self._queue
        if queue:
            return queue.popleft(), True
        if timeout is not None and timeout <= 0:
            return None, True
        with self._ready:
            self._waiting += 1
            try:
                self._ready.wait_for(lambda: queue, timeout)
            finally:
                self._waiting -= 1
        return (queue.popleft() if queue else None), True

    def shutdown(self) -> None:
        with self._registry_lock:
            left = tuple(bus for bus in self._registry.get(self._channel, ()) if bus is not self)
            if left:
                self._registry[self._channel] = left
            else:
                self._registry.pop(self._channel, None)
        super().shutdown()


#: interface name -> how to open one attachment of a channel with receive filters.  python-can's virtual
#: bus gets none: it filters in software inside ``recv``, where a dropped frame ends a zero-timeout call
#: (its receivers ignore what they do not consume instead, and count it).
INTERFACES = {
    "shared": lambda channel, filters: SharedBus(channel, can_filters=filters),
    "virtual": lambda channel, filters: can.Bus(interface="virtual", channel=channel, receive_own_messages=False),
}


class VirtualBuses:
    """Creates in-process buses on channels unique to this process; closes them all on exit.

    ``interface``: ``"shared"`` (:class:`SharedBus`, the default) or python-can's ``"virtual"``.
    """

    def __init__(self, what="bench", interface="shared"):
        if interface not in INTERFACES:
            raise ValueError(f"in-process interface {interface!r}: choose from {', '.join(INTERFACES)}")
        self.prefix = f"shiftbench-{what}-{os.getpid()}-{next(_channels)}"
        self.interface = interface
        self.buses = []

    def bus(self, channel="control", consumes=None) -> can.BusABC:
        """A new attachment to channel ``channel`` (attachments to one channel hear each other).

        ``consumes``: frame IDs this attachment receives (a receive filter); None: every frame.
        """
        filters = None if consumes is None else [{"can_id": i, "can_mask": 0x7FF, "extended": False}
                                                 for i in consumes]
        bus = INTERFACES[self.interface](f"{self.prefix}-{channel}", filters)
        self.buses.append(bus)
        return bus

    def close(self, bus):
        """Shut one attachment down (a sender that must not queue every later frame)."""
        bus.shutdown()
        self.buses.remove(bus)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for bus in self.buses:
            bus.shutdown()
        self.buses = []


def exchange_sessions(ports, rounds: int = 8):
    """SecOC in one process: every port announces its session value and the answers go round until none is
    left, so that each node holds the others' values before cycle 0 (as a bench's nodes do once they have
    heard each other)."""
    for port in ports:
        port.announce()
    for _ in range(rounds):
        sent = sum(port.sent for port in ports)
        for port in ports:
            port.recv(0.0)   # nothing but announcements is on the bus yet: the SecOC layers take them all
        if sum(port.sent for port in ports) == sent:
            return


def run_lockstep(plant, controllers, cycles: int, after_cycle=None, progress=None, until=None):
    """Step ``plant`` and ``controllers`` through ``cycles`` cycles in lockstep; returns the plant's summary.

    Each controller has ``service(timeout)`` (handle what arrived; answer the
    cycle).  ``after_cycle()`` is called once the plant has integrated a cycle
    (the controllers still hold the state they answered it with);
    ``progress(1)`` after each cycle; ``until()`` True after a cycle ends the
    run there.  Everything sent has arrived when the controllers have been
    serviced, so a cycle without a command had it lost or rejected on the bus:
    the plant runs it without one (its command watchdog) and counts it.
    """
    plant.start()
    for _ in range(cycles):
        for controller in controllers:
            controller.service(0.0)
        plant.poll(0.0)
        plant.integrate(*plant.apply_command())
        if after_cycle is not None:
            after_cycle()
        if progress is not None:
            progress(1)
        if until is not None and until():
            break
    return plant.finish()
