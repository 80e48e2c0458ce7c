"""Child processes of the bench runner: started with this Python, output collected line by line."""
from __future__ import annotations

import queue
import re
import signal
import subprocess
import sys
import threading
import time

from ..errors import PeerLost


class Child:
    """``shiftbench ARGS...`` as a subprocess whose stdout+stderr lines are kept and can be waited for."""

    def __init__(self, name, args):
        self.name = name
        self.lines = []
        self._queue = queue.Queue()
        self.proc = subprocess.Popen([sys.executable, "-m", "shiftbench.tools.cli", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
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

    def stop(self, timeout=5.0):
        """SIGTERM (a clean stop with a summary), then SIGKILL after ``timeout``; the exit code."""
        if self.proc.poll() is None:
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
