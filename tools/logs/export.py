"""Decoded signals of a log to a file other tools open: MF4 (asammdf), CSV or Parquet (pyarrow).

Columns are named ``Message.Signal``.  Time is the simulated time rebuilt from
the frame counters (``_t`` of each decoded message, see :mod:`.decode`).
CSV and Parquet hold one wide table on the union of all frame times (truth
samples every 4 ms, plant and TCU frames every 16 ms, which fall on the same
grid), NaN where a message has no frame at that instant; MF4 keeps one channel
group per message with its own time base.  Messages without a counter to give
them a time (``BenchShiftRequest``) are left out and named in the summary.
"""
from __future__ import annotations

import os

import numpy as np

from ...errors import LogError, MissingDependency, UsageError
from ...files import OutputFile

__all__ = ["export", "wide_table", "FORMATS"]

FORMATS = ("mf4", "csv", "parquet")


def _timed(decoded):
    timed = {name: cols for name, cols in decoded.messages.items() if "_t" in cols}
    untimed = sorted(set(decoded.messages) - set(timed))
    return timed, untimed


def _signals(cols):
    return [k for k in cols if not k.startswith("_")]


def wide_table(decoded, resolution=1e-6):
    """(t, {"Message.Signal": column}) on the union of all frame times; a later frame at one instant wins."""
    timed, _ = _timed(decoded)
    if not timed:
        return np.zeros(0), {}
    ticks = {name: np.rint(cols["_t"] / resolution).astype(np.int64) for name, cols in timed.items()}
    grid, first = np.unique(np.concatenate(list(ticks.values())), return_index=True)
    times = np.concatenate([cols["_t"] for cols in timed.values()])[first]   # the decoded times, not rounded ones
    table = {}
    for name, cols in timed.items():
        rows = np.searchsorted(grid, ticks[name])
        for sig in _signals(cols):
            column = np.full(grid.size, np.nan)
            column[rows] = cols[sig]
            table[f"{name}.{sig}"] = column
    return times, table


def _units(dbc_messages):
    return {f"{m.name}.{s.name}": (s.unit or "") for m in dbc_messages for s in m.signals}


def export(decoded, path, fmt=None, dbc=None):
    """Write the decoded signals to ``path`` as ``fmt`` (default: from the extension); returns a summary line."""
    from ...dbc import contract
    path = os.fspath(path)
    fmt = (fmt or os.path.splitext(path)[1].lstrip(".")).lower()
    if fmt not in FORMATS:
        raise UsageError(f"{path}: export format {fmt or '(none)'} unknown; use one of {', '.join(FORMATS)}")
    timed, untimed = _timed(decoded)
    if not timed:
        raise LogError("nothing to export: the log has no decodable frames of the DBC")
    units = _units((dbc or contract()).db.messages)
    out = OutputFile(path)   # written under its partial name: a file of that name is replaced only when complete
    try:
        if fmt == "mf4":
            n = _write_mf4(timed, out.partial, units)
        else:
            t, table = wide_table(decoded)
            n = len(table)
            if fmt == "csv":
                _write_csv(t, table, out.partial)
            else:
                _write_parquet(t, table, out.partial)
    except OSError as exc:
        out.discard()
        raise UsageError(f"cannot write {path}: {exc.strerror or exc}") from None
    except BaseException:
        out.discard()
        raise
    out.commit()
    line = f"{path}: {n} signals of {len(timed)} messages ({fmt})"
    if untimed:
        line += f"; left out (no counter for simulated time): {', '.join(untimed)}"
    return line


def _write_csv(t, table, path):
    names = ["t"] + list(table)
    data = np.column_stack([t] + list(table.values()))
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")   # round-trips every float64


def _write_parquet(t, table, path):
    import pyarrow as pa
    import pyarrow.parquet as pq
    pq.write_table(pa.table({"t": t, **table}), path)


def _write_mf4(timed, path, units):
    try:
        from asammdf import MDF, Signal
    except ImportError:
        raise MissingDependency("MF4 export needs asammdf: pip install 'shiftbench[mf4]'") from None
    mdf = MDF(version="4.10")
    n = 0
    for name, cols in timed.items():
        t = cols["_t"]
        signals = [Signal(np.asarray(cols[s], dtype=np.float64), t, name=f"{name}.{s}",
                          unit=units.get(f"{name}.{s}", "")) for s in _signals(cols)]
        mdf.append(signals, comment=name)
        n += len(signals)
    mdf.save(path, overwrite=True)
    mdf.close()
    return n
