"""The DBC contract: loads strictly in cantools and in canmatrix, round-trips, rejects bad frames."""
import copy
import math
import random
import subprocess
import sys

import can
import canmatrix.formats
import cantools
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from shiftbench.dbc import FaultFlag, QualityKind, Receiver, RejectReason, Sender, contract, frame_bits, group_loads
from shiftbench.dbc.busload import LOAD_LIMIT, fd_frame_bits, message_loads, once_per_run, spec_bits
from shiftbench.dbc.enums import SENSOR_KINDS, InterventionState, Lever, TorqueRequestType
from shiftbench.dbc.spec import Contract
from shiftbench.errors import ContractError
from shiftbench.dbc.e2e import crc_ok
from shiftbench.tcu.signals import ShiftPhase
from shiftbench.tools.cli import main

C = contract()
DBC_PATH = C.source


def test_cantools_strict_and_canmatrix_agree():
    db = cantools.database.load_file(DBC_PATH, strict=True)
    cm = canmatrix.formats.loadp_flat(DBC_PATH)
    assert {f.name for f in cm.frames} == {m.name for m in db.messages}
    for msg in db.messages:
        frame = cm.frame_by_name(msg.name)
        assert frame.arbitration_id.id == msg.frame_id and not frame.arbitration_id.extended
        assert frame.size == msg.length
        assert {s.name for s in frame.signals} == {s.name for s in msg.signals}
        for sig in msg.signals:
            other = frame.signal_by_name(sig.name)
            assert (other.start_bit, other.size, other.is_signed) == (sig.start, sig.length, sig.is_signed)
            assert float(other.factor) == pytest.approx(sig.scale) and float(other.offset) == pytest.approx(sig.offset)
            assert float(other.min) == pytest.approx(sig.minimum) and float(other.max) == pytest.approx(sig.maximum)
            assert other.unit == (sig.unit or "")


def test_every_message_and_signal_is_documented():
    nodes = {"TCU", "PLANT", "BENCH", "ECM"}
    assert {n.name for n in C.db.nodes} == nodes and all(n.comment for n in C.db.nodes)
    # (classic frames, cycle times and unique data IDs are the contract's own checks: see the test below)
    # only the provenance is sent once per run; everything else repeats at its cycle or delay time
    assert set(once_per_run()) == {"BenchProvenance", "PlantProvenance", "TcuProvenance"}
    # protocol fields and identifiers: no unit, no value table
    protocol = ("CRC", "AliveCounter", "FreshnessValue", "MAC", "Session", "FrameId", "Code", "Detail")
    for spec in C.messages:
        msg = spec.message
        assert msg.comment and spec.sender in nodes and set(spec.receivers) <= nodes
        for sig in msg.signals:
            assert sig.comment, f"{spec.name}.{sig.name} has no comment"
            assert sig.minimum is not None and sig.maximum is not None
            physical = sig.unit or sig.choices or sig.name in protocol or sig.name in spec.wrap_bits \
                or sig.length == 1 or sig.name.startswith("Membership") or spec.announcement is not None
            assert physical, f"{spec.name}.{sig.name} has neither unit nor value table"


def _broken(name, change):
    """A copy of the contract's database with ``change`` applied to message ``name``."""
    db = copy.deepcopy(C.db)
    change(db.get_message_by_name(name), db)
    return db


def _same_data_id(msg, db):
    msg.dbc.attributes["E2EDataID"].value = C.spec("PlantWheelTorque").data_id


@pytest.mark.parametrize("name, change, says", [
    ("PlantPulses", lambda m, db: setattr(m, "frame_id", 0x800), "not a classic CAN frame"),
    ("TcuStatus", lambda m, db: setattr(m, "is_extended_frame", True), "not a classic CAN frame"),
    ("TcuStatus", lambda m, db: setattr(m, "cycle_time", None), "cyclic but has no GenMsgCycleTime"),
    ("PlantPulses", _same_data_id, "E2E data IDs are not unique"),
])
def test_the_contract_refuses_what_the_design_forbids(name, change, says):
    assert Contract(_broken(name, lambda m, db: None)).by_name.keys() == C.by_name.keys()   # the copy loads
    with pytest.raises(ContractError, match=says):
        Contract(_broken(name, change))


def test_value_tables_match_the_code():
    assert C.choices("TcuStatus", "ShiftPhase") == {p.value: p.name for p in ShiftPhase}
    assert C.choices("TcuStatus", "FaultFlags") == {f.value: f.name for f in FaultFlag}
    assert C.choices("TcuControl", "QualityKind") == {q.value: q.name for q in QualityKind}
    assert C.choices("BenchDriver", "Lever") == {v.value: v.name for v in Lever}
    assert C.choices("TcuTorqueRequest", "RequestType") == {v.value: v.name.rstrip("_") for v in TorqueRequestType}
    assert C.choices("EcmTorqueStatus", "InterventionState") == {v.value: v.name.rstrip("_") for v in InterventionState}


def test_truth_carries_every_model_field():
    from shiftbench.plant import TRUTH_FIELDS
    truth = {s for spec in C.messages if spec.group == "Truth" for s in spec.signals}
    # time travels as the sample index (docs/time.md)
    assert set(TRUTH_FIELDS) - {"t"} <= truth
    for spec in C.messages:
        if spec.group == "Truth":
            assert "SampleIndex" in spec.signals, spec.name
        if spec.host == "PLANT" and spec.group == "Control" and spec.cycle_time is not None:
            assert "PlantCycle" in spec.signals
        if spec.name in ("TcuPressureCmd", "TcuStatus"):
            assert "CycleEcho" in spec.signals


def test_the_engine_controller_is_a_node_of_its_own_whose_frames_the_plant_sends():
    """EcmEngineStatus: the ECM's engine speed and actual engine torque (the one definition of either), a protected
    cyclic frame of every sensor kind's plant cycle, sent by the plant (SimulatedBy) until the ECM is a process."""
    ecm = C.spec("EcmEngineStatus")
    assert (ecm.sender, ecm.host, ecm.group, ecm.cycle_time) == ("ECM", "PLANT", "Control", C.loop_time)
    assert ecm.protected and set(ecm.receivers) == {"TCU", "BENCH"} and "PlantCycle" in ecm.wrap_bits
    assert all("EcmEngineStatus" in C.sensor_frames(kind) for kind in SENSOR_KINDS)
    # its torque status too: the TCU takes both with the plant frames of the cycle they describe
    status = C.spec("EcmTorqueStatus")
    assert (status.sender, status.host, status.group, status.cycle_time) == ("ECM", "PLANT", "Control", C.loop_time)
    assert status.protected and "PlantCycle" in status.wrap_bits and "AckCounter" in status.wrap_bits
    assert all("EcmTorqueStatus" in C.sensor_frames(kind) for kind in SENSOR_KINDS)
    # what the ECM takes: the TCU's torque request (answering a plant cycle) and the driver's inputs
    assert [s.name for s in C.messages if "ECM" in s.receivers and s.secoc is None] == ["TcuTorqueRequest", "BenchDriver"]
    assert "CycleEcho" in C.spec("TcuTorqueRequest").wrap_bits and "AtCycle" in C.spec("BenchDriver").wrap_bits
    assert [s.name for s in C.messages if {"EngineTorque", "EngineSpeed"} & set(s.signals)] == ["EcmEngineStatus"]
    assert {s.host for s in C.messages} == {"PLANT", "TCU", "BENCH"}   # the processes of a bench
    db = copy.deepcopy(C.db)
    db.get_node_by_name("ECM").dbc.attributes["SimulatedBy"].value = "ENGINE"
    with pytest.raises(ContractError, match="SimulatedBy 'ENGINE' is no node"):
        Contract(db)


def test_control_frames_are_protected_with_unique_data_ids():
    protected = {s.name for s in C.messages if s.protected}
    # a secured PDU carries its authentic PDU's E2E header (and the SecOC trailer after it)
    secured = {s.name for s in C.messages if s.secoc is not None}
    assert secured == {"TcuPressureCmdSecured", "TcuTorqueRequestSecured", "BenchShiftRequestSecured",
                       "BenchResetSecuredPlant", "BenchResetSecuredTcu", "BenchDriverSecuredTcu", "BenchDriverSecuredEcm"}
    assert all(C.spec(C.spec(n).secoc.authentic).protected for n in secured)
    # the session announcements carry a MAC instead (docs/contract.md, SecOC): one per node
    announced = {s.name for s in C.messages if s.announcement is not None}
    assert {C.spec(n).sender for n in announced} == {"TCU", "PLANT", "BENCH"} == set(C.announcements)
    assert protected | secured | announced == {s.name for s in C.messages if s.group == "Control"}
    # every frame that changes a node's state travels secured with SecOC on (requests, resets, commands)
    assert {n for n, specs in C.secured.items() for s in specs} == {"TcuPressureCmd", "TcuTorqueRequest",
                                                                    "BenchShiftRequest", "BenchReset", "BenchDriver"}
    assert {C.spec(s.secoc.session).sender for s in C.secured["BenchReset"]} == {"PLANT", "TCU"}
    # one secured PDU per receiver; the engine controller verifies with the session of the process it runs in
    for name in ("TcuPressureCmd", "TcuTorqueRequest", "BenchShiftRequest", "BenchReset", "BenchDriver"):
        receivers = {r for s in C.secured[name] for r in s.receivers} - {"BENCH"}
        assert receivers == set(C.spec(name).receivers) - {"BENCH"}, name
    assert [C.spec(s.secoc.session).sender for s in C.secured["BenchDriver"]] == ["TCU", "PLANT"]
    assert C.spec(C.secured["TcuTorqueRequest"][0].secoc.session).sender == C.spec("EcmTorqueStatus").host == "PLANT"
    # (unique data IDs: the contract refuses a DBC without them, see test_the_contract_refuses_...)


def test_the_identifier_plan_leaves_obd_and_uds_alone():
    """docs/contract.md, Identifiers: no message in 0x7DF-0x7EF (OBD-II/UDS: a foreign log's 0x7E0 request must
    not decode as ours), every message in the range of its kind, the sporadic fault and watchdog frames below
    every cyclic frame of their range."""
    assert [s.name for s in C.messages if 0x7DF <= s.frame_id <= 0x7EF] == []
    ranges = {"Control": (0x100, 0x1FF), "Status": (0x200, 0x2FF), "Truth": (0x400, 0x4FF)}
    for spec in C.messages:
        if spec.group in ranges:
            lo, hi = ranges[spec.group]
            assert lo <= spec.frame_id <= hi and (spec.group != "Status" or spec.sender == "TCU"), spec.name
        elif spec.send_type == "OnStart":
            assert 0x7F0 <= spec.frame_id <= 0x7FF, spec.name
    sporadic = {s.name: s.frame_id for s in C.messages if s.send_type == "Sporadic"}
    assert sporadic == {"PlantCommandState": 0x1F0, "TcuFaultMemory": 0x2F0, "FaultInjection": 0x7F3,
                        "BenchRecordingGap": 0x7F4}
    for name, (group, lo) in {"PlantCommandState": ("Control", 0x100), "TcuFaultMemory": ("Status", 0x200),
                              "FaultInjection": ("Diagnostic", 0x7F0),
                              "BenchRecordingGap": ("Diagnostic", 0x7F0)}.items():
        same_range = [s.frame_id for s in C.messages if s.group == group and lo <= s.frame_id < lo + 0x100
                      and s.send_type != "Sporadic"]
        assert same_range and max(same_range) < sporadic[name], name


def _values(spec, draw_float):
    """Random in-range physical values for the sender's payload of ``spec``."""
    msg = spec.message
    values = {}
    mux_value = None
    if spec.multiplexer:
        mux_value = int(draw_float(0, 1) > 0.5)
        values[spec.multiplexer] = mux_value
    for sig in msg.signals:
        if sig.name not in spec.payload or sig.name == spec.multiplexer:
            continue
        if sig.multiplexer_ids is not None and mux_value not in sig.multiplexer_ids:
            continue
        lo, hi = spec.ranges[sig.name]
        raw = round((draw_float(lo, hi) - sig.offset) / sig.scale)
        values[sig.name] = min(max(raw * sig.scale + sig.offset, lo), hi)
    return values


@settings(max_examples=60, deadline=None, derandomize=True, database=None)   # the same examples every run
@given(st.randoms(use_true_random=False))
def test_every_message_round_trips(rnd):
    sender, receiver = Sender(), Receiver()
    for spec in C.messages:
        values = _values(spec, rnd.uniform)
        frame = receiver.receive(sender.encode(spec.name, values))
        assert frame is not None, (spec.name, dict(receiver.rejects))
        for key, value in values.items():
            sig = spec.message.get_signal_by_name(key)
            assert frame.signals[key] == pytest.approx(value, abs=sig.scale * 1e-6), (spec.name, key)
    assert sender.clamped.total() == 0 and receiver.reject_count() == 0


def test_out_of_range_values_saturate_and_counters_wrap():
    sender, receiver = Sender(), Receiver()
    frame = receiver.receive(sender.encode("EcmEngineStatus", {
        "EngineTorque": 1e6, "EngineSpeed": -500.0, "PlantCycle": 65536 + 7}))
    lo_t, hi_t = C.spec("EcmEngineStatus").ranges["EngineTorque"]
    assert frame.signals["EngineTorque"] == pytest.approx(hi_t)
    assert frame.signals["EngineSpeed"] == pytest.approx(C.spec("EcmEngineStatus").ranges["EngineSpeed"][0])
    assert frame.signals["PlantCycle"] == 7
    frame = receiver.receive(sender.encode("PlantPressures", {
        "PressureC1": -50.0, "PressureC2": float("inf"), "PlantCycle": 65536 + 8}))
    assert frame.signals["PressureC1"] == 0.0
    assert frame.signals["PressureC2"] == pytest.approx(C.spec("PlantPressures").ranges["PressureC2"][1])
    assert frame.signals["PlantCycle"] == 8
    assert sender.clamped["EcmEngineStatus"] == 2 and sender.clamped["PlantPressures"] == 2
    with pytest.raises(ContractError, match="not a number"):
        sender.encode("PlantPressures", {"PressureC1": math.nan, "PressureC2": 0, "PlantCycle": 0})
    with pytest.raises(ContractError, match="no signal"):
        sender.encode("TcuPressureCmd", {"P_d1": 0, "P_d2": 0, "ActivePair": 1, "CycleEcho": 0, "P_d3": 1})
    with pytest.raises(ContractError, match="cannot encode"):
        sender.encode("TcuPressureCmd", {"P_d1": 0})
    with pytest.raises(ContractError, match="no message"):
        sender.encode("NoSuchFrame", {})


def test_bad_frames_are_rejected_and_counted_never_raise():
    sender = Sender()
    rx = Receiver(names=["PlantPulses", "TcuStatus"])
    pulses, status_spec = C.spec("PlantPulses"), C.spec("TcuStatus")
    good = sender.encode("PlantPulses", {"PulsesInputShaft": 1, "PulsesOutputShaft": 2, "PlantCycle": 3})
    assert rx.receive(good).name == "PlantPulses"
    unknown = 0x7AB
    assert unknown not in C.by_id
    rnd = random.Random(1)
    bad = [
        can.Message(arbitration_id=unknown, data=b"\x00" * 8, is_extended_id=False),
        can.Message(arbitration_id=pulses.frame_id, data=bytes(good.data[:5]), is_extended_id=False),    # short
        can.Message(arbitration_id=pulses.frame_id, data=bytes(good.data) + b"\x00", is_extended_id=False, is_fd=True),
        # the right bytes as a CAN FD frame: not the frame format the DBC gives the message
        can.Message(arbitration_id=pulses.frame_id, data=bytes(good.data), is_extended_id=False, is_fd=True),
        can.Message(arbitration_id=pulses.frame_id, is_remote_frame=True, dlc=8, is_extended_id=False),
        can.Message(arbitration_id=pulses.frame_id, data=bytes(good.data), is_extended_id=True),
        can.Message(arbitration_id=pulses.frame_id, is_error_frame=True),
    ]
    garbage = [can.Message(arbitration_id=pulses.frame_id, data=bytes(rnd.getrandbits(8) for _ in range(8)),
                           is_extended_id=False) for _ in range(50)]
    bad += garbage
    # an unprotected frame whose phase is not in its value table: all ones in the DBC's ShiftPhase bits
    status = sender.encode("TcuStatus", {"CycleEcho": 0, "Gear": 1, "TargetGear": 1, "ShiftPhase": 0,
                                         "Trigger1": 0, "Trigger2": 0, "Trigger3": 0, "FaultFlags": 0,
                                         "RequestEcho": 0, "w_2d": 0.0, "SafeState": 0}).data
    phase = status_spec.message.get_signal_by_name("ShiftPhase")
    assert phase.byte_order == "little_endian" and (1 << phase.length) - 1 not in C.choices("TcuStatus", "ShiftPhase")
    word = int.from_bytes(status, "little") | ((1 << phase.length) - 1) << phase.start
    bad.append(can.Message(arbitration_id=status_spec.frame_id, is_extended_id=False,
                           data=word.to_bytes(len(status), "little")))
    accepted = [m for m in bad if rx.receive(m) is not None]
    # a random payload carries a valid CRC8 with probability 1/256: the only way garbage gets through,
    # and every payload without one is a WRONGCRC (here 49 of the 50)
    valid_crc = [m for m in garbage if crc_ok(m.data, pulses.data_id)]
    assert all(m in valid_crc for m in accepted)
    assert rx.rejects["PlantPulses"][RejectReason.WRONGCRC] == len(garbage) - len(valid_crc) > 0
    assert rx.reject_count() == len(bad) - len(accepted)
    assert rx.rejects[f"0x{unknown:X}"][RejectReason.UNKNOWN_ID] == 1
    assert rx.rejects["PlantPulses"][RejectReason.DLC] == 2 and rx.rejects["PlantPulses"][RejectReason.FORMAT] == 1
    assert rx.rejects["TcuStatus"][RejectReason.RANGE] == 1
    # frames of known messages this node does not consume are ignored, not rejected
    assert rx.receive(sender.encode("TcuPressureCmd", {"P_d1": 1, "P_d2": 2, "ActivePair": 1, "CycleEcho": 3})) is None
    assert rx.ignored == 1 and rx.reject_count() == len(bad) - len(accepted)


@pytest.mark.parametrize("kind", SENSOR_KINDS)
def test_bus_load_budget(kind):
    """The control set of every sensor kind -- its plant sensor frames, the command, the request -- within 20 %."""
    assert frame_bits(8) == 135 and frame_bits(0) == 47 + 8  # Davis et al. 2007: 55 + 10 s worst case
    for secoc in (False, True):
        control = C.control_set(kind, secoc)
        assert {"TcuPressureCmdSecured" if secoc else "TcuPressureCmd", "PlantPressures", "EcmEngineStatus"} <= set(control)
        assert all(C.spec(n).group == "Control" for n in control)
        expected = sum(spec_bits(C.spec(n)) / C.spec(n).period for n in control) / 500_000
        loads = group_loads(kind, secoc=secoc)
        assert loads["Control"] == pytest.approx(expected)
        assert loads["Control"] <= LOAD_LIMIT == 0.20
        assert loads["Status"] > 0 and loads["Truth"] > loads["Control"]
    # either the classic command or its secured FD frame is on the bus, never both
    names = {secoc: {row[0] for row in message_loads(kind=kind, secoc=secoc)} for secoc in (False, True)}
    assert "TcuPressureCmd" in names[False] - names[True] and "TcuPressureCmdSecured" in names[True] - names[False]
    assert {"BenchShiftRequest", "BenchShiftRequestSecured"} & names[False] == {"BenchShiftRequest"}


def test_can_fd_frame_bits():
    """ISO 11898-1:2015 CAN FD, 11-bit ID: 34 nominal-rate bits (17 before the bit-rate switch, at most 4
    stuff bits among them, 13 after the CRC); the data phase has ESI, DLC, the data, the rest of the
    dynamic stuff bits (floor((21 + 8 s)/4) in all), the stuff count and CRC-17 (CRC-21 above 16 bytes)
    with one fixed stuff bit per 4 bits."""
    assert fd_frame_bits(12) == 34 + 5 + 96 + (117 // 4 - 4) + 4 + 17 + 6 == 187
    assert fd_frame_bits(20) == 34 + 5 + 160 + (181 // 4 - 4) + 4 + 21 + 7
    secured = C.spec("TcuPressureCmdSecured")
    assert secured.fd and secured.brs and C.data_bitrate == 2_000_000
    # 34 bits at 500 kbit/s and 153 at 2 Mbit/s: shorter than the classic 8-byte frame it replaces (135)
    assert spec_bits(secured) == pytest.approx(34 + 153 / 4) and spec_bits(secured) < frame_bits(8)


def test_busload_cli(capsys, tmp_path):
    import json
    assert main(["busload"]) == 0
    out = capsys.readouterr().out
    for kind in SENSOR_KINDS:
        g = group_loads(kind)
        assert f"{kind:<12} {g['Control'] * 100:>9.2f} {g['Status'] * 100:>9.2f} {g['Truth'] * 100:>9.2f}" in out
    assert main(["busload", "--sensors", "edge-time", "--json", "--bitrate", "1000000"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert list(data["sensor_kinds"]) == ["edge-time"]
    assert data["sensor_kinds"]["edge-time"]["control"] == pytest.approx(group_loads("edge-time", 1_000_000)["Control"])
    assert "PlantPulses" not in {m["name"] for m in data["messages"]}   # another kind's frames are not counted
    assert main(["busload", "--secoc", "on", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["secoc"] and all(data["sensor_kinds"][k]["control"] == pytest.approx(group_loads(k, secoc=True)["Control"])
                                 for k in SENSOR_KINDS)
    assert {"TcuPressureCmdSecured", "PlantSecOCSession"} <= {m["name"] for m in data["messages"]}
    assert "TcuPressureCmd" not in {m["name"] for m in data["messages"]}
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ nonsense")
    assert main(["busload", "--dbc", str(bad)]) == 2
    assert "not a valid DBC" in capsys.readouterr().err


def test_dbc_loads_as_package_data(tmp_path):
    """The contract loads through package resources, as from a wheel: lay out only what the wheel ships
    (the modules and the package-data globs of pyproject.toml) away from the source tree."""
    import pathlib
    import shutil
    from shiftbench.params import read_toml
    root = pathlib.Path(__file__).resolve().parents[1]
    cfg = read_toml(root / "pyproject.toml")["tool"]["setuptools"]
    target = tmp_path / "site" / "shiftbench" / "dbc"
    target.mkdir(parents=True)
    for f in (root / cfg["package-dir"]["shiftbench"]).glob("*.py"):   # the package root the contract imports
        shutil.copy(f, target.parent)
    source = root / cfg["package-dir"]["shiftbench.dbc"]
    for pattern in ["*.py"] + cfg["package-data"]["shiftbench.dbc"]:
        for f in source.glob(pattern):
            shutil.copy(f, target)
    code = "from shiftbench.dbc import contract; c = contract(); print(len(c.messages), c.source)"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(tmp_path / "site"), "PATH": "/usr/bin:/bin"})
    count, where = out.stdout.split()
    assert int(count) == len(C.messages) and where.startswith(str(target))


@pytest.mark.parametrize("name", ["contract.md", "parameters.md"])
def test_generated_doc_tables_are_the_code(name):
    """docs/contract.md's signal tables are the DBC, docs/parameters.md's the parameter sets
    (regenerate: python -m shiftbench.tools.docgen --docs docs)."""
    import pathlib
    from shiftbench.tools.docgen import SECTIONS
    heading, generate = SECTIONS[name]
    doc = (pathlib.Path(__file__).resolve().parents[1] / "docs" / name).read_text()
    assert heading in doc and heading + doc.split(heading, 1)[1] == generate()


def test_contract_doc_states_the_bus_load():
    import pathlib
    doc = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "contract.md").read_text()
    for kind in SENSOR_KINDS:
        g = group_loads(kind)
        assert f"| {kind} | {g['Control'] * 100:.2f} % | {g['Status'] * 100:.2f} % | {g['Truth'] * 100:.2f} % |" in doc
        g = group_loads(kind, secoc=True)
        assert f"| {kind} | {g['Control'] * 100:.2f} % | {g['Status'] * 100:.2f} % | {g['Truth'] * 100:.2f} % |" in \
            doc.split("SecOC on (`shiftbench busload --secoc on`", 1)[1]


@settings(max_examples=30, deadline=None, derandomize=True, database=None)   # the same examples every run
@given(st.randoms(use_true_random=False))
def test_our_codecs_write_and_read_the_bytes_cantools_does(rnd):
    """The compiled per-message codec, Layout.pack and GroupPacker against cantools' own encoder and
    decoder, every message: the same bytes, the same values of the same types."""
    from shiftbench.dbc.codec import compile_decoder
    from shiftbench.dbc.e2e import protect
    from shiftbench.dbc.vector import GroupPacker, Layout
    sender = Sender()
    for spec in C.messages:
        values = _values(spec, rnd.uniform)
        header = {"CRC": 0, "AliveCounter": sender.counters[spec.name]} if spec.protected else {}
        expected = bytearray(spec.message.encode({**values, **header}, scaling=True, padding=False, strict=True))
        if spec.protected:
            protect(expected, spec.data_id, header["AliveCounter"])
        frame = sender.encode(spec.name, values)
        assert bytes(frame.data) == bytes(expected), spec.name
        assert (frame.is_fd, frame.bitrate_switch) == (spec.fd, spec.brs), spec.name
        layout = Layout(spec.message)
        if not layout.vectorised:   # the CAN FD frames (longer than one 64-bit word) go through cantools
            assert spec.fd and spec.length > 8, spec.name
            continue
        if spec.multiplexer is None:
            decoded = compile_decoder(spec)(bytes(expected))
            reference = spec.message.decode(bytes(expected), decode_choices=False, scaling=True)
            assert decoded == reference and [type(v) for v in decoded.values()] == \
                [type(reference[k]) for k in decoded], spec.name
        columns = {k: np.array([v, v]) for k, v in {**values, **header}.items()}
        plain = bytes(spec.message.encode({**values, **header}, scaling=True, padding=False, strict=True))
        assert layout.pack(columns, 2).tobytes() == plain * 2, spec.name
    # the plant's group of truth frames, cut from one matrix of values in one pass
    truth = [spec for spec in C.messages if spec.group == "Truth"]
    index = rnd.randrange(0, 65536)
    row, expected = {}, []
    for spec in truth:
        values = {**_values(spec, rnd.uniform), "SampleIndex": index}
        row.update(values)
        expected.append(bytes(spec.message.encode(values, scaling=True, padding=False, strict=True)))
    sources = sorted(row)
    # a wrap-around counter is taken modulo its width, as the Sender does
    matrix = np.array([[row[k] + (65536 if k == "SampleIndex" else 0) for k in sources]])
    frames = GroupPacker((spec.message for spec in truth), sources, {"SampleIndex": 16}).pack(matrix)
    assert [bytes(f[0]) for f in frames] == expected
