"""The loopback CAN hub: a python-can-remote server over a python-can virtual channel.

Separate processes share one bus through it on machines without SocketCAN:
clients use ``--interface remote --channel ws://127.0.0.1:PORT/``.  It serves
from a daemon thread of whatever process starts it: the ``hub`` command, or a
``bench`` (which then needs no hub process that could outlive it).
"""
from __future__ import annotations

import logging
import socket
import sys
import threading
import time

from can_remote.server import RemoteServer

from ...errors import BusError, UsageError

__all__ = ["start_hub", "stop_hub", "DEFAULT_PORT"]

DEFAULT_PORT = 54701


class _Sessions(list):
    """python-can-remote's list of client sessions, which shuts down the bus of each session that ends.

    A session's sender thread shuts its virtual bus down when it ends normally,
    but a client that vanishes while a frame is forwarded to it (killed, or
    Ctrl-C'd with the bench) ends that thread with an OSError first.  The bus
    then stays on the hub's channel, queueing every frame for no reader until
    the process ends, when python-can says "VirtualBus was not properly shut
    down".
    """

    def __init__(self):
        super().__init__()
        self._closing = threading.Lock()   # two threads shutting down one VirtualBus race on its channel list

    def remove(self, session):
        self.close(session)   # first: a session off the list has its bus shut down
        super().remove(session)

    def close(self, session, wait=3.0):
        """End ``session``: its sender thread within ``wait`` s, then its bus (idempotent)."""
        session.running = False
        sender = session._send_thread
        if sender.ident is None:   # listed a moment before its handler starts it: the handler ends it
            return
        sender.join(wait)
        if not sender.is_alive():  # the thread is done with the bus: no race with its own shutdown
            with self._closing:
                session.bus.shutdown()


class _NoDelayServer(RemoteServer):
    """The python-can-remote server with Nagle's algorithm off on every client socket.

    A cycle is a burst of small frames; with Nagle on, the kernel holds them
    back until the peer's (delayed, up to 40 ms) ACK, which misses 16 ms cycles.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.clients = _Sessions()

    def get_request(self):
        sock, address = super().get_request()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return sock, address

    def handle_error(self, request, client_address):
        """A client that vanished (killed, its socket reset) ends its session quietly; anything else is printed."""
        if not issubclass(sys.exc_info()[0] or type(None), OSError):
            super().handle_error(request, client_address)

    def shutdown_request(self, request):
        """However a client's handler ended, its session ends with it.

        python-can-remote unlists a session when its handler returns; a handler
        that raised (the client's socket reset while python-can-remote told the
        client why the session ends) left it listed, and its bus open, for ever.
        """
        for session in [s for s in self.clients if s._ws.socket is request]:
            self.clients.remove(session)
        super().shutdown_request(request)


def _quiet_vanished_clients(hook=threading.excepthook):
    """A threading excepthook that drops python-can-remote's traceback for a client that vanished.

    The server forwards frames to each client from a thread of its own that does
    not catch the OSError of a socket whose client was killed (its receiving
    side already notices and ends the session): that thread ending is all there
    is to it, not a traceback on the hub's or the bench's output.
    """
    def quiet(args):
        if issubclass(args.exc_type, OSError) and args.thread is not None \
                and args.thread.name.endswith("(_send_to_client)"):
            return
        hook(args)
    return quiet


def start_hub(host="127.0.0.1", port=0, channel="shiftbench-hub"):
    """A running hub (in a daemon thread); ``server.server_port`` is the bound port, ``url`` its address,
    ``channel`` the python-can virtual channel behind it.

    Stop it with :func:`stop_hub`.
    """
    if not 0 <= port <= 65535:
        raise UsageError(f"--port {port}: a TCP port is 0..65535 (0: any free one)")
    logging.getLogger("can_remote").setLevel(logging.WARNING)
    try:
        server = _NoDelayServer(host, port, interface="virtual", channel=channel, receive_own_messages=False)
    except (OSError, OverflowError) as exc:
        raise BusError(f"cannot listen on {host}:{port}: {getattr(exc, 'strerror', None) or exc}") from None
    server.url = f"ws://{host}:{server.server_port}/"
    server.channel = channel   # the virtual channel: a bus of this process attaches to it without a socket
    if not getattr(threading.excepthook, "shiftbench", False):
        threading.excepthook = _quiet_vanished_clients()
        threading.excepthook.shiftbench = True
    threading.Thread(target=server.serve_forever, name="shiftbench-hub", daemon=True).start()
    return server


def stop_hub(server, wait=2.0):
    """Stop a hub from :func:`start_hub`, and the sessions of clients still connected.

    A process that exits (Ctrl-C) while sessions are open would leave their
    virtual buses to the garbage collector, which python-can reports as "not
    properly shut down"; so each session is told to end, its sender thread is
    waited for (within ``wait`` seconds), and its bus is shut down.
    """
    server.shutdown()
    server.server_close()
    sessions = list(server.clients)
    for session in sessions:
        session.running = False
    deadline = time.monotonic() + wait
    for session in sessions:
        server.clients.close(session, max(0.0, deadline - time.monotonic()))
