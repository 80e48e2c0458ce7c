"""The in-process buses of the lockstep runs, and what a faster run must not change."""
import threading

import can
import numpy as np
import pytest

from shiftbench.dbc import ShiftPhase, contract
from shiftbench.tools.running.lockstep import SharedBus
from shiftbench.tools.logs.metrics import POST_WINDOW
from shiftbench.tools.running.scenario import Scenario
from shiftbench.tools.running.simulation import simulate

C = contract()
ACTIVE = [int(p) for p in ShiftPhase if p.active]


def _frames(path):
    """Every frame of a BLF log but its wall-clock timestamp (which differs between any two runs, even on one bus)."""
    return [(m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id, m.is_rx, m.is_remote_frame, m.is_error_frame,
             m.channel) for m in can.BLFReader(str(path))]


@pytest.mark.parametrize("fields", [{}, {"truth": False, "estimator": "scheme-a"},
                                    {"strategy": "scheme2", "quality": "accel", "estimator": "baseline-a",
                                     "fill_time_error": 0.1}], ids=["ideal", "no-truth", "logged-truth"])
def test_the_shared_and_the_virtual_bus_give_the_same_frames_and_runs(tmp_path, fields):
    """python-can's virtual bus copies every frame per receiver, the shared bus hands on the sent object:
    the same frames in the same order in the log, the same truth, commands, phases and metrics.  (The
    shared bus's receive filters keep the frames a node does not consume from it; on the virtual bus
    the node receives and ignores them.)"""
    runs = {kind: simulate(Scenario(**fields), log=tmp_path / f"{kind}.blf", interface=kind)
            for kind in ("shared", "virtual")}
    shared, virtual = (_frames(tmp_path / f"{kind}.blf") for kind in ("shared", "virtual"))
    truth_ids = {s.frame_id for s in C.messages if s.group == "Truth"}
    with_truth = fields.get("truth", True)
    assert len(shared) > 1000 and any(f[0] in truth_ids for f in shared) == with_truth
    assert shared == virtual
    a, b = runs["shared"], runs["virtual"]
    assert np.array_equal(a.truth, b.truth) and np.array_equal(a.commands, b.commands)
    assert np.array_equal(a.phase, b.phase) and a.metrics == b.metrics and a.metrics["complete"]
    for node in ("plant_summary", "tcu_summary"):
        x, y = getattr(a, node), getattr(b, node)
        assert (x.cycles, x.frames_sent, x.rejected) == (y.cycles, y.frames_sent, y.rejected)
        assert 0 < x.frames_received < y.frames_received


def test_truth_frames_nobody_hears_are_counted_not_built_and_change_nothing():
    """Without a log, the plant builds only the truth frames the ideal-mode TCU reads (the shared bus tells
    it who hears what): the same run and counts as with every frame built (python-can's virtual bus
    cannot tell who hears a frame)."""
    truth_ids = {s.frame_id for s in C.messages if s.group == "Truth"}
    filtered = SharedBus("test-heard", can_filters=[{"can_id": min(truth_ids), "can_mask": 0x7FF, "extended": False}])
    alone = SharedBus("test-heard")
    try:
        assert filtered.heard(max(truth_ids))                                   # `alone` hears every ID
        assert alone.heard(min(truth_ids)) and not alone.heard(max(truth_ids))  # `filtered` one
    finally:
        filtered.shutdown()
        alone.shutdown()
    shared, virtual = simulate(Scenario()), simulate(Scenario(), interface="virtual")
    assert np.array_equal(shared.truth, virtual.truth) and np.array_equal(shared.commands, virtual.commands)
    assert np.array_equal(shared.phase, virtual.phase) and shared.metrics == virtual.metrics
    for node in ("plant_summary", "tcu_summary"):
        x, y = getattr(shared, node), getattr(virtual, node)
        assert (x.cycles, x.frames_sent, x.rejected) == (y.cycles, y.frames_sent, y.rejected)


def test_the_shared_bus_filters_at_send_time_shares_frames_and_wakes_a_waiting_reader():
    channel = "test-shared-bus"
    sender = SharedBus(channel)
    command = C.spec("TcuPressureCmd").frame_id
    reader = SharedBus(channel, can_filters=[{"can_id": command, "can_mask": 0x7FF, "extended": False}])
    everything = SharedBus(channel)
    try:
        frames = [can.Message(arbitration_id=command, data=b"\x01" * 8, is_extended_id=False),
                  can.Message(arbitration_id=command + 1, data=b"\x02" * 8, is_extended_id=False),
                  can.Message(arbitration_id=command, data=b"\x03" * 4, is_extended_id=True)]
        for msg in frames:
            sender.send(msg)
        assert reader.recv(0.0) is frames[0] and reader.recv(0.0) is None      # the filter's ID, 11-bit only
        assert [everything.recv(0.0) for _ in frames] == frames and everything.recv(0.0) is None
        assert sender.recv(0.0) is None                                         # no echo of its own frames
        assert sender.heard(command) and sender.heard(command + 1)             # `everything` hears any ID
        got = []
        waiting = threading.Thread(target=lambda: got.append(reader.recv(timeout=60.0)))
        waiting.start()
        sender.send(frames[0])
        waiting.join(60.0)
        assert got == [frames[0]] and everything.recv(0.0) is frames[0]
        reader.shutdown()
        sender.send(frames[0])
        assert everything.recv(0.0) is frames[0] and everything.recv(0.0) is None
    finally:
        for bus in (sender, reader, everything):
            bus.shutdown()
    assert channel not in SharedBus._registry


def test_an_attachment_with_an_empty_filter_list_hears_nothing():
    """python-can takes ``can_filters=[]`` for no filter at all: a send-only attachment (the bench's driver)
    queued every frame of the run.  On the shared bus an empty list hears nothing."""
    sender, deaf = SharedBus("test-deaf"), SharedBus("test-deaf", can_filters=[])
    try:
        sender.send(can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False))
        assert deaf.recv(0.0) is None and not sender.heard(0x100)
    finally:
        sender.shutdown()
        deaf.shutdown()


@pytest.mark.parametrize("fields", [{}, {"strategy": "scheme1", "fill_time_error": 0.1},
                                    {"strategy": "scheme2", "fill_time_error": -0.1, "truth": False,
                                     "estimator": "scheme-a"}], ids=["hybrid", "scheme1-late", "scheme2-early"])
def test_a_run_stopped_once_its_shift_is_measured_has_the_metrics_of_the_whole_run(fields):
    """stop_after_shift ends at the first cycle whose truth reaches t_lock + 0.4 s with the TCU's shift
    over (DONE or FAULT): the truth is the whole run's up to there, and every metric is the same."""
    sc = Scenario(**fields)
    full, short = simulate(sc), simulate(sc, stop_after_shift=True)
    assert full.metrics["complete"] and short.metrics == full.metrics
    n = len(short.truth)
    assert n < len(full.truth) and np.array_equal(short.truth, full.truth[:n])
    assert np.array_equal(short.phase, full.phase[:len(short.phase)])
    # cycle k's truth ends at (k + 1) dt; the TCU's phase after answering cycle k is phase[k]
    ends = (np.arange(len(full.phase)) + 1) * full.loop_time
    measured = ends >= full.metrics["t_lock"] + POST_WINDOW[1] - 1e-9
    first = int(np.flatnonzero(measured & ~np.isin(full.phase, ACTIVE))[0])
    assert len(short.phase) == first + 1 and short.truth["t"][-1] == pytest.approx(ends[first])
