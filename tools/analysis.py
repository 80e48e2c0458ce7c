"""Shifts and health of decoded logs: what ``analyze``, ``figures`` and ``demo`` report.

Exit codes of the log commands (documented in the README):
0 at least one complete shift (incomplete ones are reported with their
reason); 1 no complete shift in any log (reported as such, not as numbers); 2 the input is not a log (unreadable, unknown format, usage);
3 a log is truncated or corrupt (what was readable is analysed and reported).
"""
from __future__ import annotations

import math

from ..tcu.calibration import Calibration
from .metrics import METRIC_NAMES, log_shifts

__all__ = ["shift_rows", "exit_code", "EXIT_OK", "EXIT_NO_SHIFT", "EXIT_DAMAGED", "ROW_KEYS"]

EXIT_OK, EXIT_NO_SHIFT, EXIT_DAMAGED = 0, 1, 3
#: columns of one shift row: the log, the shift's number in it, complete/reason, then the metrics
ROW_KEYS = ("log", "shift", "complete", "reason") + METRIC_NAMES


def shift_rows(decoded, log_name, calibration: Calibration | None = None):
    """One dict per shift found in a decoded log (keys :data:`ROW_KEYS`; metrics absent if incomplete).

    A log without truth frames or without any shift start gives one row with
    ``complete`` False and the reason, so that every log appears in a comparison.
    """
    cal = calibration or Calibration()
    if decoded.truth is None:
        why = "no shift found: the log has no truth frames" if decoded.frames else "no shift found: the log is empty"
        return [{"log": log_name, "shift": None, "complete": False, "reason": why}]
    shifts = log_shifts(decoded.truth, decoded.tcu, cal.R_1, cal.R_2)
    if not shifts:
        return [{"log": log_name, "shift": None, "complete": False, "reason": "no shift found in the log"}]
    rows = []
    for i, m in enumerate(shifts, 1):
        row = {"log": log_name, "shift": i, "complete": m["complete"], "reason": m.get("reason")}
        row.update({k: _clean(m[k]) for k in METRIC_NAMES if k in m})
        rows.append(row)
    return rows


def _clean(x):
    """JSON has no NaN: a window without samples is None."""
    return None if isinstance(x, float) and math.isnan(x) else x


def exit_code(rows, decoded_logs):
    if any(d.stopped for d in decoded_logs):
        return EXIT_DAMAGED
    return EXIT_OK if any(r["complete"] for r in rows) else EXIT_NO_SHIFT
