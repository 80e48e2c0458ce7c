"""shiftbench replay: a simulated log onto python-can's virtual bus, filters, speed, loop, the TCU regression test.

Content and order only: how late frames go out is the jitter report's business, never an assertion here.
"""
import itertools

import can
import numpy as np
import pytest

from shiftbench.dbc import contract
from shiftbench.tools.cli import main
from shiftbench.tools.running.scenario import Scenario
from shiftbench.tools.running.simulation import simulate

_channels = itertools.count()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A default hybrid run logged, and the closed-loop commands of the same shift under scheme 2."""
    folder = tmp_path_factory.mktemp("replay")
    log = folder / "run.blf"
    hybrid = simulate(Scenario(), log=log)
    scheme2 = simulate(Scenario(strategy="scheme2"))
    return log, hybrid, scheme2


def _recorded(log):
    with can.LogReader(str(log)) as reader:
        return [m for m in reader if not m.is_error_frame]


def _replay(log, *options, preserve=False):
    """Run `shiftbench replay LOG` onto a fresh virtual channel; (exit code, frames a listener received)."""
    channel = f"test-replay-{next(_channels)}"
    extra = ["--bus-kwargs", "preserve_timestamps=True"] if preserve else []
    with can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as listener:
        code = main(["replay", str(log), "-i", "virtual", "-c", channel, *extra, *options])
        heard = []
        while (msg := listener.recv(0)) is not None:
            heard.append(msg)
    return code, heard


def _ids_data(messages):
    return [(m.arbitration_id, bytes(m.data)) for m in messages]


def test_every_frame_arrives_in_order_with_its_id_and_data(runs, capsys):
    log = runs[0]
    recorded = _recorded(log)
    code, heard = _replay(log, "--speed", "20")
    assert code == 0
    assert len(recorded) > 6000
    assert _ids_data(heard) == _ids_data(recorded)
    out = capsys.readouterr().out
    assert f"replay: {len(recorded)} frames of {log} sent" in out
    assert "late p50/p99/max" in out   # the jitter report: its numbers are timing, not asserted


def test_ids_and_sender_filters_keep_the_frames_they_name_in_order(runs):
    log = runs[0]
    c = contract()
    recorded = _recorded(log)
    wanted = {c.spec("TcuStatus").frame_id, 0x110}
    code, heard = _replay(log, "--ids", "TcuStatus,0x110", "--speed", "20")
    assert code == 0
    assert _ids_data(heard) == _ids_data(m for m in recorded if m.arbitration_id in wanted)
    assert c.spec("TcuStatus").frame_id in {m.arbitration_id for m in heard}
    plant = {s.frame_id for s in c.messages if "PLANT" in (s.sender, s.host)}
    code, heard = _replay(log, "--sender", "PLANT", "--speed", "20")
    assert code == 0
    assert _ids_data(heard) == _ids_data(m for m in recorded if m.arbitration_id in plant)
    # the plant simulates the engine controller: its frames are the plant's to replay
    assert c.spec("EcmEngineStatus").frame_id in {m.arbitration_id for m in heard}
    assert c.spec("TcuPressureCmd").frame_id not in {m.arbitration_id for m in heard}
    # both filters: the frames that pass both
    code, heard = _replay(log, "--sender", "TCU", "--ids", "TcuStatus,0x110", "--speed", "20")
    assert code == 0
    assert {m.arbitration_id for m in heard} == {c.spec("TcuStatus").frame_id}


def test_speed_divides_the_schedule_and_loop_repeats_the_log(runs):
    log = runs[0]
    recorded = _recorded(log)
    # the sender's virtual bus keeps each frame's timestamp: the schedule MessageSync kept, not when it ran
    code, heard = _replay(log, "--speed", "4", "--ids", "TcuStatus", preserve=True)
    assert code == 0
    stamps = [m.timestamp for m in recorded if m.arbitration_id == contract().spec("TcuStatus").frame_id]
    assert len(heard) == len(stamps) > 100
    assert [m.timestamp for m in heard] == [t / 4 for t in stamps]
    code, heard = _replay(log, "--loop", "2", "--speed", "20")
    assert code == 0
    assert _ids_data(heard) == _ids_data(recorded) * 2


def test_regression_finds_no_divergence_against_the_logs_own_tcu(runs, capsys):
    log, hybrid, _ = runs
    code, _ = _replay(log, "--against", "tcu", "--speed", "10")
    out = capsys.readouterr().out
    assert code == 0, out
    assert "TCU under test hybrid/accel/true, fill time 0.3 s" in out
    assert f"TcuPressureCmd of {len(hybrid.commands)} cycles compared: no divergence" in out


def test_regression_reports_the_first_divergence_of_another_strategy(runs, capsys):
    log, hybrid, scheme2 = runs
    # open loop, the sensor frames are the log's: the first command that differs is the first cycle the two
    # strategies answer differently in closed loop (each ran on the same frames until then)
    first = int(np.flatnonzero((hybrid.commands != scheme2.commands).any(axis=1))[0])
    signal = "P_d1" if hybrid.commands[first, 0] != scheme2.commands[first, 0] else "P_d2"
    code, _ = _replay(log, "--against", "tcu", "--strategy", "scheme2", "--speed", "10")
    out = capsys.readouterr().out
    assert code == 1, out
    assert "TCU under test scheme2/accel/true" in out
    assert f"first divergence at cycle {first} (t = {first * 0.016:.3f} s): {signal} recorded " in out


def test_regression_reports_the_first_divergence_of_another_fill_time(runs, tmp_path, capsys):
    log = runs[0]
    calibration = tmp_path / "fill.toml"
    calibration.write_text("[tcu]\nfill_time = 0.4\n")
    code, _ = _replay(log, "--against", "tcu", "--calibration", str(calibration), "--speed", "10")
    out = capsys.readouterr().out
    assert code == 1, out
    assert "fill time 0.4 s" in out
    assert "first divergence at cycle" in out


@pytest.mark.parametrize("options, message", [
    (["--sender", "GATEWAY"], "--sender GATEWAY: not a sender of the DBC"),
    (["--ids", "Nothing"], "--ids Nothing: neither a frame ID"),
    (["--ids", "0x900"], "--ids 0x900: a standard CAN ID is 0..0x7FF"),
    (["--speed", "0"], "--speed 0: must be a positive factor"),
    (["--against", "tcu", "--sender", "TCU"], "the log's own TcuPressureCmd would be replayed too"),
    (["--against", "tcu", "--loop", "2"], "--against compares one pass"),
    (["--strategy", "scheme1"], "choose the TCU of --against tcu"),
    (["--against", "bus", "--calibration", "x.toml"], "not one on the bus"),
])
def test_bad_options_are_one_line_and_exit_2(runs, capsys, options, message):
    code, heard = _replay(runs[0], *options)
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert heard == []


def test_a_file_that_is_no_log_is_refused_before_any_frame(tmp_path, capsys):
    bad = tmp_path / "bad.blf"
    bad.write_bytes(b"not a log at all")
    code, heard = _replay(bad)
    err = capsys.readouterr().err
    assert code == 2 and heard == []
    assert len(err.strip().splitlines()) == 1 and "bad.blf" in err


def test_regression_over_the_hub_finds_no_divergence(runs, hub, capsys):
    """The replay and the TCU under test each a client of a running hub (python-can-remote), as on a bench."""
    log, hybrid, _ = runs
    code = main(["replay", str(log), "-i", "remote", "-c", hub, "--against", "tcu", "--speed", "5"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert f"TcuPressureCmd of {len(hybrid.commands)} cycles compared: no divergence" in out


def test_against_tcu_needs_the_logs_tcu_provenance(runs, tmp_path, capsys):
    c = contract()
    log = tmp_path / "anonymous.blf"
    with can.Logger(str(log)) as writer:   # the run without the TCU's provenance frames
        for msg in _recorded(runs[0]):
            if msg.arbitration_id != c.spec("TcuProvenance").frame_id:
                writer.on_message_received(msg)
    code, heard = _replay(log, "--against", "tcu")
    err = capsys.readouterr().err
    assert code == 2 and heard == []
    assert err.strip().endswith("no TcuProvenance in the log: it does not say which TCU to start"), err


def test_a_bus_that_fails_mid_replay_is_a_bus_error(runs):
    from shiftbench.errors import BusError
    from shiftbench.tools.logs.replay import replay
    bus = can.Bus(interface="virtual", channel=f"test-replay-{next(_channels)}")
    bus.shutdown()   # python-can's virtual bus refuses to send once shut down, as a gone transport does
    with pytest.raises(BusError, match=r"the bus failed after 0 frames of .*run\.blf \(CanOperationError"):
        replay(bus, runs[0], speed=20)
