"""Child processes of the bench runner: started with this Python, output collected line by line.

A child never outlives its parent: on Linux it asks the kernel (``prctl``
``PR_SET_PDEATHSIG``) for SIGTERM when the process that started it dies, even by
SIGKILL, and stops cleanly on it (a node writes its summary and closes its log).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

from ...errors import PeerLost

PARENT_ENV = "SHIFTBENCH_PARENT_PID"   # set for a child: the pid it must not outlive
_PR_SET_PDEATHSIG = 1


def die_with_parent():
    """In a child started by :class:`Child`: SIGTERM to this process when its parent dies (Linux).

    The parent may have died before this runs (the signal would then never come):
    the parent pid the child was started with is checked after the request.
    """
    parent = os.environ.pop(PARENT_ENV, None)
    if parent is None or not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != int(parent):
        os.kill(os.getpid(), signal.SIGTERM)


class Child:
    """``shiftbench ARGS...`` as a subprocess whose stdout+stderr lines are kept and can be waited for."""

    def __init__(self, name, args):
        self.name = name
        self.lines = []
        self._queue = queue.Queue()
        self.proc = subprocess.Popen([sys.executable, "-m", "shiftbench.tools.cli", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     env={**os.environ, PARENT_ENV: str(os.getpid())})
        self.exited_at = None      # monotonic time the exit was first seen (poll), None while running
        self.stopped = False       # stopped by us (stop()), not on its own
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            self._queue.put(line)
        self._queue.put(None)

    def wait_for(self, pattern, timeout):
        """The first match of ``pattern`` in a new output line; PeerLost on exit or timeout."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._queue.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                raise PeerLost(f"{self.name} did not start within {timeout:g} s") from None
            if line is None:
                tail = "; ".join(self.lines[-3:])
                raise PeerLost(f"{self.name} exited with code {self.proc.wait()}: {tail}")
            match = re.search(pattern, line)
            if match:
                return match

    def poll(self):
        """The exit code if the child has exited (noting when it was first seen), else None."""
        code = self.proc.poll()
        if code is not None and self.exited_at is None:
            self.exited_at = time.monotonic()
        return code

    def fate(self) -> str:
        """How the child ended, for the bench's report: its exit code, or the signal that killed it."""
        code = self.proc.returncode
        if code is None:
            return "still running"
        if code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = f"signal {-code}"
            return f"killed by {name}" + (" (stopped by the bench)" if self.stopped else "")
        return f"exited with code {code}" + (" (stopped by the bench)" if self.stopped else "")

    def stop(self, timeout=5.0):
        """SIGTERM (a clean stop with a summary), then SIGKILL after ``timeout``; the exit code."""
        if self.poll() is None:
            self.stopped = True
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        code = self.proc.wait()
        self._reader.join(2.0)
        return code

    def last(self, prefix):
        return next((line for line in reversed(self.lines) if line.startswith(prefix)), None)
