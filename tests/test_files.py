"""Issue 20, bad input that still got through: files read without bound, logs lost to an error found after
they were opened, and two runs writing one log.

Every file a user names is read through one bounded reader (shiftbench.files): regular files only, a size
limit per kind; every log is written under its partial name, locked, and moved to its name when complete.
"""
import gzip
import json
import os
import pathlib
import subprocess
import sys
import time

import pytest
from conftest import cli_in_a_fresh_interpreter

from shiftbench import files
from shiftbench.errors import UsageError
from shiftbench.files import LIMITS, partial_name
from shiftbench.tools.cli import main
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.running.canbus import open_log
from shiftbench.tools.running.scenario import Scenario
from shiftbench.tools.running.simulation import simulate

CLI = [sys.executable, "-m", "shiftbench.tools.cli"]
SHORT = ["--duration", "1.0", "--t-shift", "0.3"]   # the shortest run that may shift: it runs and ends before a lock
#: what one line on stderr says each kind of special file is
SAYS = {"fifo": "is a FIFO", "device": "is a character device", "directory": "is a directory"}


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A real log of a short run: the bytes an earlier run left under a log's name."""
    path = tmp_path_factory.mktemp("good") / "good.blf"
    simulate(Scenario(duration=0.6, t_shift=0.3), log=path)
    return path.read_bytes()


def special(kind, path):
    """A file of ``kind`` at ``path``: a FIFO nobody writes, /dev/zero (by a link, for the name), a directory."""
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "device":
        os.symlink("/dev/zero", path)
    else:
        path.mkdir()
    return str(path)


def replay_faults(tmp_path, source):
    path = tmp_path / "replay.toml"
    path.write_text(f'[faults.again]\nkind = "replay"\nmessage = "TcuPressureCmd"\nsource = "{source}"\n')
    return str(path)


# ------------------------------------------------------------------------------ bounded reading
def _inputs(tmp_path, kind, log):
    """Every option that names a file a command reads, given a special file of ``kind``."""
    s = lambda name: special(kind, tmp_path / name)
    run = ["--log", log]
    return {
        "scenario": ["simulate", "--scenario", s("s.toml"), *run],
        "calibration": ["simulate", "--calibration", s("c.toml"), *run],
        "faults": ["simulate", "--faults", s("f.toml"), *run],
        "replay source": ["simulate", "--faults", replay_faults(tmp_path, s("source.blf")), *run],
        "nn weights": ["simulate", "--quality", "torque", "--estimator", "nn", "--nn-weights", s("w.npz"), *run],
        "secoc key": ["simulate", "--secoc", "on", "--secoc-key", s("k.key"), *run],
        "adaptation": ["series", "--adapt", "--adaptation", s("a.json"), "--figure", "", *run],
        "sweep spec": ["sweep", s("sw.toml"), "--workers", "0", "--out", str(tmp_path / "sw")],
        "text log": ["analyze", s("x.log")],
        "gzip log": ["export", s("x.log.gz"), "--to", "csv", "--out", str(tmp_path / "x.csv")],
        "blf log": ["plot", s("x.blf"), "--signals", "a_v", "--out", str(tmp_path / "x.png")],
        "dbc": ["analyze", "--dbc", s("d.dbc"), s("y.log")],
        "can config": ["bench", "--can-config", s("can.ini"), *run],
    }


@pytest.mark.parametrize("kind", list(SAYS))
def test_a_special_file_named_as_any_input_is_refused_in_one_line_without_reading_it(tmp_path, kind):
    """A FIFO (its open used to wait for a writer), /dev/zero (read until MemoryError, 2.3-3.2 GB) or a
    directory, as every input: exit 2, one line saying what the file is, nothing written.  The commands run
    with their address space limited to 512 MiB over what their imports take: a read without end fails."""
    log = str(tmp_path / "never.blf")
    cases = _inputs(tmp_path, kind, log)
    limit = ("import resource\nimport shiftbench.tools.running.simulation, shiftbench.tools.logs.reading\n"
             "size = next(int(l.split()[1]) * 1024 for l in open('/proc/self/status') if l.startswith('VmSize'))\n"
             "resource.setrlimit(resource.RLIMIT_AS, (size + (512 << 20), size + (512 << 20)))\n")
    for (what, argv), (code, out, err) in zip(cases.items(), cli_in_a_fresh_interpreter(list(cases.values()), limit)):
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and SAYS[kind] in lines[0], (what, code, err)
    assert not os.path.exists(log) and not os.path.exists(partial_name(log))


def _oversized(path, size):
    """A sparse file of ``size`` bytes: a size check must refuse it without reading it."""
    with open(path, "wb") as fh:
        fh.truncate(size)
    return str(path)


@pytest.mark.parametrize("kind, argv", [
    ("toml", lambda f: ["simulate", "--scenario", f("s.toml"), "--log", f("never.blf", 0)]),
    ("log", lambda f: ["analyze", f("big.log")]),
    ("key", lambda f: ["simulate", "--secoc", "on", "--secoc-key", f("k.key"), "--log", f("never.blf", 0)]),
    ("weights", lambda f: ["simulate", "--quality", "torque", "--estimator", "nn", "--nn-weights", f("w.npz"),
                           "--log", f("never.blf", 0)]),
    ("adaptation", lambda f: ["series", "--adapt", "--adaptation", f("a.json"), "--figure", "",
                              "--log", f("never.blf", 0)]),
    ("dbc", lambda f: ["analyze", "--dbc", f("d.dbc"), f("y.log", 0)]),
])
def test_a_file_larger_than_its_kind_may_be_is_refused_in_one_line(tmp_path, capsys, kind, argv):
    limit, what = LIMITS[kind]
    made = lambda name, size=limit + 1: _oversized(tmp_path / name, size) if size else str(tmp_path / name)
    assert main(argv(made)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{limit + 1} bytes, more than a {what} may have ({files.size_text(limit)})" in err[0], err
    assert not (tmp_path / "never.blf").exists()


def test_the_limits_are_those_the_docs_document():
    page = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "running.md").read_text()
    for kind, (limit, what) in LIMITS.items():
        assert f"{what}s: {files.size_text(limit)}" in page, (kind, what)


def test_an_endless_line_of_a_text_log_is_one_bad_line_read_in_bounded_memory(tmp_path):
    """A 1 GiB hole of NULs in a candump log (no line end in it): held whole, it took 1 GiB and more; read
    in pieces of at most 64 KiB it is one unreadable line, and the frames around it are decoded."""
    lines = [f"({1 + 1e-3 * k:.6f}) vcan0 100#{k:016X}\n".encode() for k in range(200)]
    path = tmp_path / "hole.log"
    with open(path, "wb") as fh:
        fh.write(b"".join(lines[:100]))
        fh.seek(fh.tell() + (1 << 30))   # the hole
        fh.write(b"\n" + b"".join(lines[100:]))
    script = """
import json, resource, sys
import shiftbench.tools.logs.reading as reading
size = next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmSize"))
resource.setrlimit(resource.RLIMIT_AS, (size + (256 << 20), size + (256 << 20)))
d = reading.read_log(sys.argv[1], progress=False)
print(json.dumps({"frames": d.frames, "bad": d.bad_lines}))
"""
    proc = subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout) == {"frames": 200, "bad": 1}


def test_a_gzip_log_that_inflates_past_the_limit_is_read_up_to_it(tmp_path, monkeypatch, capsys):
    """A small .gz can inflate to any size: its stream is held to the limit of a log (here made 64 kB,
    the real one is 4 GiB) and reading stops there, damaged, with what came before it decoded."""
    line = b"(1.000000) vcan0 100#0011223344556677\n"
    path = tmp_path / "bomb.log.gz"
    path.write_bytes(gzip.compress(line * 20_000))
    assert path.stat().st_size < 64_000 < len(line) * 20_000
    monkeypatch.setitem(LIMITS, "log", (64_000, "CAN log"))
    d = read_log(path)
    assert d.damage.startswith("truncated") and "decompressed past 64000 bytes" in d.damage
    assert 0 < d.frames <= 64_000 // len(line)
    assert main(["analyze", str(path)]) == 3


def test_parameter_files_nested_too_deep_are_one_line(tmp_path, capsys):
    """5,000 nested lists gave a RecursionError traceback; 33 levels are refused, 32 read."""
    log = tmp_path / "never.blf"
    for depth, says in ((5000, "nested deeper than 32 levels"), (32, "nested deeper than 32 levels"),
                        (31, "unknown parameter(s) x")):
        path = tmp_path / "deep.toml"
        path.write_text("[scenario]\nx = " + "[" * depth + "]" * depth + "\n")   # [scenario] is one level
        assert main(["simulate", "--scenario", str(path), "--log", str(log)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0], (depth, err)
    assert not log.exists()


# ------------------------------------------------------------------------------ logs never lost
def _bad_inputs(tmp_path):
    """Inputs a run used to find bad only after it had opened its log: (options, what the line says)."""
    unknown = tmp_path / "unknown.toml"
    unknown.write_text('[faults.loss]\nkind = "drop"\nmessage = "PlantEdgesOutputShaft NoSuchMessage"\n')
    junk = tmp_path / "junk.blf"
    junk.write_bytes(b"not a log")
    return {
        "faults naming an unknown message": (["--faults", str(unknown)], "NoSuchMessage: no such message"),
        "replay source missing": (["--faults", replay_faults(tmp_path, tmp_path / "gone.blf")], "no such CAN log"),
        "replay source not a log": (["--faults", str(_junk_replay(tmp_path, junk))], "not a readable .blf log"),
        "nn weights missing": (["--quality", "torque", "--estimator", "nn", "--nn-weights", str(tmp_path / "w.npz")],
                               "no such NN weights file"),
    }


def _junk_replay(tmp_path, junk):
    path = tmp_path / "junk.toml"
    path.write_text(f'[faults.again]\nkind = "replay"\nmessage = "TcuPressureCmd"\nsource = "{junk}"\n')
    return path


def test_a_bad_input_never_destroys_an_existing_log(tmp_path, good):
    """--faults naming an unknown message turned a 73 kB good.blf into 144 bytes, an unreadable nn_weights
    the same: every input is read and checked before any output is opened, by every command that runs."""
    log = tmp_path / "good.blf"
    log.write_bytes(good)
    argvs, expected = [], []
    for what, (options, says) in _bad_inputs(tmp_path).items():
        for command in ("simulate", "bench", "series", "tcu", "plant"):
            if command == "plant" and ("nn" in options or "replay" in what):
                continue   # the plant reads neither
            extra = ["--figure", ""] if command == "series" else []
            argvs.append([command, *options, "--log", str(log), *extra])
            expected.append((what, command, says))
    for (what, command, says), (code, out, err) in zip(expected, cli_in_a_fresh_interpreter(argvs)):
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and says in lines[0], (what, command, code, out, err)
    assert log.read_bytes() == good and not os.path.exists(partial_name(log))


@pytest.mark.parametrize("name", ["x.blf.gz", "x.mf4.gz", "x.txt", "missing/x.blf"])
def test_a_log_python_can_cannot_write_is_refused_before_the_run(tmp_path, name):
    """--log x.blf.gz failed at start with a traceback; x.mf4.gz completed the run, then a traceback, and the
    log was lost: every command that writes a log refuses it first, in one line."""
    log = str(tmp_path / name)
    argvs = [["simulate", *SHORT, "--log", log], ["bench", *SHORT, "--log", log],
             ["series", *SHORT, "--figure", "", "--log", log], ["estimate", "--example", "5.2", "--log", log],
             ["tcu", "--log", log], ["plant", "--log", log]]
    for argv, (code, out, err) in zip(argvs, cli_in_a_fresh_interpreter(argvs)):
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and log.split("/")[-1] in lines[0], (argv, code, err)
    assert os.listdir(tmp_path) == []   # no log, no partial log, no folder


def test_a_second_run_writing_the_same_log_is_refused_while_the_first_writes(tmp_path, capsys):
    """Two benches with the default log corrupted bench.blf and both said they succeeded.  A run writing a
    log holds its partial file's lock: a second process (or writer) of that log is refused at once."""
    log = tmp_path / "bench.blf"
    partial = pathlib.Path(partial_name(log))
    first = subprocess.Popen(CLI + ["simulate", "--duration", "3000", "--log", str(log)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        while not partial.exists() and first.poll() is None:   # until it has opened its log
            time.sleep(0.05)
        assert first.poll() is None, first.stderr.read()
        for argv in (["bench", *SHORT, "--log", str(log)], ["simulate", *SHORT, "--log", str(log)]):
            assert main(argv) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and f"{log}: another run is writing it" in err[0], (argv, err)
        with pytest.raises(UsageError, match="another run is writing it"):   # a second writer in this process
            open_log(log)
    finally:
        first.kill()
        first.wait(30)
    assert not log.exists()   # the first never finished: what it wrote stays in its partial log


def test_a_killed_runs_partial_log_is_kept_until_the_user_moves_it(tmp_path, capsys):
    """What a killed run wrote is never overwritten by the next run of the same log: refused in one line."""
    log = tmp_path / "run.blf"
    partial = pathlib.Path(partial_name(log))
    assert partial.name == "run.partial.blf"
    partial.write_bytes(b"what a killed run wrote")
    assert main(["simulate", *SHORT, "--log", str(log)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{partial} holds what an earlier run wrote to {log}" in err[0], err
    assert partial.read_bytes() == b"what a killed run wrote" and not log.exists()
    partial.unlink()
    assert main(["simulate", *SHORT, "--log", str(log)]) == 1   # 1 s: no complete shift, a log all the same
    assert read_log(log).frames > 0 and not partial.exists()


def test_a_run_that_writes_no_frame_leaves_the_old_log_and_a_link_is_written_through(tmp_path, good):
    """A plant whose bus cannot be opened (after its log was): the old log stays.  A log named by a symbolic
    link: the link stays, its target is the new log."""
    log = tmp_path / "good.blf"
    log.write_bytes(good)
    (code, _, err), = cli_in_a_fresh_interpreter([["plant", "--interface", "socketcan", "--channel", "nosuch0",
                                                   "--log", str(log)]])
    assert code == 2 and "cannot open plant bus" in err
    assert log.read_bytes() == good and not os.path.exists(partial_name(log))
    target, link = tmp_path / "target.blf", tmp_path / "link.blf"
    target.write_bytes(good)
    link.symlink_to(target)
    simulate(Scenario(duration=0.8, t_shift=0.3), log=link)
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_bytes() != good and read_log(link).frames > read_log_frames(good, tmp_path)


def read_log_frames(data, tmp_path):
    path = tmp_path / "bytes.blf"
    path.write_bytes(data)
    return read_log(path).frames


def _every_kind_of_frame(n):
    """Standard frames of every length on two channels, rx and tx, and a few of each kind python-can writes
    otherwise (extended, remote, error, FD), stamped 1 ms apart."""
    import can
    special = [dict(is_extended_id=True, arbitration_id=0x18DAF110), dict(is_remote_frame=True, dlc=4),
               dict(is_error_frame=True), dict(is_fd=True, bitrate_switch=True, data=bytes(range(12)))]
    frames = []
    for i in range(n):
        kind = special[i % 4] if i % 97 == 0 else {}
        fields = dict(arbitration_id=0x100 + i % 40, data=bytes([i % 256]) * (i % 9), is_extended_id=False,
                      is_rx=bool(i % 2), channel=None if i % 3 else "vcan0")
        frames.append(can.Message(timestamp=1.7e9 + i * 0.001, **{**fields, **kind}))
    return frames


def test_the_block_blf_writer_writes_python_cans_bytes(tmp_path):
    """Every frame through python-can's BLFWriter and through BlockBLFWriter, one by one and in batches of
    1 to 40: the same file, byte for byte, across several containers (128 KiB of objects each)."""
    import can
    from shiftbench.tools.running.canbus import BlockBLFWriter
    frames = _every_kind_of_frame(12_000)
    files = []
    for cls, batch in ((can.BLFWriter, None), (BlockBLFWriter, None), (BlockBLFWriter, 40)):
        path = tmp_path / f"{cls.__name__}.blf"
        writer = cls(path)
        if batch is None:
            for msg in frames:
                writer.on_message_received(msg)
        else:
            i = 0
            while i < len(frames):
                n = 1 + i % batch
                writer.on_messages_received(frames[i:i + n])
                i += n
        writer.stop()
        files.append(path.read_bytes())
    assert len(files[0]) > 100_000 and files[0] == files[1] == files[2]
    read = list(can.BLFReader(tmp_path / "BlockBLFWriter.blf"))
    assert len(read) == len(frames) and read[5].arbitration_id == frames[5].arbitration_id


def test_a_blf_log_is_written_by_the_block_writer(tmp_path):
    from shiftbench.tools.running.canbus import BlockBLFWriter
    logger = open_log(tmp_path / "run.blf")
    try:
        assert isinstance(logger.writer, BlockBLFWriter)
    finally:
        logger.stop()
    text = open_log(tmp_path / "run.asc")
    try:
        assert not isinstance(text.writer, BlockBLFWriter)
    finally:
        text.stop()
