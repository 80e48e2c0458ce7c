"""AUTOSAR SecOC for the commands that move clutches: 24-bit truncated MAC, 8-bit truncated freshness.

E2E Profile 1 detects corruption, not forgery: anyone on the bus who knows the
DBC can compute its CRC.  The secured PDUs of the contract (``TcuPressureCmdSecured``,
``BenchShiftRequestSecured``; :class:`~.spec.SecOCSpec`) carry their E2E-protected
authentic PDU, then

* the truncated freshness value: the low ``fv_bits`` (8) of the sender's 32-bit
  message counter for that PDU, and
* the truncated authenticator: the first ``mac_bits`` (24) of
  ``AES-128-CMAC(K, SecOCDataID (2 bytes) | authentic PDU | full freshness value)``
  (RFC 4493; computed by the ``cryptography`` package), big-endian,

where the full freshness value is the 48-bit *session value* of the verifier
followed by the 32-bit message counter (10 bytes, big-endian): AUTOSAR's
"24Bit-CMAC-8Bit-FV" profile with a trip-counter-like high part.

Why a session value, and why the receiver's: message counters restart at 0 in
every run, so with one key a frame recorded in one run would carry the same
freshness as the frame of the same cycle in the next, and verify.  The verifier
(the plant for commands, the TCU for shift requests) draws a random 48-bit
session value whenever it starts and announces it (``PlantSecOCSession``,
``TcuSecOCSession``); it enters every MAC, so a frame of another run (another
session) never verifies.  The value is the receiver's, not the sender's, because
the receiver is the one that must not be fooled: a sender-chosen value could be
replayed along with the frames.  Nothing is stored between runs (no counter file
that could be lost or rolled back).  The announcement needs no MAC: a forged
one only makes the sender's next frames fail, a denial of service a babbling
node achieves anyway, and the receiver re-announces its own value.

Receiver (freshness reconstruction, acceptance window, resynchronisation): with
F the last accepted counter of the PDU (0 at a new session) and t the received
truncated value, the candidate is the smallest C > F with C = t (mod 2^fv_bits).
It is accepted if C - F <= ``window`` (``SecOCParams.window``, < 2^fv_bits) and the
MAC verifies over C; then F = C.  A repeated or delayed frame has C - F > window
(freshness), a replayed one from this session a MAC over another counter (MAC),
one from another session a MAC over another session value (MAC).  More than
``window`` frames lost in a row, or a sender that has not heard the current
session, make every later frame fail: after a rejected frame the receiver
re-announces its session (at most once per ``GenMsgDelayTime`` of the session
message, in its own cycles); when ``resync_cycles`` of its cycles pass with
frames of a PDU arriving and none accepted, it draws a new session value, the
sender restarts its counter at 0, and the PDU is in step again.  An idle
receiver (no cycles, e.g. a TCU before the plant starts) re-announces every
``idle_announce`` s.
"""
from __future__ import annotations

import dataclasses
import hashlib
import hmac
import math
import os
import secrets
import time
from pathlib import Path

import can
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from ..errors import UsageError
from ..params import ParameterSet, param
from .enums import RejectReason

__all__ = ["cmac", "authenticator", "load_key", "key_id", "SecOCParams", "SecOC", "KEY_BYTES",
           "SESSION_BITS", "COUNTER_BITS", "rebuild_counter", "verify", "verify_stream"]

KEY_BYTES = 16          # AES-128
SESSION_BITS = 48       # the verifier's random session value: the high part of the full freshness value
COUNTER_BITS = 32       # the sender's message counter: the low part
NULL_SESSION = 0        # what a sender uses before it heard a session (never drawn: its frames never verify)


def cmac(key: bytes, message: bytes) -> bytes:
    """AES-128-CMAC of ``message`` under ``key`` (RFC 4493), 16 bytes."""
    c = CMAC(algorithms.AES(key))
    c.update(message)
    return c.finalize()


def _fv_bytes(session: int, counter: int) -> bytes:
    """The full freshness value: session value, then message counter, big-endian (10 bytes)."""
    return session.to_bytes(SESSION_BITS // 8, "big") + counter.to_bytes(COUNTER_BITS // 8, "big")


def authenticator(key: bytes, data_id: int, pdu: bytes, session: int, counter: int, bits: int = 24) -> bytes:
    """The truncated MAC: the first ``bits`` of CMAC(SecOCDataID | authentic PDU | full freshness value)."""
    return cmac(key, data_id.to_bytes(2, "big") + bytes(pdu) + _fv_bytes(session, counter))[:bits // 8]


def rebuild_counter(last: int, truncated: int, bits: int) -> int:
    """The receiver's full counter: the smallest C > ``last`` with C = ``truncated`` (mod 2^bits)."""
    return last + (truncated - last - 1) % (1 << bits) + 1


def verify(mac_template, sc, data: bytes, session, last: int, window: int):
    """(reject reason or None, rebuilt counter) of one secured frame for a receiver at counter ``last``.

    ``mac_template``: a keyed :class:`CMAC` to copy; ``sc``: the :class:`~.spec.SecOCSpec`;
    ``session``: the receiver's session value (None: it has none yet).
    """
    t = int.from_bytes(data[sc.fv_byte:sc.fv_byte + sc.fv_bits // 8], "big")
    candidate = rebuild_counter(last, t, sc.fv_bits)
    if session is None or candidate - last > window:
        return RejectReason.SECOC_FRESHNESS, candidate
    c = mac_template.copy()
    c.update(sc.data_id.to_bytes(2, "big") + bytes(data[:sc.authentic_length]) + _fv_bytes(session, candidate))
    if not hmac.compare_digest(bytes(data[sc.mac_byte:sc.mac_byte + sc.mac_bits // 8]), c.finalize()[:sc.mac_bits // 8]):
        return RejectReason.SECOC_MAC, candidate
    return None, candidate


def verify_stream(key: bytes, sc, frames, order, session_order, sessions, window: int = 32):
    """The verifier's verdict on each secured frame of a log, in log order: a reject reason or None.

    ``frames`` (n, length) and ``order`` (their positions in the log); ``session_order``
    and ``sessions``: where in the log the verifier announced which session value.  A
    new value restarts the counter at 0, as it did on the receiver.
    """
    template = CMAC(algorithms.AES(key))
    events = sorted([(int(o), 0, int(v)) for o, v in zip(session_order, sessions)] +
                    [(int(o), 1, i) for i, o in enumerate(order)])
    session, last, out = None, 0, [None] * len(frames)
    for _, what, value in events:
        if what == 0:
            if value != session:
                session, last = value, 0
            continue
        reason, candidate = verify(template, sc, bytes(frames[value]), session, last, window)
        out[value] = reason
        if reason is None:
            last = candidate
    return out


def load_key(path=None, env=None) -> bytes:
    """The 16-byte key from a file (``path``) or an environment variable (``env``), as 32 hex digits.

    A file may also hold the 16 raw bytes.  Keys never come from the DBC or the
    repository; anything else is a :class:`UsageError` in one line.
    """
    if (path is None) == (env is None):
        raise UsageError("SecOC needs a key: --secoc-key FILE or --secoc-key-env NAME (one of them)")
    if path is not None:
        try:
            raw = Path(path).read_bytes()
        except OSError as exc:
            raise UsageError(f"--secoc-key {path}: {exc.strerror}") from None
        where = f"--secoc-key {path}"
        if len(raw) == KEY_BYTES:
            return raw
        text = raw.decode("ascii", "replace")
    else:
        if env not in os.environ:
            raise UsageError(f"--secoc-key-env {env}: no such environment variable")
        where, text = f"--secoc-key-env {env}", os.environ[env]
    digits = "".join(text.split())
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise UsageError(f"{where}: not an AES-128 key (32 hex digits or {KEY_BYTES} raw bytes)")
    return key


def key_id(key: bytes) -> str:
    """A short fingerprint of a key for the provenance (tells two keys apart, reveals nothing of them)."""
    return hashlib.sha256(b"shiftbench SecOC key id\0" + key).hexdigest()[:12]


@dataclasses.dataclass(frozen=True)
class SecOCParams(ParameterSet):
    """SecOC of the commands that move clutches (table ``[secoc]``; the key only on the command line)."""

    enabled: bool = param(False, check=None, doc="send and require the secured PDUs (--secoc on|off)")
    window: int = param(32, "frames", "count", "acceptance window: largest step of the rebuilt freshness counter "
                        "over the last accepted one (frames lost in between)", lo=1, hi=255)
    resync_cycles: int = param(8, "cycles", "count", "receiver cycles with frames of a PDU arriving and none accepted "
                               "before the receiver draws a new session value", lo=1, hi=1000)
    idle_announce: float = param(1.0, "s", "positive", "an idle receiver (no cycles) re-announces its session this "
                                 "often", lo=0.05, hi=60)

    TOML_TABLE = "secoc"


class _Verified:
    """Receiver state of one secured PDU: the last accepted counter, since when its frames fail."""

    __slots__ = ("counter", "failing_since")

    def __init__(self):
        self.counter = 0
        self.failing_since = None     # own cycle of the first frame rejected since the last accepted one


class SecOC:
    """The SecOC layer of one node's :class:`~shiftbench.port.Port`: secures what it sends, verifies what it takes.

    ``node``: the contract's node name (``PLANT``, ``TCU``, ``BENCH``).  The node
    secures the secured PDUs it sends (their authentic frames go out as secured
    frames) and verifies those whose session message it sends (their frames, and
    only those, are taken; a bare authentic PDU is rejected as unsecured).
    ``rng``: the session values (default: the OS's cryptographic source).
    """

    def __init__(self, key: bytes, contract, node: str, params: SecOCParams | None = None, rng=None):
        if len(key) != KEY_BYTES:
            raise UsageError(f"a SecOC key has {KEY_BYTES} bytes, not {len(key)}")
        self.key, self.params, self.contract = key, params or SecOCParams(enabled=True), contract
        self._rng = rng or (lambda: secrets.randbits(SESSION_BITS))
        specs = list(contract.secured.values())
        self.sends = {contract.spec(s.secoc.authentic).frame_id: s for s in specs if s.sender == node}
        self.verifies = {s.frame_id: s for s in specs if contract.spec(s.secoc.session).sender == node}
        self.verified_authentic = {contract.spec(s.secoc.authentic).frame_id: s for s in self.verifies.values()}
        #: session messages this node announces, and those it listens to (of the PDUs it sends)
        self.announces = sorted({s.secoc.session for s in self.verifies.values()})
        self.consumes = tuple(sorted({s.secoc.session for s in self.sends.values()}))
        self.heard = {}                                   # session message -> value heard (sender side)
        self.counters = {s.name: 0 for s in self.sends.values()}   # sender's message counter per secured PDU
        self.session = None                               # receiver: the current session value
        self.state = {s.name: _Verified() for s in self.verifies.values()}
        cyclic = sorted((s.frame_id for s in contract.messages if s.sender == node and s.cycle_time is not None
                         and s.group == "Control"))
        self._cycle_id = cyclic[0] if cyclic else None    # one frame of it per own cycle
        self.cycles = 0
        self._announced_cycle = None
        self._announced_at = 0.0
        self.outbox = []                                  # (message, signals) the port sends next
        self.announcements = 0
        self.sessions = 0
        session_specs = [contract.spec(n) for n in self.announces]
        gap = min((s.min_interval for s in session_specs if s.min_interval), default=0.1)
        self._gap_cycles = max(1, math.ceil(gap / contract.loop_time - 1e-9))   # GenMsgDelayTime in own cycles
        self._template = CMAC(algorithms.AES(key))

    # --- the verifier's session ----------------------------------------------------------------
    def announce(self, new_session: bool = False):
        """Queue the session announcement(s); a new session value first when asked (or none yet)."""
        if not self.announces:
            return
        if new_session or self.session is None:
            value = NULL_SESSION
            while value == NULL_SESSION or value == self.session:
                value = self._rng() & ((1 << SESSION_BITS) - 1)
            self.session = value
            self.sessions += 1
            for st in self.state.values():
                st.counter, st.failing_since = 0, None
        for name in self.announces:
            self.outbox.append((name, {"Session": self.session}))
        self.announcements += 1
        self._announced_cycle, self._announced_at = self.cycles, time.monotonic()

    def idle(self):
        """Called when the port waited without a frame: an idle receiver re-announces every ``idle_announce`` s."""
        if self.announces and self.session is not None and self._announced_cycle == self.cycles \
                and time.monotonic() - self._announced_at >= self.params.idle_announce:
            self.announce()

    # --- sending ---------------------------------------------------------------------------------
    def protect(self, msg):
        """The frame to put on the bus for ``msg``: its secured PDU if it is one this node secures."""
        if msg.arbitration_id == self._cycle_id:
            self.cycles += 1
        spec = self.sends.get(msg.arbitration_id)
        if spec is None:
            return msg
        sc = spec.secoc
        session = self.heard.get(sc.session, NULL_SESSION)
        counter = self.counters[spec.name] = (self.counters[spec.name] + 1) % (1 << COUNTER_BITS)
        pdu = bytes(msg.data).ljust(sc.authentic_length, b"\0")
        data = bytearray(spec.length)
        data[:sc.authentic_length] = pdu
        data[sc.fv_byte:sc.fv_byte + sc.fv_bits // 8] = (counter % (1 << sc.fv_bits)).to_bytes(sc.fv_bits // 8, "big")
        mac = self._mac(sc, pdu, session, counter)
        data[sc.mac_byte:sc.mac_byte + len(mac)] = mac
        return can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False, dlc=spec.length,
                           is_fd=spec.fd, bitrate_switch=spec.brs, timestamp=msg.timestamp)

    def hear(self, frame) -> bool:
        """Take a session announcement of a verifier (True: consumed); the counter restarts with a new value."""
        if frame.name not in self.consumes:
            return False
        value = int(frame.signals["Session"])
        if self.heard.get(frame.name) != value:
            self.heard[frame.name] = value
            for spec in self.sends.values():
                if spec.secoc.session == frame.name:
                    self.counters[spec.name] = 0
        return True

    # --- receiving -------------------------------------------------------------------------------
    def accept(self, msg, rejects):
        """The authentic frame of a verified secured PDU, ``msg`` itself if not secured here, or None.

        Rejections are counted in ``rejects`` (message name -> reason -> count: the
        receiver's counters) under the authentic PDU's name.
        """
        key = msg.arbitration_id
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return msg
        spec = self.verifies.get(key)
        if spec is None:
            plain = self.verified_authentic.get(key)
            if plain is None:
                return msg
            rejects[plain.secoc.authentic][RejectReason.SECOC_UNSECURED] += 1   # no session problem: no resync
            return None
        sc = spec.secoc
        data = bytes(msg.data)
        if len(data) != spec.length:
            return self._reject(spec, RejectReason.DLC, rejects)
        st = self.state[spec.name]
        reason, candidate = verify(self._template, sc, data, self.session, st.counter, self.params.window)
        if reason is not None:
            return self._reject(spec, reason, rejects)
        pdu = data[:sc.authentic_length]
        st.counter, st.failing_since = candidate, None
        authentic = self.contract.spec(sc.authentic)
        return can.Message(arbitration_id=authentic.frame_id, data=pdu, is_extended_id=False,
                           dlc=sc.authentic_length, timestamp=msg.timestamp)

    def _reject(self, spec, reason, rejects):
        """Count a rejected secured frame; re-announce the session, or resynchronise with a new one."""
        rejects[spec.secoc.authentic][reason] += 1
        st = self.state[spec.name]
        if st.failing_since is None:
            st.failing_since = self.cycles
        if self.cycles - st.failing_since >= self.params.resync_cycles:
            self.announce(new_session=True)            # nothing verifies any more: a new session, the sender restarts
        elif self._announced_cycle is None or self.cycles - self._announced_cycle >= self._gap_cycles:
            self.announce()                            # the sender may not have heard the session
        return None

    def _mac(self, sc, pdu, session, counter):
        c = self._template.copy()
        c.update(sc.data_id.to_bytes(2, "big") + bytes(pdu) + _fv_bytes(session, counter))
        return c.finalize()[:sc.mac_bits // 8]

    def describe(self) -> dict:
        """For a node's provenance: the settings and the key's fingerprint (never the key)."""
        return {**self.params.values(), "key_id": key_id(self.key)}
