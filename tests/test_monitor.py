"""shiftbench monitor: a lockstep run's frames onto python-can's virtual bus, the app read with textual's headless pilot.

The frames carry the schedule of the lockstep run (a cyclic message's n-th frame at n times its DBC cycle time,
kept by the sending virtual bus), so rates and cycle-time violations are the run's, whatever the machine's load.
"""
import asyncio
import collections
import itertools
import time

import can
import pytest
from textual.widgets import DataTable, Static

from shiftbench.dbc import contract
from shiftbench.tools.cli import main
from shiftbench.tools.running.monitor import BusView, MonitorApp
from shiftbench.tools.running.scenario import Scenario
from shiftbench.tools.running.simulation import simulate

_channels = itertools.count()
DT = 0.016


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A default hybrid run (logged) and its frames in log order, each stamped on the run's schedule."""
    log = tmp_path_factory.mktemp("monitor") / "run.blf"
    result = simulate(Scenario(), log=log)
    c = contract()
    engine = c.spec("EcmEngineStatus").frame_id   # one a plant cycle: its count is the cycle under way
    seen = collections.Counter()
    frames = []
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            spec = c.by_id.get(msg.arbitration_id)
            period = spec.cycle_time if spec is not None else None
            # cyclic: its n-th frame at n periods; the rest (provenance, the request) at the cycle under way
            msg.timestamp = seen[msg.arbitration_id] * period if period else seen[engine] * DT
            seen[msg.arbitration_id] += 1
            frames.append(msg)
    return result, frames


def _cycles(frames, n):
    """The frames of the first ``n`` plant cycles (up to the n-th TcuStatus, the TCU's answer to cycle n-1)."""
    status = contract().spec("TcuStatus").frame_id
    out, answered = [], 0
    for msg in frames:
        out.append(msg)
        answered += msg.arbitration_id == status
        if answered == n:
            break
    return out


def _show(frames, view=None):
    """Send ``frames`` onto a fresh virtual channel, let the app take them all into ``view`` (default: a BusView
    without SecOC key); (state line, message rows, fault rows)."""
    channel = f"test-monitor-{next(_channels)}"

    async def drive():
        with can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as sender, \
                can.Bus(interface="virtual", channel=channel) as bus:
            app = MonitorApp(bus, view or BusView(contract()), interval=None)
            async with app.run_test() as pilot:
                for msg in frames:
                    sender.send(msg)
                taken = 0
                while taken < len(frames):
                    got = app.poll()
                    assert got, "frames sent but none queued"
                    taken += got
                await pilot.pause()
                table = app.query_one("#messages", DataTable)
                rows = {key.value: table.get_row(key) for key in table.rows}
                faults = app.query_one("#faults", DataTable)
                return str(app.query_one("#state", Static).content), rows, [faults.get_row(k) for k in faults.rows]
    return asyncio.run(drive())


def _phase(value):
    return contract().choices("TcuStatus", "ShiftPhase")[int(value)]


def test_the_widgets_show_gear_phase_request_and_rates_of_the_run(run):
    result, frames = run
    state, rows, faults = _show(frames)
    last = len(result.phase) - 1
    assert state.startswith(f"gear {result.tcu_gear} -> 2, phase {_phase(result.phase[-1])}, safe state NoFault, "
                            f"cycle {last}")
    assert "request 1: gear 2 at cycle 31" in state
    counts = collections.Counter(m.arbitration_id for m in frames)
    c = contract()
    for name, rate in (("TcuPressureCmd", "62.5"), ("EcmEngineStatus", "62.5"), ("TcuStatus", "62.5"),
                       ("TruthSpeeds1", "250.0")):
        message, fid, count, shown, violations, e2e, secoc = rows[name]
        assert (fid, count, shown, violations, e2e) == (f"0x{c.spec(name).frame_id:03X}",
                                                        counts[c.spec(name).frame_id], rate, 0, 0), name
    assert faults == []   # a clean run: nothing in the fault memory


def test_mid_shift_the_phase_is_the_one_the_run_had_then(run):
    result, frames = run
    # the first cycle the TCU is in its torque phase, then one in the speed phase
    for phase in (2, 3):
        k = int(list(result.phase).index(phase))
        state, _, _ = _show(_cycles(frames, k + 1))
        assert state.startswith(f"gear 1 -> 2, phase {_phase(phase)}, safe state NoFault, cycle {k}"), state


def test_a_corrupted_frame_is_an_e2e_failure_and_a_lost_one_a_cycle_time_violation(run):
    _, frames = run
    c = contract()
    command, pressures = c.spec("TcuPressureCmd").frame_id, c.spec("PlantPressures").frame_id
    n = {command: 0, pressures: 0}
    fed = []
    for msg in frames:
        if msg.arbitration_id in n:
            n[msg.arbitration_id] += 1
            if msg.arbitration_id == command and n[command] == 50:
                msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes([msg.data[0] ^ 0xFF]) + bytes(msg.data[1:]),
                                  timestamp=msg.timestamp, is_extended_id=False)   # its CRC byte flipped
            if msg.arbitration_id == pressures and n[pressures] == 60:
                continue   # lost: a 32 ms gap
        fed.append(msg)
    _, rows, _ = _show(fed)
    cmd = rows["TcuPressureCmd"]
    assert cmd[2] == n[command] and cmd[4] == 0
    assert cmd[5] == 1   # the flipped CRC; the next frame is one counter step past the last accepted one
    pr = rows["PlantPressures"]
    assert pr[2] == n[pressures] - 1
    assert pr[4] == 1    # the one gap over 1.5 cycle times
    assert pr[5] == 0    # the counter step of 2 after it: E2E Profile 1's OKSOMELOST, accepted


KEY = bytes(range(16))


def test_with_the_key_every_secured_pdu_verifies_and_a_flipped_mac_is_one_secoc_failure(tmp_path):
    from shiftbench.dbc.secoc import SecOCParams
    from shiftbench.tools.running.monitor import SecOCCheck
    from shiftbench.tools.running.scenario import make_setup
    log = tmp_path / "secoc.blf"
    simulate(make_setup(Scenario(), secoc=SecOCParams(enabled=True)), log=log, secoc_key=KEY)
    c = contract()
    secured = c.spec("TcuPressureCmdSecured")
    with can.LogReader(str(log)) as reader:
        frames = list(reader)
    sent = sum(m.arbitration_id == secured.frame_id for m in frames)
    assert sent > 150
    _, rows, _ = _show(frames, BusView(c, secoc=SecOCCheck(KEY, c)))
    assert rows["TcuPressureCmdSecured"][2] == sent and rows["TcuPressureCmdSecured"][6] == 0
    assert rows["EcmEngineStatus"][6] == "-"   # not a secured PDU
    n, forged = 0, []
    for msg in frames:
        if msg.arbitration_id == secured.frame_id:
            n += 1
            if n == 100:
                data = bytearray(msg.data)
                data[secured.secoc.mac_byte] ^= 0x01
                msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes(data), is_fd=msg.is_fd,
                                  bitrate_switch=msg.bitrate_switch, timestamp=msg.timestamp, is_extended_id=False)
        forged.append(msg)
    _, rows, _ = _show(forged, BusView(c, secoc=SecOCCheck(KEY, c)))
    assert rows["TcuPressureCmdSecured"][6] == 1   # that frame alone: the next one is within the window
    _, rows, _ = _show(frames, BusView(c, secoc=SecOCCheck(bytes(16), c)))
    assert rows["TcuPressureCmdSecured"][6] == sent   # another key: no announcement verifies, no frame either
    _, rows, _ = _show(frames)
    assert rows["TcuPressureCmdSecured"][6] == "-"   # no key: no verdict


def test_fault_memory_entries_show_in_words(run):
    view = BusView(contract())
    from shiftbench.dbc.codec import Sender
    sender = Sender(contract())
    for signals in ({"Code": 0x1112, "Count": 3, "FirstCycle": 40, "LastCycle": 44, "Active": 1},
                    {"Code": 0x4001, "Count": 1, "FirstCycle": 150, "LastCycle": 150, "Active": 0}):
        view.add(sender.encode("TcuFaultMemory", signals))
    assert view.fault_rows() == [("0x1112", "PlantPressures lost", 3, 40, 44, "active"),
                                 ("0x4001", "shift timeout", 1, 150, 150, "healed")]


def test_bad_options_are_one_line(capsys):
    assert main(["monitor", "-i", "virtual", "-c", "x", "--interval", "0"]) == 2
    err = capsys.readouterr().err
    assert "--interval 0: must be > 0 s" in err and len(err.strip().splitlines()) == 1


def test_attached_to_a_running_hub_it_shows_what_a_replay_sends(run, hub, tmp_path):
    """A monitor client of the hub, `shiftbench replay --sender TCU` another: every TCU frame, the run's last state."""
    result, frames = run
    log = tmp_path / "tcu.blf"
    with can.Logger(str(log)) as writer:   # the run's frames with their schedule, so the replay keeps it
        for msg in frames:
            writer.on_message_received(msg)
    tcu = {s.frame_id for s in contract().messages if s.sender == "TCU"}
    expected = sum(m.arbitration_id in tcu for m in frames)

    async def drive():
        bus = can.Bus(interface="remote", channel=hub)
        try:
            app = MonitorApp(bus, BusView(contract()), interval=None)
            async with app.run_test() as pilot:
                assert main(["replay", str(log), "-i", "remote", "-c", hub, "--sender", "TCU", "--speed", "4"]) == 0
                deadline = time.monotonic() + 60   # a bound for a stalled hub, not a timing assertion
                while app.view.heard < expected and time.monotonic() < deadline:
                    app.poll()
                    await asyncio.sleep(0.05)
                await pilot.pause()
                table = app.query_one("#messages", DataTable)
                return app.view.heard, str(app.query_one("#state", Static).content), table.get_row("TcuPressureCmd")
        finally:
            bus.shutdown()

    heard, state, command = asyncio.run(drive())
    assert heard == expected
    assert state.startswith(f"gear {result.tcu_gear} -> 2, phase {_phase(result.phase[-1])}")
    assert command[2] == len(result.commands) and command[5] == 0   # its violations: the hub's timing, not asserted
