"""Running a node as a long-lived process: clean shutdown on SIGINT/SIGTERM, its own log, the usual options."""
from __future__ import annotations

import argparse
import ctypes
import gc
import os
import resource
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


def add_node_arguments(parser):
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep: wait for the peer every cycle (deterministic); realtime: run on the clock")
    parser.add_argument("--truth-channel", metavar="CHANNEL",
                        help="put (or read) the truth frames on this channel of the same interface")
    parser.add_argument("--log", metavar="FILE",
                        help="log every frame this node sends and receives (any python-can format by extension)")


def _priority(text):
    value = int(text)
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"{value}: a SCHED_FIFO priority is 1..99 (0: normal scheduling)")
    return value


def add_priority_argument(parser, who):
    """``--rt-priority N``: the default of ``who`` (:data:`RT_PRIORITY`); a bench's 0 is its nodes' too."""
    nodes = (f"; its plant and TCU take theirs ({RT_PRIORITY['plant']}, {RT_PRIORITY['tcu']}), "
             f"0 turns it off for them too") if who == "bench" else ""
    parser.add_argument("--rt-priority", type=_priority, default=RT_PRIORITY[who], metavar="N",
                        help=f"real time: SCHED_FIFO priority N (1-99) for every thread of this process, and its memory "
                             f"locked; 0: normal scheduling{nodes} (default: %(default)s)")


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


#: SCHED_FIFO priority of each process of a real-time bench (``--rt-priority``): the plant keeps the clock,
#: the hub (in the bench's process, with its recorder) carries every frame between plant and TCU, and the TCU
#: answers; each sleeps in every cycle, so a higher one never keeps a lower one from its work for long
RT_PRIORITY = {"plant": 20, "hub": 18, "bench": 18, "tcu": 15}
#: the kernel's real-time throttling: real-time tasks get at most this many µs of each period
#: (sched_rt_period_us, 1 s), the rest is left to normal tasks; -1 turns it off
RT_RUNTIME = "/proc/sys/kernel/sched_rt_runtime_us"
#: µs of CPU a thread may use under SCHED_FIFO without sleeping (RLIMIT_RTTIME, soft and hard): a node sleeps
#: in every cycle, so a second of it is a node stuck in a busy loop.  The soft limit's SIGXCPU puts the process
#: back to normal scheduling; the hard one (the kernel's SIGKILL) ends a loop in compiled code that no handler reaches
RT_TIME_LIMIT = (1_000_000, 2_000_000)
#: mlockall flags (sys/mman.h): the pages mapped now and later, each locked once it is first touched
#: (the interpreter maps ~700 MB and touches ~200 MB: populating the rest would lock memory no cycle uses)
_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4


def go_realtime(priority, who):
    """SCHED_FIFO at ``priority`` for every thread of this process, and its memory locked; True if taken.

    Call it when the node is ready to cycle (its start-up, the plant kernel's compilation included, ran
    with normal scheduling).  On Linux ``sched_setscheduler`` changes one thread: each thread that exists
    now (a transport's I/O threads, the hub's) is set, and threads started later inherit it.  Memory is
    locked (``mlockall``) so that no page a cycle touches is ever read back from disk.  A thread that runs
    for :data:`RT_TIME_LIMIT` without sleeping (a busy loop) puts the process back to normal scheduling,
    with one line; the kernel's real-time throttling stays as it is.  Where the
    policy is not permitted (no root, no CAP_SYS_NICE, RLIMIT_RTPRIO below ``priority``), or the kernel's
    real-time throttling is off (a node stuck in a busy loop would then keep its CPU from every normal
    task), one line says so and the node runs with normal scheduling; memory that cannot be locked
    (no CAP_IPC_LOCK, RLIMIT_MEMLOCK) is one line too, and the node runs real-time unlocked.
    """
    if priority <= 0:
        return False
    if not os.path.isdir("/proc/self/task"):
        return _normal(who, "SCHED_FIFO needs Linux")
    if _rt_runtime() == -1:
        return _normal(who, f"the kernel's real-time throttling is off ({RT_RUNTIME} = -1), so a node in a busy "
                            f"loop would keep a CPU from every other task")
    param = os.sched_param(priority)
    for tid in sorted(map(int, os.listdir("/proc/self/task"))):
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:   # a thread that ended meanwhile
            continue
        except OSError as exc:   # refused for the first thread already: the process runs as it was
            limit = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
            return _normal(who, f"SCHED_FIFO priority {priority}: {exc.strerror}; it needs root, CAP_SYS_NICE or "
                                f"RLIMIT_RTPRIO >= {priority} (ulimit -r: {_limit(limit)})")
    signal.signal(signal.SIGXCPU, lambda signum, frame: _busy(who, priority))
    resource.setrlimit(resource.RLIMIT_RTTIME, RT_TIME_LIMIT)
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) != 0:
        limit = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
        print(f"{who}: SCHED_FIFO priority {priority}, memory not locked (mlockall: {os.strerror(ctypes.get_errno())}; "
              f"it needs CAP_IPC_LOCK or RLIMIT_MEMLOCK above the process's size, ulimit -l: "
              f"{_limit(limit, 1024)} kB)", file=sys.stderr, flush=True)
    return True


def _busy(who, priority):
    """SIGXCPU: a thread ran RT_TIME_LIMIT under SCHED_FIFO without sleeping; every thread goes back to normal."""
    for tid in map(int, os.listdir("/proc/self/task")):
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:   # a thread that ended meanwhile
            continue
    # os.write: the handler may interrupt a print of the main thread
    os.write(2, f"{who}: a thread ran {RT_TIME_LIMIT[0] / 1e6:g} s under SCHED_FIFO priority {priority} without "
                f"sleeping (a busy loop): back to normal scheduling\n".encode())


def _rt_runtime():
    try:
        with open(RT_RUNTIME) as fh:
            return int(fh.read())
    except (OSError, ValueError):
        return None


def _limit(value, unit=1):
    return "unlimited" if value == resource.RLIM_INFINITY else str(value // unit)


def _normal(who, why):
    print(f"{who}: real-time scheduling not taken ({why}): running with normal scheduling", file=sys.stderr, flush=True)
    return False
