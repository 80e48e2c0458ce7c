"""The files a user names: read within bounds, written so that nothing already written is lost.

**Reading** (:func:`open_input`, :func:`read_input`): every file a command reads
because a user named it -- parameter TOML (scenario, calibration, faults, sweep
SPEC), CAN logs (also a replay fault's ``source``), a SecOC key, NN weights, an
adaptation file, a DBC, a python-can configuration -- must be a regular file
(a FIFO, a device or a directory is refused in one line, without waiting on a
FIFO's writer) of at most :data:`LIMITS` bytes for its kind, so that no input
makes a command read without end.

**Writing** (:class:`OutputFile`): an output is written under its *partial
name* (:func:`partial_name`: ``bench.blf`` -> ``bench.partial.blf``, the format's
suffix kept so that every log reader still opens it) and moved to its name only
when complete, so an existing file of that name is never destroyed before its
replacement is whole.  The partial file is locked while it is written
(``flock``: the lock goes with its process, also on ``kill -9``), so a second
writer of the same name is refused instead of interleaving its bytes; a partial
file left with data by a writer that died (what a killed run wrote, readable
as it is) is never overwritten either: the next writer of that name is refused
until the user has moved or removed it.  A name that is a symbolic link is
written through to the link's target; the link stays.
"""
from __future__ import annotations

import os
import stat

from .errors import UsageError

try:
    import fcntl
except ImportError:   # Windows: no flock; outputs keep their partial name and move, without the lock
    fcntl = None
#: open flags where the OS has them: a FIFO's open must not wait for a writer; no descriptor leaks to children
_NONBLOCK, _CLOEXEC = getattr(os, "O_NONBLOCK", 0), getattr(os, "O_CLOEXEC", 0)

__all__ = ["LIMITS", "open_input", "read_input", "check_output", "write_target", "partial_name", "OutputFile",
           "remove_unfinished"]

#: kind of input -> (its largest size in bytes, what it is called in a message)
LIMITS = {
    "toml": (1 << 20, "parameter file"),              # the shipped ones are 0.5-2.5 kB
    "log": (4 << 30, "CAN log"),                      # also a gzip log's decompressed stream
    "key": (64, "SecOC key file"),                    # 32 hex digits and as much white space (or 16 bytes)
    "weights": (16 << 20, "NN weights file"),         # 256 hidden neurons per network: under 1 MB
    "adaptation": (64 << 10, "adaptation file"),      # one shift type's memory: under 1 kB
    "dbc": (16 << 20, "DBC file"),                    # the shipped one is 53 kB
    "config": (1 << 20, "python-can configuration file"),
    "cycle": (16 << 20, "drive cycle file"),          # a 1 Hz WLTC is 35 kB; 10 Hz traces of hours fit
}

_TYPES = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def size_text(n: int) -> str:
    """A size limit as the docs write it: 256 bytes, 64 KiB, 1 MiB, 4 GiB."""
    for unit, shift in (("GiB", 30), ("MiB", 20), ("KiB", 10)):
        if n >= 1 << shift and n % (1 << shift) == 0:
            return f"{n >> shift} {unit}"
    return f"{n} bytes"


def _not_regular(mode) -> str:
    return next((what for test, what in _TYPES if test(mode)), "no regular file")


def open_input(path, kind: str, error=UsageError):
    """``path`` opened for binary reading, if it is a regular file within the size limit of its ``kind``.

    Anything else is ``error`` (a :class:`~shiftbench.errors.ShiftbenchError` class) with one line naming
    the path: missing, not a regular file (said what it is), larger than the limit, unreadable.
    """
    limit, what = LIMITS[kind]
    name = os.fspath(path)
    try:
        fd = os.open(name, os.O_RDONLY | _NONBLOCK | _CLOEXEC)
    except FileNotFoundError:
        raise error(f"{name}: no such {what}") from None
    except OSError as exc:
        raise error(f"{name}: cannot read the {what} ({exc.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{name}: is {_not_regular(st.st_mode)}; a {what} must be a regular file")
        if st.st_size > limit:
            raise error(f"{name}: {st.st_size} bytes, more than a {what} may have ({size_text(limit)})")
        if _NONBLOCK:
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_input(path, kind: str, error=UsageError) -> bytes:
    """The bytes of ``path`` (see :func:`open_input`); never more than the limit of its ``kind``."""
    limit, what = LIMITS[kind]
    with open_input(path, kind, error) as fh:
        data = fh.read(limit + 1)
    if len(data) > limit:   # it grew while read
        raise error(f"{os.fspath(path)}: more than a {what} may have ({size_text(limit)})")
    return data


def write_target(path) -> str:
    """The file a write to ``path`` replaces: the target of a symbolic link (the link stays), else ``path``."""
    path = os.fspath(path)
    return os.path.realpath(path) if os.path.islink(path) else path


def check_output(path):
    """Refuse, before anything runs, an output ``path`` that cannot be written: its folder missing or not
    writable, or ``path`` a directory (one :class:`~shiftbench.errors.UsageError` line)."""
    path = os.fspath(path)
    target = write_target(path)
    folder = os.path.dirname(target) or "."
    if not os.path.isdir(folder):
        raise UsageError(f"{path}: no such directory {folder}")
    if os.path.isdir(target):
        raise UsageError(f"{path}: is a directory")
    if not os.access(folder, os.W_OK):
        raise UsageError(f"{path}: the directory {folder} is not writable")


def partial_name(path) -> str:
    """Where an output is written until it is complete: ``bench.blf`` -> ``bench.partial.blf``,
    ``run.log.gz`` -> ``run.partial.log.gz`` (the format's suffix last, as readers want it)."""
    folder, name = os.path.split(os.fspath(path))
    gz = name[-3:] if name.lower().endswith(".gz") else ""
    stem, suffix = os.path.splitext(name[:len(name) - len(gz)])
    return os.path.join(folder, f"{stem}.partial{suffix}{gz}")


def _locked(partial: str):
    """A descriptor of ``partial`` (created if missing) holding its lock, or None if another process holds it."""
    fd = os.open(partial, os.O_RDWR | os.O_CREAT | _CLOEXEC, 0o666)
    if fcntl is None:
        return fd
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        # a writer that finished between our open and our lock renamed the file we hold away
        if os.stat(partial).st_ino != os.fstat(fd).st_ino:
            raise BlockingIOError
    except (BlockingIOError, FileNotFoundError):
        os.close(fd)
        return None
    return fd


class OutputFile:
    """One output written under its :func:`partial_name`, locked meanwhile, moved to its name when complete.

    Refuses (one :class:`~shiftbench.errors.UsageError` line) a name another process is writing, and one
    whose partial file still holds what an earlier writer that did not finish wrote.  The caller writes
    :attr:`partial`, then calls :meth:`commit` (the output is complete: it replaces ``path``) or
    :meth:`discard` (nothing of it is kept; ``path`` stays as it was) or :meth:`leave` (what was written
    stays in :attr:`partial`, for the user to read).
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        check_output(self.path)
        self.target = write_target(self.path)
        self.partial = partial_name(self.target)
        try:
            fd = _locked(self.partial)
        except OSError as exc:
            raise UsageError(f"cannot write {self.partial}: {exc.strerror}") from None
        if fd is None:
            raise UsageError(f"{self.path}: another run is writing it (to {self.partial}): wait for it to end, "
                             f"or give another name")
        if os.fstat(fd).st_size:
            os.close(fd)
            raise UsageError(f"{self.partial} holds what an earlier run wrote to {self.path} before it was "
                             f"stopped (killed?): read it, then move or remove it")
        if fcntl is None:   # no lock to hold, and a file kept open could not be moved (Windows)
            os.close(fd)
            fd = None
        self._fd = fd

    def commit(self):
        """The output is complete: it replaces the file of its name."""
        try:
            os.replace(self.partial, self.target)
        except OSError as exc:
            raise UsageError(f"cannot move {self.partial} to {self.target} ({exc.strerror}): the output "
                             f"is in {self.partial}") from None
        finally:
            self.leave()

    def discard(self):
        """Nothing of the output is kept (the file of its name stays as it was)."""
        try:
            os.unlink(self.partial)
        except FileNotFoundError:
            pass
        finally:
            self.leave()

    def leave(self):
        """Stop writing: the partial file stays as it is, free for the user to read (and move)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def remove_unfinished(path) -> bool:
    """Remove the partial file an unfinished write to ``path`` left (none writing it now); whether there was one.

    For a command that redoes the work that wrote it (a sweep resuming the runs it had not finished).
    """
    partial = partial_name(write_target(path))
    if not os.path.exists(partial):
        return False
    fd = _locked(partial)
    if fd is None:
        return False
    try:
        os.unlink(partial)
    finally:
        os.close(fd)
    return True
