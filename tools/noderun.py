"""Running a node as a long-lived process: clean shutdown on SIGINT/SIGTERM, its own log, the usual options."""
from __future__ import annotations

import gc
import os
import signal
import sys


class StopFlag:
    """Set by SIGINT or SIGTERM; nodes poll it between cycles so they stop cleanly and report."""

    def __init__(self):
        self.signal = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._set)

    def _set(self, signum, frame):
        self.signal = signum

    def __call__(self):
        return self.signal is not None


def node_process(args, who):
    """Set up a node process: the stop flag, and real-time scheduling in real-time mode."""
    stop = StopFlag()
    if args.mode == "realtime":
        realtime_priority(args.rt_priority, who)
    return stop


def add_node_arguments(parser):
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep: wait for the peer every cycle (deterministic); realtime: run on the clock")
    parser.add_argument("--truth-channel", metavar="CHANNEL",
                        help="put (or read) the truth frames on this channel of the same interface")
    parser.add_argument("--log", metavar="FILE",
                        help="log every frame this node sends and receives (any python-can format by extension)")


def add_priority_argument(parser):
    parser.add_argument("--rt-priority", type=int, default=10, metavar="N",
                        help="realtime mode: run with SCHED_FIFO priority N (0: normal scheduling; default: %(default)s)")


def add_reconnect_argument(parser):
    parser.add_argument("--reconnect", type=float, default=5.0, metavar="SECONDS",
                        help="realtime: when the transport fails (a hub stopped), try to reopen it for this long "
                             "before giving up with exit code 3 (lockstep gives up at once; default: %(default)s)")


def settle():
    """Move everything allocated so far out of the garbage collector's view (``gc.freeze``).

    A full collection walks every object of the loaded libraries (numba, scipy,
    cantools: ~10^6 objects), a pause of tens of ms in the middle of a cycle; what
    a node allocates per cycle is short-lived and stays collectable.  Also shortens
    the interpreter's thread switch interval from 5 ms.
    """
    gc.collect()
    gc.freeze()
    # threads that wake for I/O (the hub has two per client) wait for the GIL at most this long
    sys.setswitchinterval(0.0005)


def realtime_priority(priority, who):
    """SCHED_FIFO at ``priority`` for this process (and threads it starts later), if permitted.

    On a loaded machine the normal scheduler wakes a process several ms late now
    and then, enough to miss a 16 ms cycle; a real-time bench runs its nodes with
    a real-time policy.  Without the permission (CAP_SYS_NICE) the node warns and
    runs with normal scheduling.
    """
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (PermissionError, OSError) as exc:
        print(f"{who}: real-time scheduling not available ({exc.strerror}); cycle jitter may be higher",
              file=sys.stderr, flush=True)
        return False
