"""Reading CAN logs of any python-can format into decoded arrays (see :mod:`.decode`)."""
from __future__ import annotations

import os

import can

from .decode import FrameTable, decode_frames
from .errors import UserError

__all__ = ["read_log"]


def read_log(path, dbc=None, loop_time=0.016, truth_dt=0.004):
    """Decode the log at ``path`` (format by extension, ``.gz`` too); returns a :class:`Decoded`."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise UserError(f"{path}: no such log file")
    table = FrameTable()
    try:
        reader = can.LogReader(path)
    except ValueError as exc:
        raise UserError(f"{path}: {exc}") from None
    stopped = None
    with reader:
        try:
            for msg in reader:
                table.add(msg)
        except Exception as exc:  # a truncated or corrupt file: keep what was readable
            stopped = f"stopped after {table.count} frames: {type(exc).__name__}: {exc}".strip()
    decoded = decode_frames(table, dbc, loop_time, truth_dt)
    decoded.stopped = stopped
    return decoded
