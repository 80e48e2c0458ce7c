"""UDS diagnostics (docs/diagnostics.md): every service answers a udsoncan client, in lockstep and over the hub.

The lockstep bench is plant + TCU on the in-process shared bus: a 1-2 upshift, and a
plant frame the TCU stops hearing for 12 cycles (its receive filter: a deterministic
loss) so that the fault memory holds a healed entry with its freeze frame; then the
plant stops and the TCU's loop keeps serving its bus for the tester.
"""
import re
import struct
import threading
import time

import can
import pytest
from udsoncan import Request, services
from udsoncan.exceptions import NegativeResponseException

from shiftbench.dbc import contract
from shiftbench.dbc.diagnostics import identifiers, security_key
from shiftbench.dbc.enums import ShiftPhase
from shiftbench.port import Port
from shiftbench.tcu.diagnostics import DiagnosticServer, dtc_of
from shiftbench.tcu.node import consumed_frames
from shiftbench.tcu.safety import Monitor, dtc
from shiftbench.tools.cli import main
from shiftbench.tools.running.children import Child
from shiftbench.tools.running.lockstep import VirtualBuses, run_lockstep
from shiftbench.tools.running.scenario import load_setup
from shiftbench.tools.running.simulation import PLANT_CONSUMES, send_shift_request
from shiftbench.tools.running.tester import open_tester

IDS = identifiers()
C = contract()
CYCLES, SHIFT_AT, LOSS = 220, 31, (170, 182)   # the loss: PlantPressures unheard by the TCU in cycles 170..181
LOST = "PlantPressures"
CODE = dtc(Monitor.FrameLost, C.spec(LOST).frame_id)


def _filters(names, extra=()):
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False}
            for i in [C.spec(n).frame_id for n in names] + list(extra)]


@pytest.fixture(scope="module")
def bench():
    """(TCU node, tester client, a bus for raw frames) of a lockstep bench after its shift; the TCU serves its bus from a thread (it
    answers the cycle the plant published last, CYCLES, first)."""
    setup = load_setup()
    consumed = consumed_frames(setup.scenario.estimator)
    with VirtualBuses("diag") as buses:
        ids = lambda names: [C.spec(n).frame_id for n in names]   # noqa: E731
        truth_out = buses.bus("truth", consumes=ids(()))
        truth_in = buses.bus("truth", consumes=ids(consumed))
        plant_bus = buses.bus(consumes=ids(PLANT_CONSUMES))
        tcu_bus = buses.bus(consumes=ids(consumed) + [IDS.request, IDS.functional])
        bench_bus = buses.bus(consumes=ids(()))
        tester_bus = buses.bus(consumes=[IDS.response])
        functional_bus = buses.bus(consumes=[IDS.response])   # raw ISO-TP frames beside the tester
        plant = setup.plant_node(Port(plant_bus, PLANT_CONSUMES, truth_bus=truth_out))
        tcu = setup.tcu_node(Port(tcu_bus, consumed), truth_source=truth_in)
        send_shift_request(Port(bench_bus, ()), SHIFT_AT)
        cycle = iter(range(1, CYCLES + 1))

        def after():
            k = next(cycle)
            if k == LOSS[0]:
                tcu_bus.set_filters(_filters([n for n in consumed if n != LOST], (IDS.request, IDS.functional)))
            elif k == LOSS[1]:
                tcu_bus.set_filters(_filters(consumed, (IDS.request, IDS.functional)))
        run_lockstep(plant, [tcu], CYCLES, after)
        stop = threading.Event()
        serving = threading.Thread(target=lambda: [tcu.service(0.005) for _ in iter(stop.is_set, True)])
        serving.start()
        try:
            with open_tester(tester_bus, timeout=5.0) as client:
                yield tcu, client, functional_bus
        finally:
            stop.set()
            serving.join()


def _refused(call, nrc):
    with pytest.raises(NegativeResponseException) as info:
        call()
    assert info.value.response.code == nrc, info.value.response.code_name


def test_identification_and_live_values(bench):
    tcu, client, _ = bench
    from shiftbench import __version__
    values = client.read_data_by_identifier([0xF188, 0xF197, 0xF1A0, 0xF1A1]).service_data.values
    assert values == {0xF188: f"shiftbench {__version__}", 0xF197: "shiftbench TCU",
                      0xF1A0: tcu.cal.summary()["sha256"], 0xF1A1: "hybrid/accel/true"}
    meas, commands, status = tcu.last
    live = client.read_data_by_identifier([0x0100, 0x0101, 0x0103, 0x0110, 0x0121, 0x0122]).service_data.values
    assert live[0x0100] == CYCLES and live[0x0101] == 2 and live[0x0103] == ShiftPhase.DONE
    assert live[0x0110] == struct.unpack(">f", struct.pack(">f", meas.w_1))[0] and meas.w_1 > 50
    assert live[0x0121] == pytest.approx(meas.P_c2, rel=1e-6) and live[0x0121] > 200
    assert live[0x0122] == pytest.approx(commands.P_d1, abs=1e-4)
    assert client.read_data_by_identifier(0x0130).service_data.values[0x0130] == tcu.cal.fill_time


def test_the_fault_memory_with_status_bits_and_freeze_frame_then_cleared(bench):
    tcu, client, _ = bench
    entry = tcu.safety.memory.entries[CODE]
    assert not entry.active and LOSS[0] < entry.first < LOSS[1]   # set by the loss, healed since
    dtcs = client.get_dtc_by_status_mask(0xFF).service_data.dtcs
    assert [d.id for d in dtcs] == [dtc_of(CODE)] == [0x111200]
    status = dtcs[0].status
    assert (status.test_failed, status.pending, status.confirmed, status.test_failed_since_last_clear) == \
        (False, True, True, True)
    assert client.get_dtc_by_status_mask(0x01).service_data.dtcs == []   # none failing now
    assert client.get_number_of_dtc_by_status_mask(0x08).service_data.dtc_count == 1
    snap = client.get_dtc_snapshot_by_dtc_number(dtc_of(CODE), IDS.freeze_record).service_data.dtcs[0].snapshots
    frame = {s.did: s.data for s in snap}
    assert frame[0x0100] == entry.first and frame[0x0101] == 2 and set(frame) == set(IDS.freeze_dids)
    _refused(lambda: client.get_dtc_snapshot_by_dtc_number(0x999900, 1), 0x31)
    client.clear_dtc()
    assert client.get_dtc_by_status_mask(0xFF).service_data.dtcs == [] and tcu.safety.memory.entries == {}
    client.clear_dtc()   # an empty memory cleared: positive
    _refused(lambda: client.clear_dtc(dtc_of(CODE)), 0x31)   # one DTC that is not in the memory


def test_writing_a_cell_needs_the_extended_session_and_security_access(bench):
    tcu, client, _ = bench
    negative = tcu.diagnostics.server.negative.copy()
    _refused(lambda: client.write_data_by_identifier(0x2100, 0.35), 0x7F)           # default session
    client.change_session(3)
    _refused(lambda: client.write_data_by_identifier(0x2100, 0.35), 0x33)           # locked
    _refused(lambda: client.start_routine(0x0201), 0x33)
    _refused(lambda: client.send_request(Request(services.SecurityAccess, subfunction=2, data=bytes(4))), 0x24)
    client.unlock_security_access(1)
    client.write_data_by_identifier(0x2100, 0.35)
    assert tcu.cal.fill_time == 0.35 and tcu.adaptation.calibration().fill_time == 0.35
    assert client.read_data_by_identifier(0x2100).service_data.values[0x2100] == 0.35
    _refused(lambda: client.write_data_by_identifier(0x2100, 20.0), 0x31)           # above fill_time's bound
    _refused(lambda: client.send_request(Request(services.WriteDataByIdentifier, data=b"\x21\x00\x01")), 0x13)
    _refused(lambda: client.write_data_by_identifier(0x0101, 1), 0x31)              # not a cell
    assert tcu.cal.fill_time == 0.35
    counted = tcu.diagnostics.server.negative - negative
    assert counted == {"ServiceNotSupportedInActiveSession": 1, "SecurityAccessDenied": 2, "RequestSequenceError": 1,
                       "RequestOutOfRange": 2, "IncorrectMessageLengthOrInvalidFormat": 1}
    # routines: a test shift is queued for the next cycle, the adaptation memory reset
    tcu.adaptation.memory["C2"] = tcu.adaptation.learned.__class__(0.31, 1.1, 3)
    client.start_routine(0x0201)
    assert (tcu.adaptation.learned.fill_time, tcu.adaptation.learned.friction, tcu.adaptation.learned.shifts) == \
        (0.35, 1.0, 0)
    client.start_routine(0x0202, b"\x01")
    assert tcu._request == (1, tcu._request_echo, CYCLES + 1)
    assert client.get_routine_result(0x0202).service_data.routine_status_record == bytes([ShiftPhase.DONE, 2])
    _refused(lambda: client.start_routine(0x0202, b"\x07"), 0x31)
    _refused(lambda: client.start_routine(0x0999), 0x31)
    # ECUReset: the default session again, security locked
    client.ecu_reset(1)
    assert client.read_data_by_identifier(0xF186).service_data.values[0xF186] == 1
    _refused(lambda: client.write_data_by_identifier(0x2100, 0.3), 0x7F)
    tcu._request = None


def test_wrong_requests_are_refused_and_counted(bench):
    tcu, client, _ = bench
    before = client.read_data_by_identifier(0x0140).service_data.values[0x0140]
    _refused(lambda: client.send_request(Request(services.ReadDataByIdentifier, data=b"\x12\x34")), 0x31)  # no DID
    _refused(lambda: client.send_request(Request(services.ReadDataByIdentifier, data=b"\x01\x01" * 9)), 0x13)
    _refused(lambda: client.send_request(Request(services.ControlDTCSetting, subfunction=1)), 0x11)
    _refused(lambda: client.change_session(2), 0x12)
    _refused(lambda: client.ecu_reset(2), 0x12)
    _refused(lambda: client.send_request(Request(services.TesterPresent, subfunction=0, data=b"\x00")), 0x13)
    client.tester_present()
    assert client.read_data_by_identifier(0x0140).service_data.values[0x0140] == before + 6


def test_functional_requests_over_iso_tp(bench):
    """0x7DF single frames: TesterPresent answered on 0x7E9, suppressed not; an unknown DID gets no NRC."""
    tcu, client, bus = bench
    while bus.recv(0.0) is not None:   # what earlier tests' transfers left on 0x7E9
        pass

    def send(*payload):
        bus.send(can.Message(arbitration_id=IDS.functional, is_extended_id=False,
                             data=bytes([len(payload), *payload]).ljust(8, b"\xCC")))
    send(0x3E, 0x00)
    assert bytes(bus.recv(5.0).data[:3]) == b"\x02\x7E\x00"
    send(0x3E, 0x80)           # suppressPosRspMsgIndicationBit: no response
    send(0x22, 0x12, 0x34)     # requestOutOfRange is not sent for a functional request
    send(0x22, 0x01, 0x01)     # the next frame on 0x7E9 is this one's answer: gear 2
    assert bytes(bus.recv(5.0).data[:5]) == b"\x04\x62\x01\x01\x02"


def test_security_access_locks_out_after_invalid_keys():
    """Bus-free, on a clock the test sets: three invalid keys, then no seed until the lock-out has passed."""
    now = [0.0]
    server = DiagnosticServer(_bare_tcu(), IDS, clock=lambda: now[0], seeds=lambda n: bytes(range(1, n + 1)))

    def ask(service, sub, data=b""):
        return server.handle(Request(service, subfunction=sub, data=data).get_payload())
    assert ask(services.DiagnosticSessionControl, 3)[0] == 0x50
    for attempt in range(3):
        assert ask(services.SecurityAccess, 1) == b"\x67\x01\x01\x02\x03\x04"
        assert ask(services.SecurityAccess, 2, b"\x00" * 4) == bytes([0x7F, 0x27, 0x35 if attempt < 2 else 0x36])
    now[0] = 4.5
    assert ask(services.TesterPresent, 0) == b"\x7E\x00"   # keeps the extended session (S3)
    now[0] = 9.0
    assert ask(services.SecurityAccess, 1) == b"\x7F\x27\x37"
    assert ask(services.ECUReset, 1) == b"\x51\x01" and ask(services.DiagnosticSessionControl, 3)[0] == 0x50
    assert ask(services.SecurityAccess, 1) == b"\x7F\x27\x37"   # neither a reset nor a new session ends it
    now[0] = 10.5
    key = security_key(IDS, b"\x01\x02\x03\x04")
    assert ask(services.SecurityAccess, 1)[2:] == b"\x01\x02\x03\x04" and ask(services.SecurityAccess, 2, key) == b"\x67\x02"
    other = DiagnosticServer(_bare_tcu(), IDS.with_secret("another workshop"), clock=lambda: now[0],
                             seeds=lambda n: bytes(range(1, n + 1)))
    other.handle(b"\x10\x03"), other.handle(b"\x27\x01")
    assert other.handle(b"\x27\x02" + key) == b"\x7F\x27\x35"   # the shipped secret's key: invalid there
    # functional requests: a suppressed TesterPresent and an unknown identifier get no response at all
    assert server.handle(b"\x3E\x80", functional=True) is None
    assert server.handle(b"\x22\x12\x34", functional=True) is None
    assert server.handle(b"\x22\x12\x34") == b"\x7F\x22\x31"
    # S3: a non-default session ends 5 s after the last request, security with it
    now[0] = 16.0
    assert server.handle(b"\x22\xF1\x86") == b"\x62\xF1\x86\x01"


def _bare_tcu():
    """A TCU before its first cycle, for the bus-free server."""
    setup = load_setup()
    with VirtualBuses("diag-bare") as buses:
        node = setup.tcu_node(Port(buses.bus(consumes=[]), consumed_frames("true")))
    return node


def test_diag_over_the_hub_in_real_time(hub, capsys):
    """`shiftbench diag` against a real-time TCU process on the hub: identification, a cell written, an NRC line."""
    tcu = Child("tcu", ["tcu", "--interface", "remote", "--channel", hub, "--mode", "realtime", "--rt-priority", "0"])
    bus = ["--interface", "remote", "--channel", hub]
    try:
        tcu.wait_for("^tcu: ready", 60)
        assert main(["diag", *bus, "read", "EcuSoftwareNumber", "Gear", "CalFillTime"]) == 0
        out = capsys.readouterr().out
        assert re.search(r"EcuSoftwareNumber \(0xF188\) = shiftbench \d", out) and "Gear (0x0101) = 1" in out, out
        assert "CalFillTime (0x2100) = 0.3 s" in out, out
        assert main(["diag", *bus, "write", "CalFillTime", "0.32"]) == 2
        assert "negative response to WriteDataByIdentifier: ServiceNotSupportedInActiveSession (NRC 0x7F)" in \
            capsys.readouterr().err
        assert main(["diag", *bus, "--unlock", "write", "CalFillTime", "0.32"]) == 0
        assert "CalFillTime (0x2100) = 0.32 s" in capsys.readouterr().out
        assert main(["diag", *bus, "dtc"]) == 0 and "0 DTCs" in capsys.readouterr().out
        assert main(["diag", *bus, "session", "default"]) == 0   # locked again (else it stays unlocked for S3)
        assert main(["diag", *bus, "--secret", "wrong", "unlock"]) == 2
        assert "InvalidKey (NRC 0x35)" in capsys.readouterr().err
    finally:
        assert tcu.stop() == 0
    assert re.match(r"tcu: diagnostics: \d+ requests, 2 negative responses \(1 InvalidKey, "
                    r"1 ServiceNotSupportedInActiveSession\)", tcu.last("tcu: diagnostics")), tcu.lines


def test_diag_without_a_tcu_is_one_line(capsys):
    assert main(["diag", "--interface", "virtual", "--channel", "no-tcu-here", "--timeout", "0.2", "read", "Gear"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("shiftbench diag: error: no response from the TCU") and err.count("\n") == 1, err
    assert main(["diag", "--interface", "virtual", "--channel", "x", "read", "NoSuchDid"]) == 2
    assert "unknown identifier 'NoSuchDid'" in capsys.readouterr().err


def test_the_docs_table_every_identifier_and_routine():
    """docs/diagnostics.md lists each DID and routine of dbc/diagnostics.toml with its name, and no other."""
    import pathlib
    text = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "diagnostics.md").read_text(encoding="utf-8")
    rows = dict(re.findall(r"^\| 0x([0-9A-F]{4}) \| (\w+) \|", text, re.M))
    assert rows == {f"{i:04X}": d.name for i, d in IDS.dids.items()} | {f"{i:04X}": r.name
                                                                       for i, r in IDS.routines.items()}
    assert sum(1 for d in IDS.dids.values() if d.cell) == 8


def _commands_of_a_shift(tester_reads):
    """The TCU's commands of each cycle of a lockstep 1-2 upshift (80 cycles); with ``tester_reads``, a tester
    thread reads six live identifiers over and over and the TCU serves one request more after every cycle."""
    setup = load_setup()
    consumed = consumed_frames(setup.scenario.estimator)
    commands = []
    with VirtualBuses("diag-quiet") as buses:
        ids = lambda names: [C.spec(n).frame_id for n in names]   # noqa: E731
        truth_out, truth_in = buses.bus("truth", consumes=ids(())), buses.bus("truth", consumes=ids(consumed))
        plant_bus = buses.bus(consumes=ids(PLANT_CONSUMES))
        tcu_bus = buses.bus(consumes=ids(consumed) + [IDS.request, IDS.functional])
        bench_bus, tester_bus = buses.bus(consumes=ids(())), buses.bus(consumes=[IDS.response])
        plant = setup.plant_node(Port(plant_bus, PLANT_CONSUMES, truth_bus=truth_out))
        tcu = setup.tcu_node(Port(tcu_bus, consumed), truth_source=truth_in)
        send_shift_request(Port(bench_bus, ()), 10)
        server, done, stop = tcu.diagnostics.server, [], threading.Event()

        def poll():
            with open_tester(tester_bus, timeout=5.0) as client:
                while not stop.is_set():
                    client.read_data_by_identifier([0x0101, 0x0103, 0x0110, 0x0111, 0x0120, 0x0121])
                    done.append(1)

        tester = threading.Thread(target=poll) if tester_reads else None

        def after():
            commands.append((tcu.last[1].P_d1, tcu.last[1].P_d2, int(tcu.last[2].phase)))
            target = server.requests + 1
            deadline = time.monotonic() + 10
            while tester is not None and server.requests < target and time.monotonic() < deadline:
                tcu.service(0.002)   # the tester's next request, between two plant cycles
        if tester is not None:
            tester.start()
        try:
            run_lockstep(plant, [tcu], 80, after)
        finally:
            stop.set()
            while tester is not None and tester.is_alive():
                tcu.service(0.01)   # the request in flight answered, so the tester ends
    return commands, server.requests


def test_diagnostic_traffic_changes_no_command():
    """A shift with a tester reading live values between every two cycles commands what one without does."""
    quiet, none = _commands_of_a_shift(False)
    polled, served = _commands_of_a_shift(True)
    assert none == 0 and served >= 80
    assert {phase for *_, phase in quiet} >= {ShiftPhase.FILL, ShiftPhase.TORQUE, ShiftPhase.SPEED}
    assert polled == quiet


def test_an_identifier_file_the_tcu_cannot_serve_is_refused(tmp_path, capsys):
    import dataclasses

    from shiftbench.dbc.diagnostics import DataIdentifier
    from shiftbench.errors import ParameterError
    bad = dataclasses.replace(IDS, dids={**IDS.dids, 0x2200: DataIdentifier(0x2200, "CalNope", ">d", 8, cell="nope"),
                                         0x0150: DataIdentifier(0x0150, "OilTemperature", ">f", 4)})
    with pytest.raises(ParameterError, match=r"without a value in the TCU: CalNope \(cell nope\), OilTemperature"):
        DiagnosticServer(_bare_tcu(), bad)
    path = tmp_path / "ids.toml"
    path.write_text("[transport]\nrequest = 0x7E1\n")
    assert main(["tcu", "--interface", "virtual", "--channel", "no-plant", "--diag-identifiers", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ids.toml: not a diagnostics identifier file (no 'session' in it)" in err, err
