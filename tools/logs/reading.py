"""Reading CAN logs of any python-can format into decoded arrays (see :mod:`.decode`).

Formats by extension: ``.blf``, ``.asc``, ``.log`` (candump -L), ``.trc``,
``.csv``, ``.mf4`` (asammdf), each optionally gzip-compressed (``.log.gz``);
``-`` reads candump-format lines from standard input.  A damaged file is read
up to where it breaks: :attr:`Decoded.stopped` says where and why (a BLF
shorter than its header says, with fewer objects than it counts, with a
header its writer never completed, a container cut off or corrupt; a text log
whose last line has no line end, an ASC log without its closing line, a gzip
stream cut off).  Lines of a text log that are not text or that the format's
reader cannot parse are skipped and counted (:attr:`Decoded.bad_lines`).  A
file that is not a log of its format at all (no frame in it) is a
:class:`~shiftbench.errors.LogError`.

Memory is bounded by what was read: the frames themselves, and the truth table
of at most two rows per truth sample index read (:mod:`.decode`).

BLF files made of classic CAN_MESSAGE objects (what python-can and most tools
write) are parsed with numpy, container by container, without a python-can
Message per frame; anything else in a BLF falls back to python-can's reader.
"""
from __future__ import annotations

import collections
import gzip
import itertools
import logging
import os
import sys
import zlib

import can
import numpy as np
from tqdm import tqdm

from ...dbc.spec import Contract
from ..running.canbus import LOG_SUFFIXES, TEXT_LOG_SUFFIXES, require_log_package
from .decode import FrameTable, decode_frames
from ...errors import LogError
from ...files import LIMITS, open_input, size_text

__all__ = ["read_log", "read_frames", "load_dbc", "log_format", "STDIN"]

STDIN = "-"
_PROGRESS_EVERY = 1 << 15   # frames between progress-bar updates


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
    return can.CanutilsLogReader, _LineFeed(stream if stream is not None else sys.stdin)


def _open_reader(path):
    """A python-can reader of ``path`` (BLF, MF4: the file; text formats: a :class:`_LineFeed` of it).

    The file is a regular one within the limit of a CAN log (:func:`shiftbench.files.open_input`), and a
    gzip log's decompressed stream is held to the same limit (:class:`_Inflated`).
    """
    if path == STDIN:
        return _stdin_reader()
    suffix, gz = log_format(path)
    fh = open_input(path, "log", LogError)
    try:
        if suffix in (".blf", ".mf4") and not gz and os.fstat(fh.fileno()).st_size == 0:
            raise LogError(f"{path}: empty file, not a {suffix} log")
        require_log_package(path, suffix)
    except BaseException:
        fh.close()
        raise
    reader_type = can.io.player.MESSAGE_READERS[suffix]
    try:
        stream = _Inflated(fh) if gz else fh
        if suffix in TEXT_LOG_SUFFIXES:
            return reader_type, _LineFeed(stream)
        if suffix == ".mf4" and not gz:   # asammdf reads the file itself, as it needs (a file object: all of it)
            fh.close()
            stream = path
        return reader_type(stream)
    except Exception as exc:  # each reader raises its own types on a file that is not its format
        fh.close()
        raise LogError(f"{path}: not a readable {suffix} log ({_reason(exc)})") from None


class _Inflated(gzip.GzipFile):
    """A gzip log's decompressed stream, which may not grow past the limit of a CAN log (a small file can
    inflate to any size): past it, reading fails as a damaged file does (what was read is kept)."""

    def __init__(self, fh):
        super().__init__(fileobj=fh, mode="rb")
        self._raw, self._left = fh, LIMITS["log"][0]

    def _count(self, data):
        self._left -= len(data)
        if self._left < 0:
            raise OSError(f"decompressed past {size_text(LIMITS['log'][0])}, the limit of a CAN log")
        return data

    def read(self, size=-1):
        return self._count(super().read(self._left + 1 if size is None or size < 0 else size))

    def read1(self, size=-1):
        return self._count(super().read1(self._left + 1 if size is None or size < 0 else size))

    def readline(self, size=-1):
        return self._count(super().readline(self._left + 1 if size is None or size < 0 else size))

    def close(self):
        super().close()
        self._raw.close()   # GzipFile leaves a file object it was given open


def _reason(exc):
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


class _LineFeed:
    """The lines of a text log, handed to a python-can reader one by one, as its file.

    A line that is not UTF-8 text is skipped and counted in :attr:`bad`; so is a
    line the reader fails on (:func:`_read_text` restarts the reader after it,
    replaying the header, the lines before the first frame).  Where the file
    itself cannot be read further (a gzip stream cut off) is kept in
    :attr:`error`; :attr:`cut` says the last line has no line end.
    """

    HEADER_LINES = 1000   # a header longer than this is not a header: it is not kept for a replay
    MAX_LINE = 1 << 16    # bytes: a longer line is no frame line of any format (it is skipped, read in pieces)

    def __init__(self, fh):
        self._fh = fh
        self._replay = collections.deque()
        self.read = 0          # lines read from the file
        self.bad = 0           # lines skipped
        self.first_bad = None  # line number of the first of them
        self.cut = False
        self.error = None
        self.last_text = ""    # the last line that is not blank
        self.kept = []         # new lines handed out while ``keep`` (the header, until the first frame)
        self.keep = True

    def __iter__(self):
        return self

    def __next__(self):
        if self._replay:
            return self._replay.popleft()
        while True:
            try:
                raw = self._fh.readline(self.MAX_LINE + 1)
                long = len(raw) > self.MAX_LINE
                while long and raw and not raw.endswith(b"\n" if isinstance(raw, bytes) else "\n"):
                    raw = self._fh.readline(self.MAX_LINE)   # the rest of an endless line, never held whole
            except (OSError, EOFError, zlib.error) as exc:   # gzip data cut off or corrupt, or inflating too far
                self.error = _reason(exc)
                raise StopIteration from None
            if not raw and not long:
                raise StopIteration
            self.read += 1
            self.cut = not raw.endswith(b"\n" if isinstance(raw, bytes) else "\n")
            if long:
                self.skip()
                continue
            try:
                line = raw.decode("utf-8") if isinstance(raw, bytes) else raw   # stdin may be a text stream
            except UnicodeDecodeError:
                self.skip()
                continue
            if line.strip():
                self.last_text = line.strip()
            if self.keep and len(self.kept) < self.HEADER_LINES:
                self.kept.append(line)
            return line

    def skip(self):
        """Count the current line as bad."""
        self.bad += 1
        if self.first_bad is None:
            self.first_bad = self.read

    def replay(self, lines):
        self._replay.extend(lines)

    def readline(self):
        return next(self, "")

    def close(self):
        self._fh.close()


def _read_text(reader_type, feed, table, bar):
    """Frames of a text log into ``table``: a line the reader fails on is skipped and the reader restarted."""
    header = None     # the lines before the first frame, replayed to a restarted reader
    while True:
        before = feed.read
        try:
            it = iter(reader_type(feed))
            if header is None:
                first = next(it, None)
                if first is None:
                    return
                header = feed.kept[:-1]   # the last line kept is the first frame's
                feed.keep = False
                table.add(first)
            while True:
                n = table.count
                table.extend(itertools.islice(it, _PROGRESS_EVERY))
                bar.update(table.count - n)
                if table.count - n < _PROGRESS_EVERY:
                    return
        except Exception:  # a line the reader cannot parse: skip it, go on with the next
            if feed.read == before and not feed._replay:
                return     # the reader fails without reading on (e.g. on a header it cannot use)
            feed.skip()
            if header is None:
                del feed.kept[-1:]   # not a header line
                feed.replay(feed.kept)
            else:
                feed.replay(header)


def _text_damage(feed, suffix, frames):
    """Why a text log is damaged (cut off, unreadable further, lines skipped), or None."""
    if feed.error is not None:
        return f"truncated: reading stopped after {frames} frames ({feed.error})"
    if feed.cut:
        return f"truncated: the last line is cut off (no line end) after {frames} frames"
    if (suffix == ".asc" and any(line.lower().startswith("begin triggerblock") for line in map(str.strip, feed.kept))
            and not feed.last_text.lower().startswith("end triggerblock")):
        return f"truncated: no 'End TriggerBlock' line after {frames} frames (the writer did not finish)"
    return None


def _blf_truncation(reader, path, frames):
    """Why a BLF file is not what its header says, or None (the header of a cleanly stopped writer)."""
    size = os.path.getsize(path)
    expected = getattr(reader, "file_size", 0)
    count = getattr(reader, "object_count", 0)
    if expected > size:
        return f"truncated: the BLF header gives {expected} bytes, the file has {size}; read {frames} frames"
    if expected < size and not count:
        # python-can writes the real size and count when it stops: a writer that was killed never did
        return (f"truncated: the BLF header was never completed (the writer did not stop: killed?); "
                f"read {frames} frames")
    if count and frames < count:
        return f"truncated: the BLF header counts {count} objects, {frames} frames were readable"
    if not frames and not count:
        return "truncated: the BLF file holds its header only (a writer killed before its first container)"
    return None


# BLF: an object header (base + v1), then CAN_MSG_STRUCT "<HBBL8s" (python-can's can/io/blf.py)
_BLF_CAN_MESSAGE = np.dtype([("sig", "S4"), ("header_size", "<u2"), ("header_version", "<u2"),
                             ("obj_size", "<u4"), ("obj_type", "<u4"), ("flags", "<u4"), ("client", "<u2"),
                             ("version", "<u2"), ("stamp", "<u8"), ("channel", "<u2"), ("msg_flags", "u1"),
                             ("dlc", "u1"), ("can_id", "<u4"), ("data", "u1", (8,))])
_BLF_CONTAINER = 10
_BLF_TIME_ONE_NANS = 2
_BLF_REMOTE = 0x80
_BLF_OBJ_HEADER = can.io.blf.OBJ_HEADER_BASE_STRUCT.size
_BLF_CONTAINER_HEADER = _BLF_OBJ_HEADER + can.io.blf.LOG_CONTAINER_STRUCT.size


def _blf_containers(fh, bar):
    """(payloads, damage) of the containers of a BLF file after its header; None if it holds other objects.

    Reading stops at the first container that is cut off (what it holds is kept)
    or corrupt (an object size smaller than a container header, data that does
    not inflate); ``damage`` says where, or is None.
    """
    chunks = []
    while True:
        at = fh.tell()
        head = fh.read(_BLF_OBJ_HEADER)
        if not head:
            return chunks, None
        if len(head) < _BLF_OBJ_HEADER:
            return chunks, f"truncated: the file ends inside a BLF object header at byte {at}"
        sig, _, _, obj_size, obj_type = can.io.blf.OBJ_HEADER_BASE_STRUCT.unpack(head)
        if sig != b"LOBJ":
            return chunks, f"corrupt: no BLF object signature at byte {at}"
        if obj_type != _BLF_CONTAINER:
            return None
        if obj_size < _BLF_CONTAINER_HEADER:
            return chunks, f"corrupt: a BLF container of {obj_size} bytes at byte {at}"
        body = fh.read(obj_size - _BLF_OBJ_HEADER)
        fh.read(obj_size % 4)
        if len(body) < can.io.blf.LOG_CONTAINER_STRUCT.size:
            return chunks, f"truncated: the file ends inside the BLF container at byte {at}"
        method, _ = can.io.blf.LOG_CONTAINER_STRUCT.unpack_from(body)
        payload = body[can.io.blf.LOG_CONTAINER_STRUCT.size:]
        if method == can.io.blf.ZLIB_DEFLATE:
            try:
                payload = zlib.decompressobj().decompress(payload)   # a cut container gives what it holds
            except zlib.error as exc:
                return chunks, f"corrupt: the BLF container at byte {at} does not inflate ({exc})"
        elif method != can.io.blf.NO_COMPRESSION:
            return None
        chunks.append(payload)
        bar.update(obj_size + obj_size % 4)
        if len(body) < obj_size - _BLF_OBJ_HEADER:
            return chunks, f"truncated: the file ends inside the BLF container at byte {at}"


def _read_blf_vectorised(path, progress):
    """(FrameTable, stopped) of a BLF made of CAN_MESSAGE objects only, or None to let python-can read it."""
    try:
        reader = can.BLFReader(path)   # parses and skips the file header
    except Exception as exc:  # BLFParseError, struct.error on a short header
        raise LogError(f"{path}: not a readable .blf log ({_reason(exc)})") from None
    with reader, tqdm(total=os.path.getsize(path), unit="B", unit_scale=True, leave=False, file=sys.stderr,
                      disable=None if progress is None else not progress, desc=os.path.basename(path)) as bar:
        found = _blf_containers(reader.file, bar)
    if found is None:
        return None
    chunks, damage = found
    buf = b"".join(chunks)
    n = len(buf) // _BLF_CAN_MESSAGE.itemsize
    rec = np.frombuffer(buf, dtype=_BLF_CAN_MESSAGE, count=n)
    if not (np.all(rec["sig"] == b"LOBJ") and np.all(rec["obj_size"] == _BLF_CAN_MESSAGE.itemsize)
            and np.all(rec["obj_type"] == can.io.blf.CAN_MESSAGE) and np.all(rec["header_version"] == 1)):
        if damage is None:
            return None
        # damaged and not CAN_MESSAGE objects only: keep the leading run of them
        ok = ((rec["sig"] == b"LOBJ") & (rec["obj_size"] == _BLF_CAN_MESSAGE.itemsize)
              & (rec["obj_type"] == can.io.blf.CAN_MESSAGE) & (rec["header_version"] == 1))
        n = int(np.argmin(ok))
        rec = rec[:n]
    table = FrameTable()
    remote = (rec["msg_flags"] & _BLF_REMOTE) != 0
    table.skipped = int(remote.sum())
    rec = rec[~remote]
    factor = np.where(rec["flags"] == _BLF_TIME_ONE_NANS, 1e-9, 1e-5)
    table.add_block(rec["can_id"].astype(np.int64), rec["data"], np.minimum(rec["dlc"], 8).astype(np.int64),
                    rec["stamp"] * factor + reader.start_timestamp)
    if damage is None and len(buf) % _BLF_CAN_MESSAGE.itemsize:
        damage = f"truncated: the last BLF object is cut off after {n} frames"
    if damage is not None:
        return table, f"{damage}; read {n} frames"
    return table, _blf_truncation(reader, path, n)


def read_frames(path, progress=None) -> tuple[FrameTable, str | None, int]:
    """The raw frames of a log, where reading stopped early (None if it did not), and the lines skipped.

    A log without a single frame (an empty file, a text file without one frame
    line, random bytes) is a :class:`LogError`; a BLF that holds only its header
    is a truncated log (the header of a writer killed before its first container).
    """
    path = path if path == STDIN else os.fspath(path)
    table, stopped, bad = _read(path, progress)
    if table.count + table.skipped == 0 and stopped is None:
        raise LogError(f"{'stdin' if path == STDIN else path}: no CAN frames in it "
                       f"(an empty log, or not a log of its format)")
    return table, stopped, bad


def _read(path, progress):
    """(table, stopped, bad lines) of any log."""
    opened = _open_reader(path)
    suffix = ".log" if path == STDIN else log_format(path)[0]
    name = "stdin" if path == STDIN else path
    if suffix == ".blf" and not log_format(path)[1]:
        opened.stop()
        fast = _read_blf_vectorised(path, progress)
        if fast is not None:
            return (*fast, 0)
        opened = _open_reader(path)
    table = FrameTable()
    bar = tqdm(unit="frame", unit_scale=True, disable=None if progress is None else not progress,
               leave=False, file=sys.stderr, desc=os.path.basename(name))
    if isinstance(opened, tuple):
        reader_type, feed = opened
        # python-can's text readers log each line they cannot parse; those lines are counted here instead
        quiet = logging.getLogger("can.io")
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)
        with bar:
            try:
                _read_text(reader_type, feed, table, bar)
            finally:
                feed.close()
                quiet.setLevel(level)
        if not table.count and not table.skipped:
            return table, None, feed.bad    # no frame line at all: not a log of this format
        return table, _text_damage(feed, suffix, table.count), feed.bad
    stopped = None
    try:
        with opened, bar:
            it = iter(opened)
            while True:
                before = table.count
                table.extend(itertools.islice(it, _PROGRESS_EVERY))
                bar.update(table.count - before)
                if table.count - before < _PROGRESS_EVERY:
                    break
    except Exception as exc:  # a truncated or corrupt file: keep what was readable
        if table.count == 0:
            raise LogError(f"{name}: not a readable log ({_reason(exc)})") from None
        stopped = f"stopped after {table.count} frames: {_reason(exc)}"
    if stopped is None and suffix == ".blf" and not log_format(path)[1]:
        stopped = _blf_truncation(opened, path, table.count + table.skipped)
    return table, stopped, 0


def read_log(path, dbc=None, loop_time=None, truth_dt=None, progress=None, secoc_key=None):
    """Decode the log at ``path`` (format by extension, ``.gz`` too, ``-`` for stdin); returns a :class:`Decoded`.

    ``dbc``: a :class:`shiftbench.dbc.Contract` (see :func:`load_dbc`) or None for the
    packaged contract.  ``loop_time``/``truth_dt``: see :func:`.decode.decode_frames`
    (default: the log's own, from its provenance).  ``progress``: True/False forces
    the progress bar on/off; None shows it on a terminal only.  ``secoc_key``: verify
    the MACs of SecOC-secured frames.
    """
    table, stopped, bad = read_frames(path, progress)
    decoded = decode_frames(table, dbc, loop_time, truth_dt, secoc_key=secoc_key)
    decoded.stopped = stopped
    decoded.bad_lines = bad
    return decoded
