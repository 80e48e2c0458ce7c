"""shiftbench hub: a loopback CAN hub (python-can-remote server over a virtual channel).

Separate processes share one bus through it on machines without SocketCAN:
clients use ``--interface remote --channel ws://127.0.0.1:PORT/``.  Listens on
127.0.0.1 only unless --host says otherwise; stops on SIGINT/SIGTERM.
"""
from __future__ import annotations

import time

from ..running.hub import DEFAULT_PORT
from ..running.noderun import StopFlag, add_priority_argument, go_realtime, settle


def add_arguments(p):
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: %(default)s, loopback only)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="TCP port, 0 for any free one (default: %(default)s)")
    p.add_argument("--virtual-channel", default="shiftbench-hub", help="virtual channel behind the hub")
    add_priority_argument(p, "hub")
    p.add_argument("--realtime", action="store_true", help="serve a real-time bench (applies --rt-priority)")


def run(args):
    from ..running.hub import start_hub, stop_hub
    stop = StopFlag()
    server = start_hub(args.host, args.port, args.virtual_channel)
    settle()
    if args.realtime:   # its serving thread too, and the threads it starts for each client inherit it
        go_realtime(args.rt_priority, "hub")
    print(f"hub: listening on {server.url} (clients: --interface remote --channel {server.url})", flush=True)
    try:
        while not stop():
            time.sleep(0.2)
    finally:
        stop_hub(server)
    print("hub: stopped", flush=True)
    return 0
