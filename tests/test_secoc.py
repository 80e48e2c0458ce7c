"""AUTOSAR SecOC of the commands (dbc/secoc.py): RFC 4493 vectors, freshness, the session element, resync, keys."""
from __future__ import annotations

import can
import pytest
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from shiftbench.dbc import RejectReason, contract
from shiftbench.dbc.secoc import SecOC, SecOCParams, authenticator, cmac, load_key, rebuild_counter
from shiftbench.errors import UsageError
from shiftbench.port import Port

C = contract()
RFC_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
RFC_M = bytes.fromhex("6bc1bee22e409f96e93d7e117393172a" "ae2d8a571e03ac9c9eb76fac45af8e51"
                      "30c81c46a35ce411e5fbc1191a0a52ef" "f69f2445df4f9b17ad2b417be66c3710")


@pytest.mark.parametrize("n, tag", [
    (0, "bb1d6929e95937287fa37d129b756746"),
    (16, "070a16b46b4d4144f79bdd9dd04a287c"),
    (40, "dfa66747de9ae63030ca32611497c827"),
    (64, "51f0bebf7e3b9d92fc49741779363cfe"),
])
def test_rfc4493_examples(n, tag):
    """RFC 4493 section 4, examples 1-4, through the project's own MAC function."""
    assert cmac(RFC_KEY, RFC_M[:n]).hex() == tag


def test_the_truncated_mac_is_the_head_of_the_cmac_over_id_pdu_and_full_freshness():
    pdu = bytes(range(8))
    full = cmac(RFC_KEY, (0x5C01).to_bytes(2, "big") + pdu + (0xABCDEF012345).to_bytes(6, "big")
                + (0x01020304).to_bytes(4, "big"))
    assert authenticator(RFC_KEY, 0x5C01, pdu, 0xABCDEF012345, 0x01020304) == full[:3]
    # another session value or counter: another MAC
    assert authenticator(RFC_KEY, 0x5C01, pdu, 0xABCDEF012346, 0x01020304) != full[:3]
    assert authenticator(RFC_KEY, 0x5C01, pdu, 0xABCDEF012345, 0x01020305) != full[:3]


@pytest.mark.parametrize("last, truncated, expected", [
    (0, 1, 1), (0, 0, 256), (255, 0, 256), (255, 255, 511), (0x1_0000_00FE, 0x03, 0x1_0000_0103), (7, 7, 263)])
def test_freshness_reconstruction(last, truncated, expected):
    """The smallest counter above the last accepted one with the received low 8 bits."""
    assert rebuild_counter(last, truncated, 8) == expected


class Pair:
    """A TCU port that secures TcuPressureCmd and a plant port that verifies it, on one virtual bus."""

    def __init__(self, key=RFC_KEY, channel="secoc-test", params=None, plant_key=None, sessions=None):
        self.params = params or SecOCParams(enabled=True)
        rng = iter(sessions).__next__ if sessions is not None else None
        self.buses = [can.Bus(interface="virtual", channel=channel, receive_own_messages=False) for _ in range(3)]
        self.plant = Port(self.buses[0], ["TcuPressureCmd"],
                          secoc=SecOC(plant_key or key, C, "PLANT", self.params, rng=rng))
        self.tcu = Port(self.buses[1], [], secoc=SecOC(key, C, "TCU", self.params))
        self.spy = self.buses[2]          # sees every frame on the bus, as an intruder would
        self.k = 0

    def close(self):
        for bus in self.buses:
            bus.shutdown()

    def drain(self, port):
        frames = []
        while (frame := port.recv(0.0)) is not None:
            frames.append(frame)
        return frames

    def command(self, P_1=100.0, P_2=0.0):
        """The TCU sends one command (after hearing what the plant announced); the plant's frames of it."""
        self.drain(self.tcu)
        self.tcu.send("TcuPressureCmd", {"CycleEcho": self.k % 256, "P_d1": P_1, "P_d2": P_2})
        self.k += 1
        return self.drain(self.plant)

    def tick(self):
        """One plant cycle (the cycles the SecOC layer counts: frames of its first cyclic control message)."""
        name = C.by_id[self.plant.secoc._cycle_id].name
        spec = C.spec(name)
        self.plant.send(name, {s: 0 for s in spec.signals if s not in ("CRC", "AliveCounter")})

    def spied(self, name):
        frames = []
        while (m := self.spy.recv(0.0)) is not None:
            if m.arbitration_id == C.spec(name).frame_id:
                frames.append(m)
        return frames


@pytest.fixture
def pair():
    p = Pair()
    p.plant.announce()
    yield p
    p.close()


def rejects(port):
    return {r.value: n for r, n in port.receiver.rejects["TcuPressureCmd"].items() if n}


def test_secured_commands_arrive_and_their_authentic_pdu_alone_is_refused(pair):
    assert [f.signals["P_d1"] for f in pair.command(123.0)] == [123.0]
    sent = pair.spied("TcuPressureCmdSecured")
    assert len(sent) == 1 and sent[0].is_fd and len(sent[0].data) == C.spec("TcuPressureCmdSecured").length
    # the bare authentic PDU, CRC and alive counter right (the project's own Sender): refused as unsecured
    forged = pair.tcu.sender.encode("TcuPressureCmd", {"CycleEcho": 9, "P_d1": 400.0, "P_d2": 400.0})
    pair.spy.send(forged)
    assert pair.drain(pair.plant) == [] and rejects(pair.plant) == {RejectReason.SECOC_UNSECURED.value: 1}


def test_replay_within_a_session_and_forged_macs_are_rejected(pair):
    for _ in range(3):
        assert len(pair.command()) == 1
    genuine = pair.spied("TcuPressureCmdSecured")
    for m in genuine:                 # replayed: freshness at or below the last accepted counter
        pair.spy.send(m)
    assert pair.drain(pair.plant) == []
    # forged: the last frame with new pressures and the next freshness value, MAC left as it was
    fake = bytearray(genuine[-1].data)
    fake[C.spec("TcuPressureCmdSecured").secoc.fv_byte] += 1
    fake[2] ^= 0xFF
    pair.spy.send(can.Message(arbitration_id=genuine[-1].arbitration_id, data=fake, is_fd=True, is_extended_id=False))
    assert pair.drain(pair.plant) == []
    assert rejects(pair.plant) == {"secoc_freshness": 3, "secoc_mac": 1}
    assert len(pair.command()) == 1   # the TCU's next genuine frame still verifies


def test_frames_of_another_session_never_verify():
    """Counters restart in every run: with one key, a frame recorded in run A carries the freshness of run B's
    frame of the same cycle, and only the verifier's session value tells them apart."""
    a = Pair(channel="secoc-a", sessions=[0x111111111111])
    a.plant.announce()
    for _ in range(5):
        a.command()
    recorded = a.spied("TcuPressureCmdSecured")
    a.close()
    b = Pair(channel="secoc-b", sessions=[0x222222222222])
    b.plant.announce()
    b.drain(b.tcu)
    for m in recorded:
        b.spy.send(m)
    assert b.drain(b.plant) == [] and rejects(b.plant) == {"secoc_mac": 5}
    b.close()
    # the same run again with the same session value would accept them: the session is what closes it
    c = Pair(channel="secoc-c", sessions=[0x111111111111])
    c.plant.announce()
    c.drain(c.tcu)
    for m in recorded:
        c.spy.send(m)
    assert len(c.drain(c.plant)) == 5
    c.close()


def test_a_wrong_key_is_rejected():
    other = Pair(channel="secoc-key", plant_key=bytes(16))
    other.plant.announce()
    assert other.command() == [] and rejects(other.plant) == {"secoc_mac": 1}
    other.close()


def test_a_gap_beyond_the_window_resynchronises_with_a_new_session():
    params = SecOCParams(enabled=True, window=4, resync_cycles=3)
    p = Pair(channel="secoc-resync", params=params, sessions=iter(range(1, 100)))
    p.plant.announce()
    assert len(p.command()) == 1
    for _ in range(6):                 # six frames secured and lost on the way: the seventh is 7 > window ahead
        p.tcu.secoc.protect(p.tcu.sender.encode("TcuPressureCmd", {"CycleEcho": 0, "P_d1": 1.0, "P_d2": 0.0}))
    accepted, cycles = [], 0
    while not accepted and cycles < 20:
        p.tick()
        accepted = p.command()
        cycles += 1
    assert accepted, "no resynchronisation"
    # SecOC: rejected for freshness until resync_cycles of the plant's cycles passed, then a new session value
    # (the sender restarted its counter at 0) and no SecOC reject after it; the E2E alive counter jumped with
    # the lost frames too, and Profile 1 recovers on its own (MaxDeltaCounter grows with every frame)
    assert p.plant.secoc.sessions == 2 and p.tcu.secoc.heard["PlantSecOCSession"] == 2
    seen = rejects(p.plant)
    assert seen.pop("secoc_freshness") == params.resync_cycles + 1
    assert set(seen) <= {"e2e_wrongsequence", "e2e_repeated"}
    assert len(p.command()) == 1
    p.close()


def test_keys_come_from_a_file_or_the_environment(tmp_path, monkeypatch):
    hexkey = tmp_path / "key.hex"
    hexkey.write_text(RFC_KEY.hex() + "\n")
    raw = tmp_path / "key.bin"
    raw.write_bytes(RFC_KEY)
    assert load_key(path=hexkey) == load_key(path=raw) == RFC_KEY
    monkeypatch.setenv("SB_TEST_KEY", RFC_KEY.hex())
    assert load_key(env="SB_TEST_KEY") == RFC_KEY
    for bad in ({}, {"path": tmp_path / "none"}, {"env": "SB_NO_SUCH_KEY"}, {"path": hexkey, "env": "SB_TEST_KEY"}):
        with pytest.raises(UsageError):
            load_key(**bad)
    (tmp_path / "short").write_text("00ff")
    with pytest.raises(UsageError, match="not an AES-128 key"):
        load_key(path=tmp_path / "short")


def test_verification_uses_cryptography_cmac():
    c = CMAC(algorithms.AES(RFC_KEY))
    c.update(RFC_M)
    assert cmac(RFC_KEY, RFC_M) == c.finalize()
