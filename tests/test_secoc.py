"""AUTOSAR SecOC of the commands (dbc/secoc.py): RFC 4493 vectors, freshness, the session element, resync, keys."""
from __future__ import annotations

import os
import subprocess
import sys

import can
import numpy as np
import pytest
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from shiftbench.dbc import RejectReason, contract
from shiftbench.dbc.secoc import SecOC, SecOCParams, authenticator, cmac, load_key, rebuild_counter
from shiftbench.errors import UsageError
from shiftbench.port import Port
from shiftbench.tools.running.lockstep import exchange_sessions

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

    def handshake(self):
        """Plant and TCU announce their session values and answer each other (bench start-up)."""
        exchange_sessions([self.plant, self.tcu])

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
        self.tcu.send("TcuPressureCmd", {"CycleEcho": self.k % 256, "ActivePair": 1, "P_d1": P_1, "P_d2": P_2})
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
    p.handshake()
    yield p
    p.close()


def rejects(port):
    return {r.value: n for r, n in port.receiver.rejects["TcuPressureCmd"].items() if n}


def test_secured_commands_arrive_and_their_authentic_pdu_alone_is_refused(pair):
    assert [f.signals["P_d1"] for f in pair.command(123.0)] == [123.0]
    sent = pair.spied("TcuPressureCmdSecured")
    assert len(sent) == 1 and sent[0].is_fd and len(sent[0].data) == C.spec("TcuPressureCmdSecured").length
    # the bare authentic PDU, CRC and alive counter right (the project's own Sender): refused as unsecured
    forged = pair.tcu.sender.encode("TcuPressureCmd", {"CycleEcho": 9, "ActivePair": 1, "P_d1": 400.0, "P_d2": 400.0})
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


def test_a_valid_secured_frame_as_classic_can_is_refused(pair):
    """The TCU's genuine secured command, its bytes sent as a classic CAN frame before the FD one: the contract says
    CAN FD (VFrameFormat), so the classic copy is refused, and the genuine frame still verifies after it."""
    pair.drain(pair.tcu)
    (genuine,) = pair.tcu.secoc.protect(pair.tcu.sender.encode("TcuPressureCmd", {"CycleEcho": 0, "ActivePair": 1, "P_d1": 300.0,
                                                                                   "P_d2": 0.0}))
    assert genuine.is_fd and len(genuine.data) == 12
    pair.spy.send(can.Message(arbitration_id=genuine.arbitration_id, data=bytes(genuine.data), is_fd=False,
                              is_extended_id=False))
    assert pair.drain(pair.plant) == [] and rejects(pair.plant) == {"wrong_format": 1}
    pair.spy.send(genuine)
    assert [f.signals["P_d1"] for f in pair.drain(pair.plant)] == [300.0]


def test_frames_of_another_session_never_verify():
    """Counters restart in every run: with one key, a frame recorded in run A carries the freshness of run B's
    frame of the same cycle, and only the verifier's session value tells them apart."""
    a = Pair(channel="secoc-a", sessions=[0x111111111111])
    a.handshake()
    for _ in range(5):
        a.command()
    recorded = a.spied("TcuPressureCmdSecured")
    a.close()
    b = Pair(channel="secoc-b", sessions=[0x222222222222])
    b.handshake()
    b.drain(b.tcu)
    for m in recorded:
        b.spy.send(m)
    assert b.drain(b.plant) == [] and rejects(b.plant) == {"secoc_mac": 5}
    b.close()
    # the same run again with the same session value would accept them: the session is what closes it
    c = Pair(channel="secoc-c", sessions=[0x111111111111])
    c.handshake()
    c.drain(c.tcu)
    for m in recorded:
        c.spy.send(m)
    assert len(c.drain(c.plant)) == 5
    c.close()


def test_a_wrong_key_is_rejected():
    """Keys differ: neither takes the other's announcements (MAC), so the TCU never secures a command it could not
    get through, and a command secured under another key with the plant's session value (public: it is on the
    bus) fails its MAC."""
    other = Pair(channel="secoc-key", plant_key=bytes(16))
    other.handshake()
    assert other.tcu.secoc.learned == {} and other.plant.receiver.rejects["TcuSecOCSession"]["secoc_mac"] >= 1
    assert other.command() == [] and other.tcu.secoc.withheld == 1 and rejects(other.plant) == {}
    other.tcu.secoc.learned["PLANT"] = other.plant.secoc.session
    assert other.command() == [] and rejects(other.plant) == {"secoc_mac": 1}
    other.close()


def test_replayed_session_announcements_change_nothing():
    """Announcements carry a MAC, so an outsider replays genuine ones: the plant's from before it resynchronised
    (a value it left), and the plant's of another run (bound to that run's TCU value).  The TCU refuses both,
    counts them, keeps the plant's current value, and its commands go on verifying."""
    a = Pair(channel="secoc-replay-a", sessions=iter(range(1, 10)))
    a.handshake()
    assert len(a.command()) == 1
    before = a.spied("PlantSecOCSession")
    a.plant.secoc.announce(new_session=True)      # a resynchronisation: value 2
    a.plant.recv(0.0)                             # (its port sends what its SecOC layer queued)
    a.drain(a.tcu)
    assert a.tcu.secoc.learned["PLANT"] == 2 and len(a.command()) == 1
    for m in before:
        a.spy.send(m)
    a.drain(a.tcu)
    tcu_rejects = a.tcu.receiver.rejects["PlantSecOCSession"]
    assert a.tcu.secoc.learned["PLANT"] == 2 and tcu_rejects == {RejectReason.SECOC_FRESHNESS: len(before)}
    assert len(a.command()) == 1 and rejects(a.plant) == {}
    recorded = a.spied("PlantSecOCSession")
    a.close()
    b = Pair(channel="secoc-replay-b", sessions=iter(range(100, 110)))
    b.handshake()
    for m in recorded:                              # another run's, every one bound to that run's TCU value
        b.spy.send(m)
    b.drain(b.tcu)
    assert b.tcu.secoc.learned["PLANT"] == 100
    assert b.tcu.receiver.rejects["PlantSecOCSession"] == {RejectReason.SECOC_FRESHNESS: len(recorded)}
    assert len(b.command()) == 1 and rejects(b.plant) == {}
    b.close()


def test_a_gap_beyond_the_window_resynchronises_with_a_new_session():
    params = SecOCParams(enabled=True, window=4, resync_cycles=3)
    p = Pair(channel="secoc-resync", params=params, sessions=iter(range(1, 100)))
    p.handshake()
    assert len(p.command()) == 1
    for _ in range(6):                 # six frames secured and lost on the way: the seventh is 7 > window ahead
        p.tcu.secoc.protect(p.tcu.sender.encode("TcuPressureCmd", {"CycleEcho": 0, "ActivePair": 1, "P_d1": 1.0, "P_d2": 0.0}))
    accepted, cycles = [], 0
    while not accepted and cycles < 20:
        p.tick()
        accepted = p.command()
        cycles += 1
    assert accepted, "no resynchronisation"
    # SecOC: rejected for freshness until resync_cycles of the plant's cycles passed, then a new session value
    # (the sender restarted its counter at 0) and no SecOC reject after it; the E2E alive counter jumped with
    # the lost frames too, and Profile 1 recovers on its own (MaxDeltaCounter grows with every frame)
    assert p.plant.secoc.sessions == 2 and p.tcu.secoc.learned["PLANT"] == 2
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


def test_half_a_key_an_open_key_file_and_an_endless_file(tmp_path):
    """16 hex digits are half a key, not 16 raw bytes; a key file others may read is taken and said (as ssh
    warns); a key file is read no further than a key can be long."""
    half = tmp_path / "half.hex"
    half.write_text(RFC_KEY.hex()[:16])            # 16 characters, no newline: as many bytes as a raw key
    with pytest.raises(UsageError, match="16 hex digits; a key is 32 hex digits"):
        load_key(path=half)
    said = []
    key = tmp_path / "key.hex"
    key.write_text(RFC_KEY.hex())
    key.chmod(0o644)
    assert load_key(path=key, say=said.append) == RFC_KEY
    assert len(said) == 1 and "mode 0644" in said[0] and f"chmod 600 {key}" in said[0]
    key.chmod(0o600)
    assert load_key(path=key, say=said.append) == RFC_KEY and len(said) == 1
    padded = tmp_path / "long"
    padded.write_bytes(bytes(1 << 20))
    with pytest.raises(UsageError, match=r"more than a SecOC key file may have \(64 bytes\)"):
        load_key(path=padded)


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_a_key_path_of_dev_zero_is_refused_without_reading_it_all():
    """Under a 512 MB address-space limit: reading /dev/zero to its end would end in MemoryError."""
    code = ("import resource; resource.setrlimit(resource.RLIMIT_AS, (512 << 20, 512 << 20))\n"
            "from shiftbench.dbc.secoc import load_key\n"
            "from shiftbench.errors import UsageError\n"
            "try:\n    load_key(path='/dev/zero')\nexcept UsageError as exc:\n    print(exc)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.startswith("--secoc-key /dev/zero: is a character device; a SecOC key file must be a regular"), \
        out.stderr[-500:]


def test_verification_uses_cryptography_cmac():
    c = CMAC(algorithms.AES(RFC_KEY))
    c.update(RFC_M)
    assert cmac(RFC_KEY, RFC_M) == c.finalize()


# --- an outsider who knows the DBC but not the key --------------------------------------------------------------
KEY = bytes(range(16))
RESET = C.spec("BenchReset").frame_id


def attacked(faults, secoc=True, plant=None):
    """A 2.4 s lockstep run with SecOC on (or off) and the intruder of ``faults`` (sub-tables of [faults])."""
    from shiftbench.tools.faults.layer import FaultPlan
    from shiftbench.tools.running.scenario import Scenario, make_setup
    from shiftbench.tools.running.simulation import simulate
    setup = make_setup(Scenario(duration=2.4), plant, faults=FaultPlan.from_mapping({"seed": 1, **faults}),
                       secoc=SecOCParams(enabled=secoc))
    return simulate(setup, secoc_key=KEY if secoc else None)


@pytest.fixture(scope="module")
def clean():
    """The same run without an intruder (SecOC on): what every refused attack must leave unchanged."""
    return attacked({})


def injected(result):
    return sum(result.injected.values())


def test_forged_session_announcements_are_refused_and_change_nothing(clean):
    """Two PlantSecOCSession frames with a new value (the rest, MAC included, as the last genuine one) made the TCU
    secure its commands for a session the plant never had: a lockstep bench's plant gave up after 2 s (exit 3).
    The announcement's MAC covers the value: both are refused, counted, and the run is the one without them."""
    r = attacked({"sessions": {"kind": "forge", "message": "PlantSecOCSession", "start": 1.0, "stop": 1.032,
                               "values": {"Session": 0x0123456789AB}}})
    assert injected(r) == 2 and r.rejects["tcu"] == {"PlantSecOCSession": {"secoc_mac": 2}}
    assert r.plant_summary.missed_commands == 0 and r.rejects["plant"] == {}
    assert np.array_equal(r.truth, clean.truth) and np.array_equal(r.commands, clean.commands)


def test_forged_test_cell_resets_are_refused_by_plant_and_tcu(clean):
    """Three BenchReset frames with a correct CRC put the plant back in first gear mid-shift (V 9.50 -> 8.03 m/s in
    one cycle), SecOC on.  Now plant and TCU take a reset only secured: the bare frames are refused as unsecured,
    the secured ones (no key: no MAC) fail their MAC; the shift is the one without them."""
    values = {"AtCycle": 0, "ShiftIndex": 0, "ResetCounter": 1}
    window = {"start": 1.0, "stop": 1.048, "values": values}
    r = attacked({"bare": {"kind": "forge", "id": RESET, **window},
                  "secured": {"kind": "forge", "message": "BenchReset", **window}})
    secured = {s.frame_id for s in C.secured["BenchReset"]}
    assert {fid for _, fid in r.injected} == {RESET} | secured and injected(r) == 3 * 3
    for node in ("plant", "tcu"):
        assert r.rejects[node] == {"BenchReset": {"secoc_unsecured": 3, "secoc_mac": 3}}, node
    assert np.array_equal(r.truth, clean.truth) and r.metrics["complete"]


def test_without_secoc_the_forged_reset_works_and_that_is_what_secoc_closes(clean):
    """The attack itself, SecOC off: the plant takes the forged reset (a correct CRC, the next counter) and the
    vehicle is back at its initial speed within one cycle, mid-shift."""
    r = attacked({"bare": {"kind": "forge", "id": RESET, "start": 1.0, "stop": 1.048,
                           "values": {"AtCycle": 0, "ShiftIndex": 0, "ResetCounter": 1}}}, secoc=False)
    V, t = r.truth["V"], r.truth["t"]
    jump = np.diff(V)[(t[1:] > 1.0) & (t[1:] < 1.1)].min()
    assert jump < -1.0 and abs(V[np.searchsorted(t, 1.1)] - 8.0) < 0.2, jump
    assert not np.any(np.diff(clean.truth["V"]) < -0.1)


def test_a_reset_to_a_shift_the_plant_has_no_truth_for_is_refused_not_fatal():
    """ShiftIndex 65535 with a fill-time drift: PlantParams.for_shift refuses a fill time of 65 s, which ended the
    plant (exit 2, here the whole simulate).  The plant now counts the reset as out of range and keeps running."""
    from shiftbench.plant.params import PlantParams
    r = attacked({"bare": {"kind": "forge", "id": RESET, "start": 1.0, "stop": 1.048,
                           "values": {"AtCycle": 0, "ShiftIndex": 65535, "ResetCounter": 1}}}, secoc=False,
                 plant=PlantParams(dt_c2_drift=0.001))
    assert r.rejects["plant"] == {"BenchReset": {"out_of_range": 3}}
    assert len(r.truth) == 1 + 150 * 4 and not np.any(np.diff(r.truth["V"]) < -0.1)


def test_a_plant_whose_tcu_has_another_key_says_so():
    """Different keys: the TCU takes no announcement of the plant, so it withholds every command; the plant's
    account of the silence says why (it used to blame the TCU's commands, which now never come)."""
    from shiftbench.plant.node import CONSUMES
    from shiftbench.tcu.node import consumed_frames
    from shiftbench.tools.running.lockstep import VirtualBuses, run_lockstep
    from shiftbench.tools.running.scenario import make_setup
    setup = make_setup(secoc=SecOCParams(enabled=True))
    with VirtualBuses("secoc-keys") as buses:
        plant = setup.plant_node(Port(buses.bus(), CONSUMES, truth_bus=buses.bus("truth"),
                                      secoc=SecOC(KEY, C, "PLANT", setup.secoc)))
        tcu = setup.tcu_node(Port(buses.bus(), consumed_frames("true"), secoc=SecOC(bytes(16), C, "TCU", setup.secoc)),
                             truth_source=buses.bus("truth"))
        exchange_sessions([plant.port, tcu.port])
        run_lockstep(plant, [tcu], 10)
        # each cycle both secured PDUs the plant's process verifies (the command, the torque request) withheld
        assert plant.summary.missed_commands == 10 and tcu.finish().withheld == 20
        assert plant.silence().startswith("the TCU is on the bus, but its TcuSecOCSession announcements are refused "
                                          "(") and "secoc_mac: another SecOC key?" in plant.silence()
