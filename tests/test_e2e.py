"""AUTOSAR E2E Profile 1A: vectors, the receiver state machine, the deadline monitor."""
import can
import pytest

from shiftbench.dbc import E2EStatus, P01Checker, Receiver, RejectReason, Sender, contract
from shiftbench.dbc.e2e import COUNTER_MODULO, crc_ok, protect


def frame(counter, data_id=0x123, payload=bytes(6)):
    data = bytearray(2) + bytearray(payload)
    protect(data, data_id, counter)
    return bytes(data)


def test_profile1_vectors():
    assert frame(0) == bytes.fromhex("CC 00 00 00 00 00 00 00")
    assert frame(1) == bytes.fromhex("91 01 00 00 00 00 00 00")


def test_every_single_bit_flip_is_wrongcrc():
    sender = Sender()
    c = contract()
    for spec in (s for s in c.messages if s.protected):
        values = {n: 0 for n in spec.payload}
        msg = sender.encode(spec.name, values)
        for bit in range(8 * spec.length):
            data = bytearray(msg.data)
            data[bit // 8] ^= 1 << (bit % 8)
            checker = P01Checker(spec.data_id)
            assert checker.check(bytes(data)) == E2EStatus.WRONGCRC, (spec.name, bit)
        # the data ID takes part: the same bytes under another message's ID fail
        assert not crc_ok(msg.data, spec.data_id ^ 0x0100)


def test_state_machine_sequence():
    chk = P01Checker(0x123, max_delta_counter_init=2)
    assert chk.check(None) == E2EStatus.NONEWDATA
    assert chk.check(frame(5)) == E2EStatus.INITIAL
    assert chk.check(frame(6)) == E2EStatus.OK
    assert chk.check(frame(6)) == E2EStatus.REPEATED          # stuck counter
    assert chk.check(frame(7)) == E2EStatus.OK
    assert chk.check(frame(9)) == E2EStatus.OKSOMELOST and chk.lost_data == 1
    assert chk.check(frame(13)) == E2EStatus.WRONGSEQUENCE    # jump 4 > MaxDeltaCounter 2 (+1 grown)
    # no resync on a wrong sequence: the last valid counter is still 9
    assert chk.last_valid_counter == 9


def test_wrap_14_to_0_is_ok_and_counter_15_is_never_data():
    chk = P01Checker(0x123)
    statuses = [chk.check(frame(k % COUNTER_MODULO)) for k in range(40)]
    assert statuses[0] == E2EStatus.INITIAL and set(statuses[1:]) == {E2EStatus.OK}
    data = bytearray(frame(0))
    data[1] |= 0x0F
    protect_15 = bytearray(data)
    from e2e.p01 import e2e_p01_protect
    e2e_p01_protect(protect_15, 0x123, increment_counter=False)
    assert chk.check(bytes(protect_15)) in (E2EStatus.WRONGCRC, E2EStatus.WRONGSEQUENCE)


def test_missing_cycles_widen_the_accepted_jump():
    """Each check without new data lets MaxDeltaCounter grow, so losses over several cycles are OKSOMELOST."""
    def fresh():
        chk = P01Checker(0x123, max_delta_counter_init=1)
        assert chk.check(frame(0)) == E2EStatus.INITIAL
        return chk
    # the check itself grows MaxDeltaCounter by one before comparing: 1 + 1 = 2
    assert fresh().check(frame(2)) == E2EStatus.OKSOMELOST
    assert fresh().check(frame(3)) == E2EStatus.WRONGSEQUENCE
    chk = fresh()
    for _ in range(3):
        assert chk.check(None) == E2EStatus.NONEWDATA
    assert chk.check(frame(6)) == E2EStatus.WRONGSEQUENCE     # 6 > 1 + 3 + 1
    chk = fresh()
    for _ in range(3):
        chk.check(None)
    assert chk.check(frame(5)) == E2EStatus.OKSOMELOST and chk.lost_data == 4


def test_sender_counts_and_receiver_deadline():
    sender = Sender()
    rx = Receiver(names=["TcuPressureCmd"], deadline_cycles=3)
    cmd = {"P_d1": 250.0, "P_d2": 0.0, "ActivePair": 1, "CycleEcho": 0}
    counters = []
    for k in range(20):
        msg = sender.encode("TcuPressureCmd", dict(cmd, CycleEcho=k))
        counters.append(msg.data[1] & 0x0F)
        got = rx.receive(msg)
        rx.end_cycle()
        assert got is not None and got.signals["CycleEcho"] == k
        assert got.status == (E2EStatus.INITIAL if k == 0 else E2EStatus.OK)
    assert counters == [k % 15 for k in range(20)]
    # the TCU stops sending: the deadline monitor trips after 3 cycles
    for k in range(3):
        assert not rx.timed_out("TcuPressureCmd")
        rx.end_cycle()
    assert rx.timed_out("TcuPressureCmd") and rx.status("TcuPressureCmd") == E2EStatus.NONEWDATA
    # it comes back after 4 lost frames (jump 5): 3 NONEWDATA cycles grew MaxDeltaCounter to 1 + 3 + 1 = 5
    for _ in range(4):
        sender.encode("TcuPressureCmd", cmd)  # lost on the way
    got = rx.receive(sender.encode("TcuPressureCmd", cmd))
    assert got.status == E2EStatus.OKSOMELOST
    rx.end_cycle()
    assert not rx.timed_out("TcuPressureCmd")


def test_replayed_and_corrupted_frames_are_counted():
    sender = Sender()
    rx = Receiver(names=["PlantPulses"])
    msg = sender.encode("PlantPulses", {"PulsesInputShaft": 1, "PulsesOutputShaft": 2, "PlantCycle": 3})
    assert rx.receive(msg) is not None
    assert rx.receive(msg) is None                                       # replay
    data = bytearray(msg.data)
    data[4] ^= 0x10
    assert rx.receive(can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)) is None
    assert rx.rejects["PlantPulses"] == {RejectReason.REPEATED: 1, RejectReason.WRONGCRC: 1}


def test_checker_rejects_bad_configuration():
    with pytest.raises(ValueError, match="MaxDeltaCounterInit"):
        P01Checker(0x123, max_delta_counter_init=15)
