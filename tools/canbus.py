"""The standard python-can options of every bus-facing command, and log writers.

``--interface/--channel/--bitrate`` as in python-can's own tools; anything not
given comes from python-can's configuration (``~/.canrc``, ``can.ini``,
``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``) or from ``--can-config
FILE``.  Opening a bus or a log that does not work is a one-line
:class:`UserError`.

Loss window of a log when its writer is killed (what python-can flushes when):
text formats (``.log``, ``.asc``, ``.csv``, ``.trc``) are flushed by
:class:`FlushingLogger` at least every ``flush_interval`` s, so at most that much is
lost; ``.blf`` writes compressed containers of 128 KiB of frames, so up to one
container (~7,500 frames, ~3 s of a bench with truth) is lost; ``.mf4`` (asammdf)
is written only on a clean stop.
"""
from __future__ import annotations

import os
import socket
import threading
import time

import can

from .errors import UserError

__all__ = ["add_bus_arguments", "open_bus", "bus_kwargs", "open_log", "FlushingLogger", "LOG_SUFFIXES"]

LOG_SUFFIXES = (".blf", ".asc", ".log", ".csv", ".trc", ".mf4")


def add_bus_arguments(parser, required=False):
    g = parser.add_argument_group("bus (python-can options; defaults from python-can's config and CAN_* variables)")
    g.add_argument("-i", "--interface", help="python-can interface: virtual, socketcan, remote, pcan, kvaser, vector, ...")
    g.add_argument("-c", "--channel", help="channel, e.g. vcan0, or ws://127.0.0.1:PORT/ for the hub")
    g.add_argument("-b", "--bitrate", type=int, help="bitrate in bit/s (500000 for the contract)")
    g.add_argument("--can-config", metavar="FILE", help="python-can configuration file to read the bus settings from")
    return g


def bus_kwargs(args):
    """The keyword arguments of ``can.Bus`` from the parsed options."""
    kwargs = {}
    if getattr(args, "can_config", None):
        if not os.path.exists(args.can_config):
            raise UserError(f"{args.can_config}: no such python-can configuration file")
        kwargs.update(can.util.load_config(path=args.can_config))
    for key in ("interface", "channel", "bitrate"):
        value = getattr(args, key, None)
        if value is not None:
            kwargs[key] = value
    return kwargs


def open_bus(kwargs, what="bus"):
    """``can.Bus(**kwargs)``, with every failure turned into one clear line."""
    try:
        if kwargs.get("interface") == "virtual":
            kwargs = {"receive_own_messages": False, **kwargs}
        bus = can.Bus(**kwargs)
        if kwargs.get("interface") == "remote":
            # frames go out in bursts of small writes: Nagle + delayed ACKs would hold them up to 40 ms
            bus.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return bus
    except Exception as exc:  # python-can raises many types (CanInterfaceNotImplementedError, OSError, ...)
        where = ", ".join(f"{k}={v}" for k, v in kwargs.items() if k in ("interface", "channel", "bitrate"))
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"cannot open {what} ({where or 'no interface configured'}): {reason}") from None


class FlushingLogger(can.Listener):
    """A python-can log writer (chosen by file extension) flushed at least every ``flush_interval`` s."""

    def __init__(self, path, flush_interval=1.0):
        path = os.fspath(path)
        suffix = os.path.splitext(path[:-3] if path.endswith(".gz") else path)[1].lower()
        if suffix not in LOG_SUFFIXES:
            raise UserError(f"{path}: unknown log format {suffix or '(none)'}; use one of {', '.join(LOG_SUFFIXES)}")
        try:
            self.writer = can.Logger(path)
        except ImportError as exc:
            raise UserError(f"{path}: {suffix} logs need an optional package ({exc.name}); "
                            f"pip install 'shiftbench[mf4]'") from None
        except OSError as exc:
            raise UserError(f"cannot write {path}: {exc.strerror}") from None
        self.path = path
        self.flush_interval = flush_interval
        self._lock = threading.Lock()   # a Notifier thread and the node's own sends may share a log
        self._next_flush = time.monotonic() + flush_interval
        self._stopped = False

    def on_message_received(self, msg):
        with self._lock:
            if self._stopped:
                return
            self.writer.on_message_received(msg)
            now = time.monotonic()
            if now >= self._next_flush:
                self._next_flush = now + self.flush_interval
                fh = getattr(self.writer, "file", None)
                if fh is not None and hasattr(fh, "flush"):
                    fh.flush()

    def stop(self):
        with self._lock:
            if not self._stopped:
                self._stopped = True
                self.writer.stop()


def open_log(path, flush_interval=1.0):
    return FlushingLogger(path, flush_interval)
