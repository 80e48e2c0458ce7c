"""The standard python-can options of every bus-facing command, and log writers.

Bus options are python-can's own (:mod:`can.cli`: ``--interface``,
``--channel``, ``--bitrate``, ``--fd``, ``--bus-kwargs`` ...); anything not
given comes from python-can's configuration (``~/.canrc``, ``can.ini``,
``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``) or from ``--can-config
FILE``.  Opening a bus that does not work is a one-line
:class:`~shiftbench.errors.BusError`, a log that cannot be written a
:class:`~shiftbench.errors.UsageError`.

Writing a log (:func:`open_log`, the one place every command opens one): a log
python-can cannot write (an unknown suffix, ``.blf.gz`` or ``.mf4.gz``, MF4
without asammdf, a missing or read-only folder) is refused by
:func:`check_log_path` before the run; the frames go to the log's partial name
(``bench.blf`` -> ``bench.partial.blf``, :class:`shiftbench.files.OutputFile`),
locked against a second writer, and the file is moved to its name when the
writer stops -- so an existing log of that name is replaced only by a complete
one, and a writer that stops before its first frame leaves it as it was.

Loss window of a log when its writer is killed: :class:`FlushingLogger` flushes
the text formats (``.log``, ``.asc``, ``.csv``, ``.trc``) and writes the frames a
``.blf`` writer buffered as a container at least every ``flush_interval`` s (on the
first frame after it), so at most the frames of that last interval are lost; the
killed run's log stays under its partial name (a killed BLF is read as truncated:
its header was never completed); ``.mf4`` (asammdf) is written only on a clean stop.
"""
from __future__ import annotations

import argparse
import errno
import importlib
import os
import socket
import struct
import threading
import time

import can
import can.cli
from can.interfaces.udp_multicast.bus import SO_TIMESTAMPNS, GeneralPurposeUdpMulticastBus, UdpMulticastBus

from ...errors import BusError, MissingDependency, UsageError
from ...files import OutputFile, check_output, open_input
from ...port import shut

__all__ = ["add_bus_arguments", "open_bus", "close_bus", "bus_config", "node_bus_config", "bus_argv", "open_log",
           "FlushingLogger", "LOG_SUFFIXES", "TEXT_LOG_SUFFIXES", "require_log_package", "check_log_path"]

LOG_SUFFIXES = (".blf", ".asc", ".log", ".csv", ".trc", ".mf4")
#: the text formats: python-can reads and writes them gzip-compressed too (``.log.gz``); BLF and MF4 only read so
TEXT_LOG_SUFFIXES = (".asc", ".log", ".csv", ".trc")
#: the udp_multicast group when none is given: python-can's IPv4 default (its IPv6 one needs an IPv6
#: multicast route, which a loopback-only network namespace lacks); datagrams go out with TTL 1
UDP_MULTICAST_GROUP = "239.74.163.2"
#: the network interface a udp_multicast bus is bound to and joins its group on, unless the bus option
#: ``multicast_interface`` (``--bus-kwargs multicast_interface=eth0``) names another
UDP_MULTICAST_INTERFACE = "lo"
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
#: bus options of shiftbench's own that another process gets as ``--bus-kwargs NAME=VALUE``
_FORWARDED_KWARGS = ("multicast_interface",)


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
        open_input(args.can_config, "config").close()   # a regular file of its size: python-can reads it then
        config.update(can.util.load_config(path=args.can_config))
    for key in _FORWARDED + ("can_filters", "timing"):
        if key in args:
            config[key] = getattr(args, key)
    config.update(getattr(args, "bus_kwargs", {}) or {})
    return config


def node_bus_config(args, consumes, frame_ids=()) -> dict:
    """:func:`bus_config` of a node with its acceptance filter: the messages ``consumes`` (names) and the
    frames ``frame_ids`` outside the contract (standard IDs: the TCU's diagnostic requests) only, unless
    ``--filter`` gave one or the node keeps a log (``--log``: it holds the whole run).  A hub then forwards
    the node nothing else and SocketCAN drops the rest in the kernel (a real-time TCU over the hub parsed
    ten times the frames it uses: the plant's truth frames)."""
    config = bus_config(args)
    if not config.get("can_filters") and not getattr(args, "log", None):
        from ...dbc.spec import contract
        c = contract()
        ids = [c.spec(name).frame_id for name in dict.fromkeys(consumes)] + list(frame_ids)
        config["can_filters"] = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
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
    kwargs = [f"{key}={config[key]}" for key in _FORWARDED_KWARGS if config.get(key) is not None]
    return out + (["--bus-kwargs", *kwargs] if kwargs else [])


def open_bus(config, what="bus"):
    """A python-can bus for ``config`` (see :func:`bus_config`), every failure one clear line."""
    config = dict(config)
    if config.get("interface") == "virtual":
        config.setdefault("receive_own_messages", False)
    try:
        if config.get("interface") == "udp_multicast":
            bus = _udp_multicast(config)
        else:
            bus = can.cli.create_bus_from_namespace(argparse.Namespace(), **config)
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
    cause = exc if isinstance(exc, OSError) else exc.__cause__
    if config.get("interface") == "socketcan" and isinstance(cause, OSError):
        channel = config.get("channel") or "vcan0"
        steps = f"sudo ip link add dev {channel} type vcan; sudo ip link set up {channel}"
        if cause.errno == errno.EAFNOSUPPORT:   # python-can's socket(AF_CAN, ...): the kernel has no CAN modules
            reason = (f"this kernel has no SocketCAN (address family AF_CAN not supported): it needs the modules "
                      f"can-raw and vcan (sudo modprobe -a can-raw vcan; a kernel built without them cannot), then "
                      f"{steps}")
        elif cause.errno == errno.ENODEV:
            reason = f"no CAN interface {channel} (sudo modprobe vcan): {steps}"
    return f"cannot open {what} ({where or 'no interface configured'}): {reason}"


class _OneInterfaceGroup(GeneralPurposeUdpMulticastBus):
    """python-can's UDP multicast socket, bound to one network interface and the group joined on it alone.

    python-can binds on every interface and joins the group on the one the routing table picks for it (the
    default route's: the LAN).  Here the socket is bound to ``device`` (SO_BINDTODEVICE: it receives what
    arrives there and sends there only), sends through it (IP_MULTICAST_IF) and joins the group on it, so
    no datagram -- not even the join's IGMP report -- goes anywhere else; the rest is python-can's (TTL or
    hop limit, several processes on one port, kernel timestamps, sending and receiving).
    """

    def __init__(self, group, port, hop_limit, device):
        self.device = device
        self.failure = None   # why the socket could not be made (python-can reports a general error only)
        try:
            super().__init__(group, port, hop_limit)
        except can.CanInitializationError:
            raise can.CanInitializationError(f"cannot join multicast group {group} on interface "
                                             f"{self.failure}") from None

    def _create_socket(self, address_family):
        sock = socket.socket(address_family, socket.SOCK_DGRAM)
        try:
            index = socket.if_nametoindex(self.device)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_BINDTODEVICE, self.device.encode())
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.timestamp_nanosecond = True
            group = socket.inet_pton(address_family, self.group)
            if address_family == socket.AF_INET:
                interface = group + bytes(4) + struct.pack("@i", index)   # struct ip_mreqn: the interface by index
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, self.hop_limit)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, interface)
                sock.bind(("", self.port))
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, interface)
            else:
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, self.hop_limit)
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, index)
                sock.bind(("", self.port))
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP, group + struct.pack("@I", index))
        except OSError as exc:
            sock.close()
            self.failure = f"{self.device}: {exc.strerror or exc}"
            raise
        return sock


class LoopbackUdpMulticastBus(UdpMulticastBus):
    """python-can's ``udp_multicast`` bus on one network interface (:data:`UDP_MULTICAST_INTERFACE`, loopback).

    As :class:`can.interfaces.udp_multicast.UdpMulticastBus` (its constructor, but the socket's
    :class:`_OneInterfaceGroup`); ``multicast_interface``: the interface's name.
    """

    def __init__(self, channel=UDP_MULTICAST_GROUP, port=43113, hop_limit=1, receive_own_messages=False, fd=True,
                 multicast_interface=UDP_MULTICAST_INTERFACE, **kwargs):
        if receive_own_messages:
            raise can.CanInterfaceNotImplementedError("receiving own messages is not yet implemented")
        can.BusABC.__init__(self, channel, **kwargs)
        self._multicast = _OneInterfaceGroup(channel, port, hop_limit, str(multicast_interface))
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        self.channel_info = f"udp_multicast {channel} on {multicast_interface}"


def _udp_multicast(config):
    """A udp_multicast bus of ``config`` on :data:`UDP_MULTICAST_INTERFACE` (or its ``multicast_interface``)."""
    from can.interfaces.udp_multicast.utils import is_msgpack_installed
    is_msgpack_installed()
    options = {k: v for k, v in config.items() if k != "interface" and v is not None}
    options.setdefault("channel", UDP_MULTICAST_GROUP)
    return LoopbackUdpMulticastBus(**options)


def check_log_path(path):
    """Refuse, before anything runs, a log python-can cannot write at ``path`` (one :class:`UsageError` line;
    :class:`MissingDependency` for MF4 without asammdf)."""
    path = os.fspath(path)
    gz = path.lower().endswith(".gz")
    suffix = os.path.splitext(path[:-3] if gz else path)[1].lower()
    if suffix not in LOG_SUFFIXES:
        raise UsageError(f"{path}: unknown log format {suffix or '(none)'}; use one of {', '.join(LOG_SUFFIXES)}")
    if gz and suffix not in TEXT_LOG_SUFFIXES:
        raise UsageError(f"{path}: python-can cannot write a gzip-compressed {suffix} log; write {suffix} (and "
                         f"compress it afterwards) or a text format ({', '.join(s + '.gz' for s in TEXT_LOG_SUFFIXES)})")
    require_log_package(path, suffix)
    check_output(path)


class BlockBLFWriter(can.BLFWriter):
    """python-can's BLF writer with a classical CAN frame packed as one object in one call.

    python-can builds each ``CAN_MESSAGE`` object from three packs (object header, its v1 time
    header, the frame) and three buffer appends, with its channel and flag look-ups around them, one
    call per frame: a fifth of a lockstep run that logs truth frames. This writer packs the same 48
    bytes with one precompiled struct, takes a node's frames of one send at once
    (:meth:`on_messages_received`) and hands everything else (error and FD frames, extended and remote IDs,
    containers, compression, the header) to python-can, so the file is byte for byte the one
    python-can writes for the same frames (a test compares them). :class:`FlushingLogger` hands it
    the frames of many sends at once.
    """

    #: object header (LOBJ, header size, version 1, object size, CAN_MESSAGE), v1 time header, CAN_MSG
    _OBJECT = struct.Struct("<4sHHLL" "LHHQ" "HBBL8s")
    _HEADER_SIZE = 32   # OBJ_HEADER_BASE + OBJ_HEADER_V1

    def __init__(self, file, **kwargs):
        super().__init__(file, **kwargs)
        self._channels = {None: self.channel}   # msg.channel -> BLF channel, as python-can numbers it

    def on_message_received(self, msg: can.Message) -> None:
        self.on_messages_received((msg,))

    def on_messages_received(self, messages) -> None:
        """Write ``messages`` in their order (the objects python-can would write one by one)."""
        pack, append, channels, size = self._OBJECT.pack, self._buffer.append, self._channels, self._OBJECT.size
        header, limit = self._HEADER_SIZE, self.max_container_size
        start = self.start_timestamp
        for msg in messages:
            if msg.is_error_frame or msg.is_fd or msg.is_extended_id or msg.is_remote_frame:
                super().on_message_received(msg)
                start = self.start_timestamp   # python-can may have set it
                append = self._buffer.append   # python-can may have flushed: a new buffer
                continue
            channel = channels.get(msg.channel)
            if channel is None:
                number = can.util.channel2int(msg.channel)
                channel = channels[msg.channel] = self.channel if number is None else number + 1
            timestamp = msg.timestamp
            if start is None:
                start = self.start_timestamp = int(timestamp * 1000) / 1000   # python-can's millisecond truncation
            append(pack(b"LOBJ", header, 1, size, 1, 2, 0, 0, max(int((timestamp - start) * 1e9), 0),
                        channel, 0 if msg.is_rx else 1, msg.dlc, msg.arbitration_id, bytes(msg.data)))
            self.stop_timestamp = timestamp
            self._buffer_size += size   # 16 data bytes: no padding
            self.object_count += 1
            if self._buffer_size >= limit:
                self._flush()
                append = self._buffer.append   # _flush starts a new buffer


class FlushingLogger(can.Listener):
    """A python-can log writer (chosen by file extension) flushed at least every ``flush_interval`` s.

    It writes the log's partial name and moves the file to ``path`` when it stops (:class:`OutputFile`),
    or removes it if no frame came.
    """

    #: frames handed to the writer at once at most (the sends of about a hundred lockstep cycles)
    BATCH = 2048

    def __init__(self, path, flush_interval=1.0):
        path = os.fspath(path)
        check_log_path(path)
        self.output = OutputFile(path)
        try:
            partial = self.output.partial
            self.writer = BlockBLFWriter(partial) if partial.lower().endswith(".blf") else can.Logger(partial)
        except OSError as exc:
            self.output.discard()
            raise UsageError(f"cannot write {self.output.partial}: {exc.strerror}") from None
        self.path = path
        # the writer's call for the frames of one send at once (BlockBLFWriter), else one call per frame
        self._write = getattr(self.writer, "on_messages_received", None) or self._write_each
        # frames taken but not yet handed to the writer: written in batches (one writer call for up to
        # BATCH frames, not one per send) and always before the log is flushed or closed
        self._pending = []
        self.frames = 0
        self.flush_interval = flush_interval
        self._lock = threading.Lock()   # a Notifier thread and the node's own sends may share a log
        self._next_flush = time.monotonic() + flush_interval
        self._stopped = False

    def on_message_received(self, msg):
        self.on_messages_received((msg,))

    def on_messages_received(self, messages):
        """Write ``messages`` in their order (one lock and one look at the clock for all of them).

        Frames must not change once sent (receivers and log writers share them): they reach the
        writer in batches, each at the latest when the log is flushed (every ``flush_interval`` s)."""
        with self._lock:
            if self._stopped:
                return
            pending = self._pending
            pending.extend(messages)
            self.frames += len(messages)
            now = time.monotonic()
            due = now >= self._next_flush
            if due or len(pending) >= self.BATCH:
                self._write(pending)
                self._pending = []
            if due:
                self._next_flush = now + self.flush_interval
                # BLF: write the frames buffered so far as a container (python-can has no public call for it)
                container = getattr(self.writer, "_flush", None)
                if container is not None:
                    container()
                fh = getattr(self.writer, "file", None)
                if fh is not None and hasattr(fh, "flush"):
                    fh.flush()

    def _write_each(self, messages):
        for msg in messages:
            self.writer.on_message_received(msg)

    def stop(self):
        """Close the log: it replaces the file of its name, or (no frame written) is removed."""
        with self._lock:
            if not self._stopped:
                self._stopped = True
                try:
                    if self._pending:
                        self._write(self._pending)
                        self._pending = []
                    self.writer.stop()
                except BaseException:
                    if self.frames:   # what was written stays readable in the partial file
                        self.output.leave()
                    else:
                        self.output.discard()
                    raise
                if self.frames:
                    self.output.commit()
                else:
                    self.output.discard()


class Tee(can.Listener):
    """Hands every frame to each of ``listeners`` (a log writer and a table of the same frames, say)."""

    def __init__(self, *listeners):
        self.listeners = listeners

    def on_message_received(self, msg):
        for listener in self.listeners:
            listener.on_message_received(msg)


def open_log(path, flush_interval=1.0):
    """The log writer of every command: see :class:`FlushingLogger` and the module's docstring."""
    return FlushingLogger(path, flush_interval)
