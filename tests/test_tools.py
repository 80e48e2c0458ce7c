"""Log tools: reading every format, metrics from logs, health, export, bad input (issue 7)."""
import gzip
import io
import math
import subprocess
import sys

import can
import cantools
import numpy as np
import pytest

from shiftbench.dbc import DBC_PATH, contract, frame_bits
from shiftbench.tcu.calibration import Calibration
from shiftbench.tools.logs.analysis import shift_rows
from shiftbench.tools.cli import main
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.logs.metrics import shift_metrics
from shiftbench.tools.running.scenario import Scenario
from shiftbench.tools.running.simulation import simulate

FORMATS = (".blf", ".asc", ".log", ".csv", ".trc", ".mf4", ".log.gz", ".asc.gz")
C = contract()
TRUTH_SIGNALS = {sig.name: sig for spec in C.messages if spec.group == "Truth" for sig in spec.message.signals}
RES_A = TRUTH_SIGNALS["a_v"].scale      # m/s^2
RES_W = TRUTH_SIGNALS["w_1"].scale      # rad/s, truth speeds
RES_T = TRUTH_SIGNALS["T_c1"].scale     # N m, truth clutch torques
assert all(TRUTH_SIGNALS[n].scale == RES_W for n in ("w_1", "w_2")) and TRUTH_SIGNALS["T_c2"].scale == RES_T


def quantised(truth):
    """The truth as its frames carry it: each field rounded to its DBC scale and raw range (time is exact)."""
    out = {"t": truth["t"]}
    for name in truth.dtype.names[1:]:
        sig = TRUTH_SIGNALS[name]
        lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
        out[name] = np.clip(np.rint((truth[name] - sig.offset) / sig.scale), lo, hi) * sig.scale + sig.offset
    return out


def copy_log(src, dst):
    """The frames of ``src`` rewritten by python-can's writer for ``dst``'s format."""
    with can.LogReader(str(src)) as reader, can.Logger(str(dst)) as writer:
        for msg in reader:
            writer.on_message_received(msg)
    return dst


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One simulated hybrid shift (scheme2 with a fill error: a shift with a flare), its BLF log and copies."""
    d = tmp_path_factory.mktemp("logs")
    result = simulate(Scenario(strategy="scheme2", fill_time_error=0.1), log=d / "run.blf")
    copies = {".blf": d / "run.blf"}
    for suffix in FORMATS[1:]:
        copies[suffix] = copy_log(d / "run.blf", d / f"run{suffix}")
    return result, copies


def test_every_format_gives_identical_metrics(run):
    _, copies = run
    rows = {s: shift_rows(read_log(p), "x") for s, p in copies.items()}
    reference = rows[".blf"]
    assert len(reference) == 1 and reference[0]["complete"]
    for suffix, r in rows.items():
        assert r == reference, suffix


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """The default hybrid shift (issue 20: simulate said E_c1 1.31 J, flare 0 rpm; analyze of its log 1.77 J, 0.3)."""
    log = tmp_path_factory.mktemp("default") / "run.log"
    return simulate(Scenario(), log=log), log


def assert_log_metrics_within_the_resolution(result, log):
    """The metrics of ``log`` against the in-process ones of ``result``: docs/metrics.md's bounds."""
    live = result.metrics
    logged = shift_rows(read_log(log), "x")[0]
    truth = result.truth
    for name in ("t_cmd", "t_slip", "t_lock", "shift_time_s", "speed_phase_s"):
        assert logged[name] == pytest.approx(live[name], abs=1e-9), name   # sample instants are exact
    # exactly: the log's metrics are the in-process metrics of the truth rounded as the frames round it
    # (measured at most 1.3e-14 apart, relative)
    assert truth.dtype.names[0] == "t"
    rounded = shift_metrics(quantised(truth), live["t_cmd"], result.setup.plant.R_1, result.setup.plant.R_2)
    for name, value in rounded.items():
        if isinstance(value, float):
            assert logged[name] == pytest.approx(value, rel=1e-12, abs=1e-12), name
    # and the rounding moves each metric by no more than its resolution allows (worst-case bounds, analytic)
    half = RES_A / 2
    for name in ("a_pre", "a_post"):
        assert abs(logged[name] - live[name]) <= half + 1e-12, name
    for name in ("torque_phase_dip_ratio", "overshoot_ratio"):   # ratio of two values each within half a step
        bound = half * (1 + abs(live[name])) / (abs(live["a_post"]) - half)
        assert abs(logged[name] - live[name]) <= bound + 1e-12, name
    assert abs(logged["peak_jerk"] - live["peak_jerk"]) <= 2 * half / C.truth_sample_time + 1e-9
    cal = Calibration()
    flare_bound = (RES_W / 2) * (1 + 1 / cal.R_1) * 60 / (2 * math.pi)
    assert abs(logged["engine_flare_rpm"] - live["engine_flare_rpm"]) <= flare_bound + 1e-9
    shift = (truth["t"] >= live["t_cmd"] - 1e-9) & (truth["t"] <= live["t_lock"] + 1e-9)
    t = truth["t"][shift]
    for k, R in ((1, cal.R_1), (2, cal.R_2)):
        slips = truth[f"lock_{k}"][shift] < 0.5        # a locked clutch counts nothing, in the log too
        slip = np.abs(truth["w_1"][shift] - truth["w_2"][shift] / R)
        T = np.abs(truth[f"T_c{k}"][shift])
        # |d(T slip)| <= dT |slip| + |T| dslip (+ the product of the steps), integrated while the clutch slips
        bound = np.trapezoid(slips * (RES_T / 2 * (slip + RES_W / 2 * (1 + 1 / R)) + T * RES_W / 2 * (1 + 1 / R)), t)
        name = f"clutch_energy_{k}_j"
        assert abs(logged[name] - live[name]) <= bound + 1e-9, name
    return live, logged, flare_bound


def test_metrics_from_the_log_equal_the_in_process_ones_to_the_signal_resolution(run):
    result, copies = run
    live, _, flare_bound = assert_log_metrics_within_the_resolution(result, copies[".log"])
    assert live["engine_flare_rpm"] > 10 * flare_bound    # the case has a flare worth measuring


def test_a_locked_clutch_adds_no_rounding_to_the_logs_energy_and_flare(default_run):
    """Issue 20: simulate E_c1 1.31 J, flare 0 rpm; analyze 1.77 J, 0.31 rpm -- the speeds' rounding counted
    as slip while the clutch was locked.  The lock flags are exact on the bus: now 1.3104 against 1.2965 J
    (1.1 %), and no flare either way (the off-going slips at -0.73 rad/s at its first slipping sample, 19x
    the rounding of the slip)."""
    live, logged, _ = assert_log_metrics_within_the_resolution(*default_run)
    assert live["engine_flare_rpm"] == logged["engine_flare_rpm"] == 0.0
    assert logged["clutch_energy_1_j"] == pytest.approx(live["clutch_energy_1_j"], rel=0.02)
    assert logged["clutch_energy_2_j"] == pytest.approx(live["clutch_energy_2_j"], rel=1e-4)


def test_a_clean_lockstep_log_has_no_late_frames_and_each_late_one_is_counted(default_run, tmp_path):
    """analyze called every TCU frame of a clean lockstep log late (TcuPressureCmd 162 of 162: issue 20)."""
    _, log = default_run
    assert read_log(log).late == {}
    msgs = list(can.LogReader(str(log)))

    def at(name, counter, value):
        spec = C.spec(name)
        return next(i for i, m in enumerate(msgs) if m.arbitration_id == spec.frame_id
                    and spec.message.decode(bytes(m.data), decode_choices=False)[counter] == value)
    # the TCU's command for cycle 40 arrives after the plant showed cycle 41; the plant's frame of cycle 60
    # after the TCU answered 60 (each still in order among its own message's frames)
    moved = msgs.pop(at("TcuPressureCmd", "CycleEcho", 40))
    msgs.insert(at("PlantPressures", "PlantCycle", 41) + 1, moved)
    moved = msgs.pop(at("PlantPressures", "PlantCycle", 60))
    msgs.insert(at("TcuPressureCmd", "CycleEcho", 60) + 1, moved)
    late = tmp_path / "late.log"
    with can.Logger(str(late)) as writer:
        for m in msgs:
            writer.on_message_received(m)
    assert read_log(late).late == {"TcuPressureCmd": 1, "PlantPressures": 1}


def test_cantools_decodes_every_frame_of_our_candump_log(run):
    _, copies = run
    text = copies[".log"].read_text()
    proc = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
                          input=text, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == len(text.splitlines()) == read_log(copies[".blf"]).frames
    names = {m.name for m in C.db.messages}
    decoded = [line.split(" :: ", 1)[1].split("(", 1)[0] for line in lines if " :: " in line]
    assert len(decoded) == len(lines) and set(decoded) <= names


def test_health_counts_frames_unknown_ids_e2e_errors_and_bus_load(run, tmp_path):
    _, copies = run
    msgs = list(can.LogReader(str(copies[".blf"])))
    pulses = C.spec("PlantPressures")   # a protected plant frame of every sensor kind
    crc_byte = pulses.message.get_signal_by_name("CRC").start // 8
    cycles = [m for m in msgs if m.arbitration_id == pulses.frame_id]
    for m in cycles[10::20]:
        m.data[crc_byte] ^= 0xFF   # break the CRC
    corrupted = len(cycles[10::20])
    assert 0x7E8 not in C.by_id
    foreign = [can.Message(timestamp=msgs[-1].timestamp, arbitration_id=0x7E8, data=bytes(8), is_extended_id=False)
               for _ in range(5)]
    log = tmp_path / "damaged.asc"
    with can.Logger(str(log)) as w:
        for m in msgs + foreign:
            w.on_message_received(m)
    h = read_log(log).health()
    assert h["frames"] == len(msgs) + 5
    assert h["unknown_ids"] == {"0x7E8": 5}
    assert set(h["e2e_errors"]) == {pulses.name} and h["e2e_errors"][pulses.name] == corrupted > 0
    sim_span = (len(cycles) - 1) * C.loop_time
    bits = sum(frame_bits(m.dlc) for m in msgs + foreign)
    assert h["bus_load_sim"] == pytest.approx(bits / sim_span / 500_000, rel=1e-12)
    wall = max(m.timestamp for m in msgs) - min(m.timestamp for m in msgs)
    assert h["bus_load_wall"] == pytest.approx(bits / wall / 500_000, rel=1e-4)   # .asc stamps: 1 us


def test_analyze_json_csv_and_stdin(run, capsys, monkeypatch):
    import csv
    import json
    _, copies = run
    assert main(["analyze", "--json", str(copies[".blf"]), str(copies[".trc"])]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["log"] for r in out["shifts"]] == [str(copies[".blf"]), str(copies[".trc"])]
    assert set(out["health"]) == {str(copies[".blf"]), str(copies[".trc"])}
    assert out["shifts"][0] == {**out["shifts"][1], "log": out["shifts"][0]["log"]}
    assert main(["analyze", "--csv", str(copies[".asc"])]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert len(rows) == 1 and float(rows[0]["shift_time_s"]) == out["shifts"][0]["shift_time_s"]
    monkeypatch.setattr(sys, "stdin", open(copies[".log"]))
    assert main(["analyze", "--json", "-"]) == 0
    stdin = json.loads(capsys.readouterr().out)
    assert {k: v for k, v in stdin["shifts"][0].items() if k != "log"} == \
           {k: v for k, v in out["shifts"][0].items() if k != "log"}


def _garbage(tmp_path, run):
    rng = np.random.default_rng(7)
    random = rng.integers(0, 256, 20_000, dtype=np.uint8).tobytes()
    files = {}
    for suffix in (".blf", ".asc", ".log", ".mf4", ".log.gz"):
        files[f"random{suffix}"] = random
    files["empty.blf"] = b""
    files["empty.log"] = b""
    blf = run[1][".blf"].read_bytes()
    files["truncated.blf"] = blf[: len(blf) // 3]
    files["notes.txt"] = b"hello"
    paths = {}
    for name, data in files.items():
        p = tmp_path / name
        p.write_bytes(data)
        paths[name] = p
    # a log of another vehicle: frames of a foreign DBC, none of ours
    other = cantools.database.load_string(
        'VERSION ""\nBU_: ECM\nBO_ 1000 EngineData: 8 ECM\n SG_ Rpm : 0|16@1+ (0.25,0) [0|16383] "rpm" Vector__XXX\n'
        'BO_ 1001 Wheels: 8 ECM\n SG_ Speed : 0|16@1+ (0.01,0) [0|655] "km/h" Vector__XXX\n', "dbc")
    p = tmp_path / "other_vehicle.log"
    with can.Logger(str(p)) as w:
        for k in range(200):
            msg = other.get_message_by_name("EngineData" if k % 2 else "Wheels")
            data = msg.encode({msg.signals[0].name: k % 100})
            w.on_message_received(can.Message(timestamp=k * 0.01, arbitration_id=msg.frame_id, data=data,
                                              is_extended_id=False))
    paths["other_vehicle.log"] = p
    return paths


# documented exit codes: 1 no complete shift, 2 not a log, 3 truncated/corrupt (partial report)
EXPECTED = {"random.blf": 2, "random.asc": 2, "random.log": 2, "random.mf4": 2, "random.log.gz": 2,
            "empty.blf": 2, "empty.log": 2, "truncated.blf": 3, "notes.txt": 2, "other_vehicle.log": 1,
            "missing.blf": 2}


def test_garbage_input_gives_one_line_and_a_documented_exit_code(tmp_path, run, capsys):
    paths = _garbage(tmp_path, run)
    paths["missing.blf"] = tmp_path / "missing.blf"
    for name, code in EXPECTED.items():
        rc = main(["analyze", str(paths[name])])
        out, err = capsys.readouterr()
        assert rc == code, (name, out, err)
        assert "Traceback" not in out + err
        if code == 2:
            assert len(err.strip().splitlines()) == 1 and err.startswith("shiftbench analyze: error:"), (name, err)
        elif code == 1:
            assert "no shift found" in out, name
        else:
            assert "truncated" in out, name


def test_garbage_through_the_console_script_has_no_traceback(tmp_path, run):
    paths = _garbage(tmp_path, run)
    exe = [sys.executable, "-m", "shiftbench.tools.cli"]
    for name in ("random.blf", "truncated.blf", "other_vehicle.log"):
        proc = subprocess.run(exe + ["analyze", str(paths[name])], capture_output=True, text=True, timeout=60)
        assert proc.returncode == EXPECTED[name] and "Traceback" not in proc.stderr, proc.stderr


def test_truncated_blf_decodes_what_is_readable(run, tmp_path):
    """A BLF cut in half decodes up to the cut.  The frames are rewritten with fixed timestamps first, so the
    file's bytes, and therefore where the cut falls, are the same in every run."""
    fixed = tmp_path / "fixed.blf"
    with can.LogReader(str(run[1][".blf"])) as reader, can.Logger(str(fixed)) as writer:
        for i, msg in enumerate(reader):
            msg.timestamp = 1e-4 * i
            writer.on_message_received(msg)
    blf = fixed.read_bytes()
    p = tmp_path / "cut.blf"
    p.write_bytes(blf[: len(blf) // 2])
    full, cut = read_log(fixed), read_log(p)
    assert cut.stopped and "truncated" in cut.stopped
    assert 0 < cut.frames < full.frames
    n = len(cut.truth)
    complete = np.isfinite(cut.truth["a_v"])
    # every sample before the cut is intact; only the sample the cut splits may lack some of its frames
    assert complete[:-1].all()
    assert np.array_equal(cut.truth["a_v"][complete], full.truth["a_v"][:n][complete])


def test_export_csv_mf4_and_parquet_hold_the_decoded_signals(run, tmp_path):
    _, copies = run
    decoded = read_log(copies[".blf"])
    out = tmp_path / "sig.csv"
    assert main(["export", str(copies[".blf"]), "--to", "csv", "--out", str(out)]) == 0
    table = np.genfromtxt(out, delimiter=",", names=True)
    a = decoded.messages["TruthShaftTorques"]
    rows = np.searchsorted(table["t"], a["_t"])
    assert np.allclose(table["TruthShaftTorquesa_v"][rows], a["a_v"], rtol=0, atol=1e-9)
    st = decoded.messages["TcuStatus"]
    assert np.array_equal(table["TcuStatusShiftPhase"][np.searchsorted(table["t"], st["_t"])], st["ShiftPhase"])
    asammdf = pytest.importorskip("asammdf")
    mf4 = tmp_path / "sig.mf4"
    assert main(["export", str(copies[".blf"]), "--to", "mf4", "--out", str(mf4)]) == 0
    with asammdf.MDF(str(mf4)) as mdf:
        sig = mdf.get("TruthShaftTorques.a_v")
        assert np.array_equal(sig.samples, a["a_v"]) and np.allclose(sig.timestamps, a["_t"])
        assert sig.unit == "m/s^2"
    import pyarrow.parquet as pq
    assert main(["export", str(copies[".blf"]), "--to", "parquet", "--out", str(tmp_path / "sig.parquet")]) == 0
    columns = pq.read_table(tmp_path / "sig.parquet").to_pydict()
    assert np.array_equal(np.asarray(columns["TruthShaftTorques.a_v"])[rows], a["a_v"])


def test_gzip_copies_are_read(run):
    _, copies = run
    with gzip.open(copies[".log.gz"], "rt") as fh:
        assert fh.readline().startswith("(")
    assert read_log(copies[".log.gz"]).frames == read_log(copies[".blf"]).frames == \
        len(copies[".log"].read_text().splitlines())


def test_vectorised_blf_reader_equals_python_cans_reader(run):
    from shiftbench.tools.logs.decode import FrameTable, decode_frames
    _, copies = run
    fast = read_log(copies[".blf"])
    table = FrameTable()
    with can.BLFReader(str(copies[".blf"])) as reader:
        table.extend(reader)
    slow = decode_frames(table)
    assert fast.health() == slow.health()
    assert fast.messages.keys() == slow.messages.keys()
    for name, cols in fast.messages.items():
        for sig, values in cols.items():
            assert np.array_equal(values, slow.messages[name][sig], equal_nan=True), (name, sig)
