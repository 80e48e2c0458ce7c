"""Malformed logs (issue 13): cut, corrupt, garbage lines, crafted counters; exit 2 or 3, never a traceback.

Every crafted input is made here from a short simulated run, with fixed timestamps so that its bytes
(and so where a cut falls) are the same in every run.
"""
import json
import struct
import subprocess
import sys
import zlib

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shiftbench.dbc import contract
from shiftbench.dbc.codec import Sender
from shiftbench.dbc.enums import RejectReason
from shiftbench.errors import LogError
from shiftbench.tools.cli import main
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.running.scenario import Scenario
from shiftbench.tools.running.simulation import simulate

C = contract()
BLF_HEADER = 144            # python-can's FILE_HEADER_SIZE
OBJ = struct.Struct("<4sHHII")   # BLF object header: signature, header size, version, object size, type


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """The frames of a short simulated shift, stamped 1 ms apart."""
    d = tmp_path_factory.mktemp("bad")
    simulate(Scenario(duration=0.6, t_shift=0.3), log=d / "run.blf")
    msgs = list(can.LogReader(str(d / "run.blf")))
    for i, m in enumerate(msgs):
        m.timestamp = 1e-3 * i
    return msgs


def write(path, msgs, **kwargs):
    with can.Logger(str(path), **kwargs) as w:
        for m in msgs:
            w.on_message_received(m)
    return path


@pytest.fixture(scope="module")
def tiny_blf(frames, tmp_path_factory):
    """90 frames in several compressed containers: a BLF small enough to cut at every offset."""
    return write(tmp_path_factory.mktemp("tiny") / "tiny.blf", frames[:90], max_container_size=1500).read_bytes()


def code(argv, capsys):
    rc = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


def test_a_blf_cut_at_every_offset_is_truncated_or_not_a_log(tiny_blf, tmp_path, capsys):
    p = tmp_path / "cut.blf"
    codes = {}
    for cut in range(len(tiny_blf)):
        p.write_bytes(tiny_blf[:cut])
        rc, out, err = code(["analyze", str(p)], capsys)
        codes[cut] = rc
        if rc == 2:
            assert len(err.strip().splitlines()) == 1, (cut, err)
        else:
            assert rc == 3 and ("truncated" in out or "corrupt" in out), (cut, out)
    # only a file too short for the BLF header's fields is not a log; once they are there, the header says
    # how long the file should be and every cut is a truncated log
    assert {c for c, rc in codes.items() if rc == 2} == set(range(can.io.blf.FILE_HEADER_STRUCT.size))


def containers(blf):
    """Byte offsets of the top-level objects (containers) after the file header."""
    at, out = BLF_HEADER, []
    while at < len(blf):
        out.append(at)
        size = OBJ.unpack_from(blf, at)[3]
        at += size + size % 4
    return out


@pytest.mark.parametrize("obj_size", [0, 8, 17])
def test_a_container_size_smaller_than_its_header_is_corrupt(tiny_blf, tmp_path, capsys, obj_size):
    blf = bytearray(tiny_blf)
    second = containers(blf)[1]
    struct.pack_into("<I", blf, second + 8, obj_size)
    p = tmp_path / "size.blf"
    p.write_bytes(blf)
    rc, out, _ = code(["analyze", str(p)], capsys)
    assert rc == 3 and f"corrupt: a BLF container of {obj_size} bytes at byte {second}" in out
    at = containers(tiny_blf)
    first = zlib.decompress(bytes(tiny_blf[at[0] + 32:at[1]]))   # what the first container held is kept
    assert read_log(p).frames == len(first) // 48 > 0


def test_corrupt_zlib_data_keeps_the_containers_before_it(tiny_blf, tmp_path, capsys):
    blf = bytearray(tiny_blf)
    at = containers(blf)
    inside = at[1] + 32 + 8               # 32: object + container header; into the deflate stream
    blf[inside:inside + 4] = bytes(b ^ 0xFF for b in blf[inside:inside + 4])
    p = tmp_path / "zlib.blf"
    p.write_bytes(blf)
    with pytest.raises(zlib.error):       # the crafted data does not inflate
        zlib.decompress(bytes(blf[at[1] + 32:at[2]]))
    rc, out, _ = code(["analyze", str(p)], capsys)
    assert rc == 3 and "does not inflate" in out
    kept = read_log(p)
    first = zlib.decompress(bytes(tiny_blf[at[0] + 32:at[1]]))
    assert kept.frames == len(first) // 48   # the first container's CAN_MESSAGE objects, 48 bytes each


def test_a_blf_whose_writer_was_killed_is_truncated_not_empty(frames, tmp_path, capsys):
    """The header python-can writes first (size 144, no objects) is only completed on a clean stop."""
    p = tmp_path / "killed.blf"
    w = can.BLFWriter(str(p))
    try:
        w.file.flush()
        assert p.stat().st_size == BLF_HEADER
        rc, out, _ = code(["analyze", str(p)], capsys)
        assert rc == 3 and "truncated: the BLF file holds its header only" in out
        for m in frames[:50]:
            w.on_message_received(m)
        w._flush()                         # one container written, the header still the first one
        w.file.flush()
        rc, out, _ = code(["analyze", str(p)], capsys)
        assert rc == 3 and "header was never completed" in out and read_log(p).frames == 50
    finally:
        w.stop()


def test_memory_is_bounded_by_the_frames_read(tmp_path):
    """400 TruthSpeeds1 frames whose SampleIndex steps by +32767: the index spans 13 M samples.

    A table over the whole span would take 13 M rows x 34 fields x 8 B = 3.6 GB; the decoder keeps at
    most 2 rows per index read.  Both runs get the address space of a small log's run plus 256 MiB.
    """
    sender = Sender(C)
    spec = C.spec("TruthSpeeds1")
    crafted = tmp_path / "crafted.log"
    with can.Logger(str(crafted)) as w:
        for k in range(400):
            msg = sender.encode(spec.name, {**{n: 0.0 for n in spec.payload}, "SampleIndex": (k * 32767) % 65536})
            msg.timestamp = 4e-3 * k
            w.on_message_received(msg)
    small = tmp_path / "small.log"
    with can.Logger(str(small)) as w:
        for k in range(400):
            msg = sender.encode(spec.name, {**{n: 0.0 for n in spec.payload}, "SampleIndex": k})
            msg.timestamp = 4e-3 * k
            w.on_message_received(msg)
    script = """
import json, resource, sys
limit = int(sys.argv[2])
if limit:
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
from shiftbench.tools.logs.reading import read_log
d = read_log(sys.argv[1])
peak = next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmPeak"))
print(json.dumps({"rows": len(d.truth), "frames": d.frames, "peak": peak}))
"""
    def run(path, limit):
        proc = subprocess.run([sys.executable, "-c", script, str(path), str(limit)], capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return json.loads(proc.stdout)
    base = run(small, 0)
    assert base["rows"] == 400
    limit = base["peak"] + (256 << 20)
    out = run(crafted, limit)
    assert out["frames"] == 400 and out["rows"] <= 2 * 400 - 1


@pytest.fixture(scope="module")
def candump(frames, tmp_path_factory):
    return write(tmp_path_factory.mktemp("text") / "run.log", frames).read_bytes()


def test_garbage_lines_are_skipped_counted_and_the_rest_decoded(candump, tmp_path, capsys):
    lines = candump.splitlines(keepends=True)
    mixed = []
    for i, line in enumerate(lines):
        mixed.append(line)
        if i % 50 == 0:
            mixed.append(b"this is not a frame\n")
    p = tmp_path / "garbage.log"
    p.write_bytes(b"".join(mixed))
    garbage = len(lines[::50])
    rc, out, _ = code(["analyze", "--json", str(p)], capsys)
    h = json.loads(out)["health"][str(p)]
    assert rc == 3 and h["frames"] == len(lines) and h["bad_lines"] == garbage
    assert f"{garbage} unreadable lines skipped" in h["damage"]


def test_a_non_utf8_byte_early_costs_one_line(candump, tmp_path, capsys):
    lines = candump.splitlines(keepends=True)
    lines[3] = lines[3][:5] + b"\xff\xfe" + lines[3][5:]
    p = tmp_path / "bytes.log"
    p.write_bytes(b"".join(lines))
    rc, out, _ = code(["analyze", "--json", str(p)], capsys)
    h = json.loads(out)["health"][str(p)]
    assert rc == 3 and h["frames"] == len(lines) - 1 and h["bad_lines"] == 1


@pytest.mark.parametrize("suffix", [".asc", ".trc", ".log", ".csv"])
def test_a_text_log_cut_mid_line_is_truncated_for_every_command(frames, tmp_path, capsys, suffix):
    text = write(tmp_path / f"run{suffix}", frames).read_bytes()
    cut = text.rindex(b"\n", 0, len(text) // 2) + 10     # 10 characters into a frame line
    p = tmp_path / f"cut{suffix}"
    p.write_bytes(text[:cut])
    for argv in (["analyze", str(p)], ["plot", str(p), "--signals", "a_v", "--out", str(tmp_path / "x.png")],
                 ["export", str(p), "--to", "csv", "--out", str(tmp_path / "x.csv")]):
        rc, out, _ = code(argv, capsys)
        assert rc == 3 and "truncated: the last line is cut off" in out, (argv, out)


def test_an_asc_log_without_its_closing_line_is_truncated(frames, tmp_path, capsys):
    text = write(tmp_path / "run.asc", frames).read_text()
    assert text.rstrip().splitlines()[-1].lower().startswith("end triggerblock")
    p = tmp_path / "open.asc"
    p.write_text(text[:text.lower().rindex("end triggerblock")])
    rc, out, _ = code(["analyze", str(p)], capsys)
    assert rc == 3 and "no 'End TriggerBlock' line" in out and read_log(p).frames == len(frames)


def test_extended_ids_are_named_apart_from_standard_ones(tmp_path):
    p = write(tmp_path / "ids.log", [can.Message(arbitration_id=0x100, is_extended_id=True, data=bytes(8)),
                                     can.Message(arbitration_id=0x100, is_extended_id=True, data=bytes(8)),
                                     can.Message(arbitration_id=0x7E8, is_extended_id=False, data=bytes(8))])
    assert C.spec("TcuPressureCmd").frame_id == 0x100   # a standard ID of the contract
    assert read_log(p).health()["unknown_ids"] == {"0x00000100": 2, "0x7E8": 1}


def bad_inputs(tmp_path, frames, tiny_blf):
    """One file of every class of bad input, and the exit code every command gives it."""
    files = {}
    def make(name, data):
        files[name] = tmp_path / name
        files[name].write_bytes(data)
    rng = np.random.default_rng(1)
    make("empty.blf", b"")
    make("empty.log", b"")
    make("empty.asc", b"")
    make("random.blf", rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
    make("random.log", rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
    make("words.trc", b"no frames in here\n" * 10)
    make("header.blf", tiny_blf[:BLF_HEADER + 10])
    make("cut.blf", tiny_blf[:len(tiny_blf) // 2])
    text = write(tmp_path / "whole.log", frames).read_bytes()
    make("cut.log", text[:text.rindex(b"\n", 0, len(text) // 2) + 10])
    make("garbage.log", text.replace(b"\n", b"\n#!\n", 5))
    blf = bytearray(tiny_blf)
    struct.pack_into("<I", blf, containers(blf)[1] + 8, 8)
    make("corrupt.blf", bytes(blf))
    files["missing.blf"] = tmp_path / "missing.blf"
    files["name.xyz"] = tmp_path / "name.xyz"
    return {name: (path, 3 if name.startswith(("header", "cut", "garbage", "corrupt")) else 2)
            for name, path in files.items()}


def test_analyze_plot_and_export_agree_on_every_bad_input(frames, tiny_blf, tmp_path, capsys):
    """The README's table of exit codes: 2 not a log, 3 truncated or corrupt (what was readable reported)."""
    for name, (path, expected) in bad_inputs(tmp_path, frames, tiny_blf).items():
        for argv in (["analyze", str(path)], ["plot", str(path), "--signals", "a_v", "--out", str(tmp_path / "p.png")],
                     ["export", str(path), "--to", "csv", "--out", str(tmp_path / "e.csv")]):
            rc, out, err = code(argv, capsys)
            assert rc == expected, (name, argv[0], rc, out, err)
            if expected == 2:
                assert len(err.strip().splitlines()) == 1 and err.startswith(f"shiftbench {argv[0]}: error:")


FUZZ = settings(max_examples=150, deadline=None, derandomize=True, database=None,   # the same examples every run
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(data=st.data())
def test_fuzzed_blf_bytes_never_raise_but_log_error(tiny_blf, tmp_path, data):
    """Random byte edits of a small BLF: decoded (perhaps damaged) or a LogError, nothing else."""
    blf = bytearray(tiny_blf)
    for _ in range(data.draw(st.integers(1, 8))):
        at = data.draw(st.integers(BLF_HEADER, len(blf) - 1))
        blf[at] = data.draw(st.integers(0, 255))
    p = tmp_path / "fuzz.blf"
    p.write_bytes(blf[:data.draw(st.integers(0, len(blf)))])
    try:
        read_log(p, progress=False).health()
    except LogError:
        pass


@FUZZ
@given(junk=st.lists(st.tuples(st.integers(0, 89), st.binary(max_size=40)), max_size=6))
def test_fuzzed_candump_lines_are_skipped_and_counted(frames, tmp_path, junk):
    lines = [f"({m.timestamp:.6f}) vcan0 {m.arbitration_id:03X}#{m.data.hex().upper()}\n".encode()
             for m in frames[:90]]
    for at, raw in sorted(junk, reverse=True):
        lines.insert(at, raw.replace(b"\n", b" ") + b"\n")
    p = tmp_path / "fuzz.log"
    p.write_bytes(b"".join(lines))
    d = read_log(p, progress=False)
    assert d.frames + d.bad_lines + d.skipped >= 90   # every frame line is read; junk is a frame, skipped or bad
    assert d.frames <= 90 + len(junk)


def test_a_frame_of_any_length_on_any_contract_id_is_decoded_or_rejected(frames, tmp_path, capsys):
    """Issue 20: a TcuPressureCmdSecured (0x101) frame of 8 bytes or fewer crashed analyze, plot and export.

    Per length a classic or FD frame can have, a log of a run's frames and one frame of that length on every
    ID of the contract: the wrong lengths are counted as rejects, the commands answer as for the run alone.
    """
    clean = write(tmp_path / "clean.log", frames)
    expected = code(["analyze", str(clean)], capsys)[0]
    secured = C.spec("TcuPressureCmdSecured")
    for n in (0, 1, 5, 7, 8, 12, 64):
        extra = [can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=bytes(range(n)), is_fd=n > 8,
                             timestamp=1.0)
                 for spec in C.messages]
        p = write(tmp_path / f"length-{n}.log", frames + extra)
        for argv, rc in ((["analyze", str(p)], expected),
                         (["plot", str(p), "--signals", "a_v", "--out", str(tmp_path / "x.png")], 0),
                         (["export", str(p), "--to", "csv", "--out", str(tmp_path / "x.csv")], 0)):
            assert code(argv, capsys)[0] == rc, (n, argv)
        rejected = read_log(p).rejected
        if n != secured.length:   # its authentic message's column: the secured frame of a wrong length
            assert rejected[secured.secoc.authentic][RejectReason.DLC.value] == 1, (n, rejected)
