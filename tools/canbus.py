"""The standard python-can options of every bus-facing command, and log writers.

Bus options are python-can's own (:mod:`can.cli`: ``--interface``,
``--channel``, ``--bitrate``, ``--fd``, ``--bus-kwargs`` ...); anything not
given comes from python-can's configuration (``~/.canrc``, ``can.ini``,
``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``) or from ``--can-config
FILE``.  Opening a bus that does not work is a one-line
:class:`~shiftbench.errors.BusError`, a log that cannot be written a
:class:`~shiftbench.errors.UsageError`.

Loss window of a log when its writer is killed: :class:`FlushingLogger` flushes
the text formats (``.log``, ``.asc``, ``.csv``, ``.trc``) and writes the frames a
``.blf`` writer buffered as a container at least every ``flush_interval`` s (on the
first frame after it), so at most the frames of that last interval are lost (a
killed BLF is read as truncated: its header was never completed); ``.mf4``
(asammdf) is written only on a clean stop.
"""
from __future__ import annotations

import argparse
import importlib
import os
import socket
import threading
import time

import can
import can.cli

from ..errors import BusError, MissingDependency, UsageError
from ..port import shut

__all__ = ["add_bus_arguments", "open_bus", "close_bus", "bus_config", "bus_argv", "open_log", "FlushingLogger", "LOG_SUFFIXES",
           "require_log_package"]

LOG_SUFFIXES = (".blf", ".asc", ".log", ".csv", ".trc", ".mf4")
#: the udp_multicast group when none is given: python-can's IPv4 default (its IPv6 one needs an IPv6
#: multicast route, which a loopback-only network namespace lacks); datagrams go out with TTL 1
UDP_MULTICAST_GROUP = "239.74.163.2"
#: log formats that need an optional package: suffix -> (module, shiftbench extra)
_OPTIONAL = {".mf4": ("asammdf", "mf4")}


def require_log_package(path, suffix):
    """MissingDependency naming the extra to install when ``suffix``'s reader/writer package is absent."""
    need = _OPTIONAL.get(suffix)
    if need is None:
        return
    try:
        importlib.import_module(need[0])
    except ImportError:
        raise MissingDependency(f"{path}: {suffix} logs need the optional package {need[0]}; "
                                f"pip install 'shiftbench[{need[1]}]'") from None
_FORWARDED = ("interface", "channel", "bitrate", "fd", "data_bitrate")


def add_bus_arguments(parser):
    """python-can's bus options (:func:`can.cli.add_bus_arguments`) and ``--can-config FILE``."""
    can.cli.add_bus_arguments(parser, group_title="bus (python-can options; defaults from python-can's "
                                                  "configuration and CAN_* variables)")
    parser.add_argument("--can-config", metavar="FILE",
                        help="python-can configuration file to read the bus settings from")


def bus_config(args) -> dict:
    """The bus settings given: ``--can-config FILE`` first, then the options on the command line."""
    config = {}
    if getattr(args, "can_config", None):
        if not os.path.exists(args.can_config):
            raise UsageError(f"{args.can_config}: no such python-can configuration file")
        config.update(can.util.load_config(path=args.can_config))
    for key in _FORWARDED + ("can_filters", "timing"):
        if key in args:
            config[key] = getattr(args, key)
    config.update(getattr(args, "bus_kwargs", {}) or {})
    return config


def bus_argv(config) -> list:
    """The command-line options that give another process the same bus (interface, channel, bitrate)."""
    out = []
    for key in _FORWARDED:
        value = config.get(key)
        if value is None or value is False:
            continue
        flag = f"--{key.replace('_', '-')}"
        out += [flag] if value is True else [flag, str(value)]
    return out


def open_bus(config, what="bus"):
    """A python-can bus for ``config`` (see :func:`bus_config`), every failure one clear line."""
    config = dict(config)
    if config.get("interface") == "virtual":
        config.setdefault("receive_own_messages", False)
    if config.get("interface") == "udp_multicast" and not config.get("channel"):
        config["channel"] = UDP_MULTICAST_GROUP
    namespace = argparse.Namespace()
    try:
        bus = can.cli.create_bus_from_namespace(namespace, **config)
    except argparse.ArgumentError as exc:   # python-can wraps the interface's error
        raise BusError(_bus_failure(config, what, exc.__cause__ or exc)) from None
    except Exception as exc:  # python-can raises many types (CanInterfaceNotImplementedError, OSError, ...)
        raise BusError(_bus_failure(config, what, exc)) from None
    if config.get("interface") == "remote":
        # frames go out in bursts of small writes: Nagle + delayed ACKs would hold them up to 40 ms
        bus.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return bus


def close_bus(bus):
    """Shut a bus down; a transport that is already gone (a stopped hub) is not an error here."""
    shut(bus)


def _bus_failure(config, what, exc):
    where = ", ".join(f"{k}={config[k]}" for k in ("interface", "channel", "bitrate") if config.get(k) is not None)
    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return f"cannot open {what} ({where or 'no interface configured'}): {reason}"


class FlushingLogger(can.Listener):
    """A python-can log writer (chosen by file extension) flushed at least every ``flush_interval`` s."""

    def __init__(self, path, flush_interval=1.0):
        path = os.fspath(path)
        suffix = os.path.splitext(path[:-3] if path.endswith(".gz") else path)[1].lower()
        if suffix not in LOG_SUFFIXES:
            raise UsageError(f"{path}: unknown log format {suffix or '(none)'}; use one of {', '.join(LOG_SUFFIXES)}")
        require_log_package(path, suffix)
        try:
            self.writer = can.Logger(path)
        except OSError as exc:
            raise UsageError(f"cannot write {path}: {exc.strerror}") from None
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
                # BLF: write the frames buffered so far as a container (python-can has no public call for it)
                container = getattr(self.writer, "_flush", None)
                if container is not None:
                    container()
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
