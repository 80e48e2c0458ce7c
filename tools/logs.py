"""Reading CAN logs of any python-can format into decoded arrays (see :mod:`.decode`).

Formats by extension: ``.blf``, ``.asc``, ``.log`` (candump -L), ``.trc``,
``.csv``, ``.mf4`` (asammdf), each optionally gzip-compressed (``.log.gz``);
``-`` reads candump-format lines from standard input.  A damaged file is read
up to where it breaks: :attr:`Decoded.stopped` says where and why, and a BLF
shorter than its header says, or with fewer objects than it counts, is
reported as truncated.  A file that is not a log of its format at all is a
:class:`~shiftbench.errors.LogError`.

BLF files made of classic CAN_MESSAGE objects (what python-can and most tools
write) are parsed with numpy, container by container, without a python-can
Message per frame; anything else in a BLF falls back to python-can's reader.
"""
from __future__ import annotations

import gzip
import itertools
import os
import sys
import zlib

import can
import numpy as np
from tqdm import tqdm

from ..dbc.spec import Contract
from .canbus import LOG_SUFFIXES, require_log_package
from .decode import FrameTable, decode_frames
from ..errors import LogError

__all__ = ["read_log", "read_frames", "load_dbc", "log_format", "STDIN"]

STDIN = "-"
_PROGRESS_EVERY = 1 << 15   # frames between progress-bar updates
_TEXT = {".asc", ".log", ".csv", ".trc"}


def load_dbc(path):
    """The contract from another DBC file (``--dbc``), or None for the packaged one."""
    if path is None:
        return None
    return Contract.from_file(path)


def log_format(path):
    """(suffix, gzipped) of a log path, e.g. ('.asc', True) for ``run.asc.gz``."""
    path = os.fspath(path)
    gz = path.lower().endswith(".gz")
    suffix = os.path.splitext(path[:-3] if gz else path)[1].lower()
    if suffix not in LOG_SUFFIXES:
        raise LogError(f"{path}: unknown log format {suffix or '(no extension)'}; "
                        f"use one of {', '.join(LOG_SUFFIXES)} (optionally .gz) or - for candump lines on stdin")
    return suffix, gz


def _stdin_reader():
    """candump -L lines on standard input; other content is refused with what it looks like."""
    stream = sys.stdin.buffer if hasattr(sys.stdin, "buffer") else None
    head = stream.peek(64)[:64] if stream is not None and hasattr(stream, "peek") else b""
    looks = None
    if head[:2] == b"\x1f\x8b":
        looks = "gzip-compressed data (decompress it first, e.g. zcat, or give the file name: .log.gz)"
    elif head[:4] == b"LOGG":
        looks = "a BLF file (give the file name: analyze FILE.blf)"
    elif head.lower().startswith((b"date ", b"base ")):
        looks = "an ASC log (give the file name: analyze FILE.asc)"
    elif head.startswith(b";$FILEVERSION") or head.startswith(b";"):
        looks = "a TRC log (give the file name: analyze FILE.trc)"
    if looks is not None:
        raise LogError(f"stdin: expected candump -L lines, got {looks}")
    return can.CanutilsLogReader(sys.stdin)


def _open_reader(path):
    if path == STDIN:
        return _stdin_reader()
    suffix, gz = log_format(path)
    if not os.path.exists(path):
        raise LogError(f"{path}: no such log file")
    if suffix in (".blf", ".mf4") and not gz and os.path.getsize(path) == 0:
        raise LogError(f"{path}: empty file, not a {suffix} log")
    require_log_package(path, suffix)
    reader_type = can.io.player.MESSAGE_READERS[suffix]
    try:
        if gz:
            return reader_type(gzip.open(path, "rt" if suffix in _TEXT else "rb"))
        return reader_type(path)
    except Exception as exc:  # each reader raises its own types on a file that is not its format
        raise LogError(f"{path}: not a readable {suffix} log ({_reason(exc)})") from None


def _reason(exc):
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _blf_truncation(reader, path, frames):
    """Why a BLF file is shorter than its header says, or None (header of a cleanly stopped writer)."""
    size = os.path.getsize(path)
    expected = getattr(reader, "file_size", 0)
    count = getattr(reader, "object_count", 0)
    if expected > size:
        return f"truncated: the BLF header gives {expected} bytes, the file has {size}; read {frames} frames"
    if count and frames < count:
        return f"truncated: the BLF header counts {count} objects, {frames} frames were readable"
    return None


# BLF: an object header (base + v1), then CAN_MSG_STRUCT "<HBBL8s" (python-can's can/io/blf.py)
_BLF_CAN_MESSAGE = np.dtype([("sig", "S4"), ("header_size", "<u2"), ("header_version", "<u2"),
                             ("obj_size", "<u4"), ("obj_type", "<u4"), ("flags", "<u4"), ("client", "<u2"),
                             ("version", "<u2"), ("stamp", "<u8"), ("channel", "<u2"), ("msg_flags", "u1"),
                             ("dlc", "u1"), ("can_id", "<u4"), ("data", "u1", (8,))])
_BLF_CONTAINER = 10
_BLF_TIME_ONE_NANS = 2
_BLF_REMOTE = 0x80


def _read_blf_vectorised(path, progress):
    """(FrameTable, stopped) of a BLF made of CAN_MESSAGE objects only, or None to let python-can read it."""
    with can.BLFReader(path) as reader:   # parses and skips the file header
        fh, start = reader.file, reader.start_timestamp
        chunks = []
        size = os.path.getsize(path)
        with tqdm(total=size, unit="B", unit_scale=True, disable=None if progress is None else not progress,
                  leave=False, file=sys.stderr, desc=os.path.basename(path)) as bar:
            while True:
                head = fh.read(16)
                if len(head) < 16:
                    break
                sig, _, _, obj_size, obj_type = can.io.blf.OBJ_HEADER_BASE_STRUCT.unpack(head)
                if sig != b"LOBJ" or obj_type != _BLF_CONTAINER:
                    return None
                body = fh.read(obj_size - 16)
                fh.read(obj_size % 4)
                method, _ = can.io.blf.LOG_CONTAINER_STRUCT.unpack_from(body)
                payload = body[can.io.blf.LOG_CONTAINER_STRUCT.size:]
                if method == can.io.blf.ZLIB_DEFLATE:
                    payload = zlib.decompressobj().decompress(payload)   # a cut container gives what it holds
                elif method != can.io.blf.NO_COMPRESSION:
                    return None
                chunks.append(payload)
                bar.update(obj_size + obj_size % 4)
    buf = b"".join(chunks)
    n = len(buf) // _BLF_CAN_MESSAGE.itemsize
    rec = np.frombuffer(buf, dtype=_BLF_CAN_MESSAGE, count=n)
    if not (np.all(rec["sig"] == b"LOBJ") and np.all(rec["obj_size"] == _BLF_CAN_MESSAGE.itemsize)
            and np.all(rec["obj_type"] == can.io.blf.CAN_MESSAGE) and np.all(rec["header_version"] == 1)):
        return None
    table = FrameTable()
    remote = (rec["msg_flags"] & _BLF_REMOTE) != 0
    table.skipped = int(remote.sum())
    rec = rec[~remote]
    factor = np.where(rec["flags"] == _BLF_TIME_ONE_NANS, 1e-9, 1e-5)
    table.add_block(rec["can_id"].astype(np.int64), rec["data"], np.minimum(rec["dlc"], 8).astype(np.int64),
                    rec["stamp"] * factor + start)
    stopped = _blf_truncation(reader, path, n)
    if stopped is None and len(buf) % _BLF_CAN_MESSAGE.itemsize:
        stopped = f"truncated: the last BLF object is cut off after {n} frames"
    return table, stopped


def read_frames(path, progress=None) -> tuple[FrameTable, str | None]:
    """The raw frames of a log, and where reading stopped early (None if it did not).

    A log without a single frame (an empty file of a text format, a BLF header
    without objects, text that is no log) is a :class:`LogError`.
    """
    path = path if path == STDIN else os.fspath(path)
    table, stopped = _read(path, progress)
    if table.count + table.skipped == 0 and stopped is None:
        raise LogError(f"{'stdin' if path == STDIN else path}: no CAN frames in it "
                       f"(an empty log, or not a log of its format)")
    return table, stopped


def _read(path, progress):
    reader = _open_reader(path)
    if path != STDIN and log_format(path) == (".blf", False):
        reader.stop()
        fast = _read_blf_vectorised(path, progress)
        if fast is not None:
            return fast
        reader = _open_reader(path)
    table = FrameTable()
    total = getattr(reader, "object_count", None) or None
    bar = tqdm(total=total, unit="frame", unit_scale=True, disable=None if progress is None else not progress,
               leave=False, file=sys.stderr, desc=os.path.basename(path) if path != STDIN else "stdin")
    stopped = None
    try:
        with reader, bar:
            it = iter(reader)
            while True:
                before = table.count
                table.extend(itertools.islice(it, _PROGRESS_EVERY))
                bar.update(table.count - before)
                if table.count - before < _PROGRESS_EVERY:
                    break
    except Exception as exc:  # a truncated or corrupt file: keep what was readable
        if table.count == 0:
            raise LogError(f"{path}: not a readable log ({_reason(exc)})") from None
        stopped = f"stopped after {table.count} frames: {_reason(exc)}"
    if stopped is None and path != STDIN and log_format(path) == (".blf", False):
        stopped = _blf_truncation(reader, path, table.count + table.skipped)
    return table, stopped


def read_log(path, dbc=None, loop_time=None, truth_dt=None, progress=None):
    """Decode the log at ``path`` (format by extension, ``.gz`` too, ``-`` for stdin); returns a :class:`Decoded`.

    ``dbc``: a :class:`shiftbench.dbc.Contract` (see :func:`load_dbc`) or None for the
    packaged contract.  ``loop_time``/``truth_dt``: see :func:`.decode.decode_frames`
    (default: the log's own, from its provenance).  ``progress``: True/False forces
    the progress bar on/off; None shows it on a terminal only.
    """
    table, stopped = read_frames(path, progress)
    decoded = decode_frames(table, dbc, loop_time, truth_dt)
    decoded.stopped = stopped
    return decoded
