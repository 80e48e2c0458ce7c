"""In-process benches: nodes on python-can ``virtual`` buses, stepped in lockstep.

The fast, deterministic way to run the real nodes (``simulate``, the
estimation examples, the figures, the tests): the plant publishes cycle k,
every controller (the TCU, or an open-loop commander) answers from the frames
it received, the plant takes the command that echoes k and integrates.  One
loop, :func:`run_lockstep`, serves all of them.
"""
from __future__ import annotations

import itertools
import os

import can

__all__ = ["VirtualBuses", "run_lockstep"]

_channels = itertools.count()


class VirtualBuses:
    """Creates python-can virtual buses on channels unique to this process; closes them all on exit."""

    def __init__(self, what="bench"):
        self.prefix = f"shiftbench-{what}-{os.getpid()}-{next(_channels)}"
        self.buses = []

    def bus(self, channel="control") -> can.BusABC:
        """A new attachment to channel ``channel`` (attachments to one channel hear each other)."""
        bus = can.Bus(interface="virtual", channel=f"{self.prefix}-{channel}", receive_own_messages=False)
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


def run_lockstep(plant, controllers, cycles: int, after_cycle=None, progress=None):
    """Step ``plant`` and ``controllers`` through ``cycles`` cycles in lockstep; returns the plant's summary.

    Each controller has ``service(timeout)`` (handle what arrived; answer the
    cycle).  ``after_cycle()`` is called once the plant has integrated a cycle
    (the controllers still hold the state they answered it with);
    ``progress(1)`` after each cycle.  Everything sent has arrived when the
    controllers have been serviced, so a cycle without a command had it lost or
    rejected on the bus: the plant runs it without one (its command watchdog) and
    counts it.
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
    return plant.finish()
