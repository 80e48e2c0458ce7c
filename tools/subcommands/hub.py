"""shiftbench hub: a loopback CAN hub (python-can-remote server over a virtual channel).

Separate processes share one bus through it on machines without SocketCAN:
clients use ``--interface remote --channel ws://127.0.0.1:PORT/``.  Listens on
127.0.0.1 only unless --host says otherwise.
"""
from __future__ import annotations

import logging
import socket
import threading
import time

from can_remote.server import RemoteServer

from ...errors import BusError, UsageError
from ..noderun import StopFlag, add_priority_argument, realtime_priority, settle

DEFAULT_PORT = 54701


def add_arguments(p):
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: %(default)s, loopback only)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="TCP port, 0 for any free one (default: %(default)s)")
    p.add_argument("--virtual-channel", default="shiftbench-hub", help="virtual channel behind the hub")
    add_priority_argument(p)
    p.add_argument("--realtime", action="store_true", help="serve a real-time bench (applies --rt-priority)")


class _NoDelayServer(RemoteServer):
    """The python-can-remote server with Nagle's algorithm off on every client socket.

    A cycle is a burst of small frames; with Nagle on, the kernel holds them
    back until the peer's (delayed, up to 40 ms) ACK, which misses 16 ms cycles.
    """

    def get_request(self):
        sock, address = super().get_request()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return sock, address


def start_hub(host="127.0.0.1", port=0, channel="shiftbench-hub"):
    """A running hub server (in a daemon thread); ``server.server_port`` is the bound port."""
    if not 0 <= port <= 65535:
        raise UsageError(f"--port {port}: a TCP port is 0..65535 (0: any free one)")
    logging.getLogger("can_remote").setLevel(logging.WARNING)
    try:
        server = _NoDelayServer(host, port, interface="virtual", channel=channel, receive_own_messages=False)
    except (OSError, OverflowError) as exc:
        raise BusError(f"cannot listen on {host}:{port}: {getattr(exc, 'strerror', None) or exc}") from None
    thread = threading.Thread(target=server.serve_forever, name="shiftbench-hub", daemon=True)
    thread.start()
    return server


def run(args):
    stop = StopFlag()
    if args.realtime:
        realtime_priority(args.rt_priority, "hub")
    server = start_hub(args.host, args.port, args.virtual_channel)
    settle()
    url = f"ws://{args.host}:{server.server_port}/"
    print(f"hub: listening on {url} (clients: --interface remote --channel {url})", flush=True)
    try:
        while not stop():
            time.sleep(0.2)
    finally:
        server.shutdown()
        server.server_close()
    print("hub: stopped", flush=True)
    return 0
