"""Running a node as a long-lived process: clean shutdown on SIGINT/SIGTERM and the usual options."""
from __future__ import annotations

import signal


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
    parser.add_argument("--loop-time", type=float, default=0.016, help="cycle time, s (default: %(default)s)")
    parser.add_argument("--truth-channel", metavar="CHANNEL",
                        help="put (or read) the truth frames on this channel of the same interface")
