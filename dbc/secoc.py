"""AUTOSAR SecOC for the frames that change a node's state: 24-bit truncated MAC, 8-bit truncated freshness.

E2E Profile 1 detects corruption, not forgery: anyone on the bus who knows the
DBC can compute its CRC.  The secured PDUs of the contract (``TcuPressureCmdSecured``,
``BenchShiftRequestSecured``, ``BenchResetSecuredPlant``, ``BenchResetSecuredTcu``;
:class:`~.spec.SecOCSpec`) carry their E2E-protected authentic PDU, then

* the truncated freshness value: the low ``fv_bits`` (8) of the sender's 32-bit
  message counter for that PDU, and
* the truncated authenticator: the first ``mac_bits`` (24) of
  ``AES-128-CMAC(K, SecOCDataID (2 bytes) | authentic PDU | full freshness value)``
  (RFC 4493; computed by the ``cryptography`` package), big-endian,

where the full freshness value is the 48-bit *session value* of the verifier
followed by the 32-bit message counter (10 bytes, big-endian): AUTOSAR's
"24Bit-CMAC-8Bit-FV" profile with a trip-counter-like high part.  A PDU with two
receivers (the bench's reset: plant and TCU) is one secured PDU per verifier.

Why a session value, and why the receiver's: message counters restart at 0 in
every run, so with one key a frame recorded in one run would carry the same
freshness as the frame of the same cycle in the next, and verify.  Every node
draws a random 48-bit session value whenever it starts; the verifier's enters
every MAC, so a frame of another run (another session) never verifies.  The
value is the receiver's, not the sender's, because the receiver is the one that
must not be fooled: a sender-chosen value could be replayed along with the
frames.  Nothing is stored between runs (no counter file that could be lost or
rolled back).

Session announcements (``PlantSecOCSession``, ``TcuSecOCSession``,
``BenchSecOCSession``; :class:`~.spec.AnnouncementSpec`): a node announces its
value together with the value it last heard from each other node, under a MAC
over all of them.  A node takes another's value (to secure what it sends there)
only from an announcement whose MAC verifies and which carries its *own*
current value: a challenge it drew itself, so that an announcement forged
without the key, or recorded in another run (bound to that run's values), is
refused; nor does it go back to a value it has seen replaced (a replay from
this run).  Refused announcements are counted and change nothing.  A node
answers an announcement that brings a new value, or one that shows the sender
has not heard its own current value (at most once per ``GenMsgDelayTime`` for
the same announcement), so two nodes that start apart need three frames:
A's value, B's answer bound to it, A's answer bound to B's.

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
sender restarts its counter at 0, and the PDU is in step again.  A node's cycles
are the frames it sends of its cyclic control message of every sensor kind (the
plant's ``PlantPressures``, the TCU's command); an idle node (no cycles,
e.g. a TCU before the plant starts, the bench) re-announces every
``idle_announce`` s.
"""
from __future__ import annotations

import collections
import dataclasses
import hashlib
import hmac
import math
import os
import secrets
import stat
import time

import can
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from ..errors import UsageError
from ..files import LIMITS, open_input
from ..params import ParameterSet, param
from .enums import RejectReason

__all__ = ["cmac", "authenticator", "load_key", "key_id", "SecOCParams", "SecOC", "KEY_BYTES",
           "SESSION_BITS", "COUNTER_BITS", "rebuild_counter", "verify", "verify_stream", "announced_sessions"]

KEY_BYTES = 16          # AES-128
KEY_FILE_MAX = LIMITS["key"][0]   # bytes read of a key file: 32 hex digits and as much whitespace again
SESSION_BITS = 48       # the verifier's random session value: the high part of the full freshness value
COUNTER_BITS = 32       # the sender's message counter: the low part
NULL_SESSION = 0        # "none heard yet" in an announcement (never drawn)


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
    ``session``: the receiver's session value (None: none known, as in a log before its first
    verified announcement: no MAC can verify).
    """
    t = int.from_bytes(data[sc.fv_byte:sc.fv_byte + sc.fv_bits // 8], "big")
    candidate = rebuild_counter(last, t, sc.fv_bits)
    if session is None:
        return RejectReason.SECOC_MAC, candidate
    if candidate - last > window:
        return RejectReason.SECOC_FRESHNESS, candidate
    c = mac_template.copy()
    c.update(sc.data_id.to_bytes(2, "big") + bytes(data[:sc.authentic_length]) + _fv_bytes(session, candidate))
    if not hmac.compare_digest(bytes(data[sc.mac_byte:sc.mac_byte + sc.mac_bits // 8]), c.finalize()[:sc.mac_bits // 8]):
        return RejectReason.SECOC_MAC, candidate
    return None, candidate


def verify_stream(key: bytes, sc, frames, order, timeline, window: int = 32):
    """The verifier's verdict on each secured frame of a log, in log order: a reject reason or None.

    ``frames`` (n, length) and ``order`` (their positions in the log); ``timeline``: (position,
    session value) of each value the verifier took (:func:`announced_sessions`).  A new value
    restarts the counter at 0, as it did on the receiver.
    """
    template = CMAC(algorithms.AES(key))
    events = sorted([(int(o), 0, int(v)) for o, v in timeline] + [(int(o), 1, i) for i, o in enumerate(order)])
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


def announced_sessions(key: bytes, contract, logged):
    """The session values of each node in a log, as the nodes took them: ({node: [(position, value)]},
    {announcement: {reason: frames refused}}).

    ``logged``: announcement name -> (frames (n, length), positions in the log).  An announcement
    counts if its MAC verifies, it brings no value its sender had replaced, and every value it says it
    heard is one that node announced earlier in the log (none of another run's); a node's first value
    may come unanswered, a new one only in an answer (bound to a value of this run), as a resync is.
    """
    template = CMAC(algorithms.AES(key))
    events = sorted((int(o), name, i) for name, (_, order) in logged.items() for i, o in enumerate(order))
    seen = collections.defaultdict(set)
    left = collections.defaultdict(set)
    timeline, refused = collections.defaultdict(list), collections.defaultdict(collections.Counter)
    for position, name, i in events:
        spec = contract.spec(name)
        a, data = spec.announcement, bytes(logged[name][0][i, :spec.length])
        if not hmac.compare_digest(data[a.mac_byte:a.mac_byte + a.mac_bits // 8], _tag(template, a, data)):
            refused[name][RejectReason.SECOC_MAC.value] += 1
            continue
        node, value = spec.sender, _value(data, a.value_byte, a.value_bits)
        heard = [(peer, _value(data, at, a.value_bits)) for peer, at in a.slots.items()]
        if value == NULL_SESSION or value in left[node] or \
                any(v != NULL_SESSION and v not in seen[peer] for peer, v in heard):
            refused[name][RejectReason.SECOC_FRESHNESS.value] += 1
            continue
        seen[node].add(value)
        ours = timeline[node]
        if not ours or (ours[-1][1] != value and any(v != NULL_SESSION for _, v in heard)):
            if ours:
                left[node].add(ours[-1][1])
            ours.append((position, value))
    return dict(timeline), {name: dict(c) for name, c in refused.items()}


def load_key(path=None, env=None, say=None) -> bytes:
    """The 16-byte key from a file (``path``) or an environment variable (``env``), as 32 hex digits.

    A file may also hold the 16 raw bytes (anything but hex digits and whitespace); at most
    :data:`KEY_FILE_MAX` bytes are read, so a path like ``/dev/zero`` is refused, not read on.
    A key file that group or others may read is taken, and said (``say``: one line, as ssh
    warns).  Keys never come from the DBC or the repository; anything else is a
    :class:`UsageError` in one line.
    """
    if (path is None) == (env is None):
        raise UsageError("SecOC needs a key: --secoc-key FILE or --secoc-key-env NAME (one of them)")
    if path is not None:
        where = f"--secoc-key {path}"
        # a regular file of at most KEY_FILE_MAX bytes (a FIFO, /dev/zero: one line, nothing read)
        with open_input(path, "key", lambda text: UsageError(f"--secoc-key {text}")) as f:
            raw, mode = f.read(KEY_FILE_MAX + 1), os.fstat(f.fileno()).st_mode
        if len(raw) > KEY_FILE_MAX:   # it grew while read
            raise UsageError(f"{where}: not an AES-128 key (more than {KEY_FILE_MAX} bytes)")
        key = _parse_key(raw, where, True)
        if say is not None and stat.S_ISREG(mode) and mode & 0o077:
            say(f"{where}: the key file is open to others (mode {stat.S_IMODE(mode):04o}); a SecOC key should be "
                f"readable by its owner only: chmod 600 {path}")
        return key
    if env not in os.environ:
        raise UsageError(f"--secoc-key-env {env}: no such environment variable")
    return _parse_key(os.environ[env].encode("ascii", "replace"), f"--secoc-key-env {env}", False)


def _parse_key(raw: bytes, where: str, raw_allowed: bool) -> bytes:
    """The key in ``raw``: 32 hex digits (whitespace ignored), or (``raw_allowed``) 16 bytes that are not hex text."""
    if raw_allowed and len(raw) == KEY_BYTES and not _hex_text(raw):
        return raw
    digits = "".join(raw.decode("ascii", "replace").split())
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        got = f"{len(digits)} hex digits" if _hex_text(digits.encode("ascii", "replace")) else "not hex digits"
        raise UsageError(f"{where}: not an AES-128 key ({got}; a key is 32 hex digits"
                         f"{f' or {KEY_BYTES} raw bytes' if raw_allowed else ''})")
    return key


def _hex_text(raw: bytes) -> bool:
    """True if ``raw`` is hex digits and whitespace only (a key written as text, however short)."""
    return all(c in b"0123456789abcdefABCDEF \t\r\n" for c in raw)


def key_id(key: bytes) -> str:
    """A short fingerprint of a key for the provenance (tells two keys apart, reveals nothing of them)."""
    return hashlib.sha256(b"shiftbench SecOC key id\0" + key).hexdigest()[:12]


@dataclasses.dataclass(frozen=True)
class SecOCParams(ParameterSet):
    """SecOC of the frames that change a node's state (table ``[secoc]``; the key only on the command line)."""

    enabled: bool = param(False, check=None, doc="send and require the secured PDUs (--secoc on|off)")
    window: int = param(32, "frames", "count", "acceptance window: largest step of the rebuilt freshness counter "
                        "over the last accepted one (frames lost in between)", lo=1, hi=255)
    resync_cycles: int = param(8, "cycles", "count", "receiver cycles with frames of a PDU arriving and none accepted "
                               "before the receiver draws a new session value", lo=1, hi=1000)
    idle_announce: float = param(1.0, "s", "positive", "an idle node (no cycles) re-announces its session this "
                                 "often", lo=0.05, hi=60)

    TOML_TABLE = "secoc"


class _Verified:
    """Receiver state of one secured PDU: the last accepted counter, since when its frames fail."""

    __slots__ = ("counter", "failing_since")

    def __init__(self):
        self.counter = 0
        self.failing_since = None     # own cycle of the first frame rejected since the last accepted one


def _value(data, at: int, bits: int = SESSION_BITS) -> int:
    """A session value of an announcement (little-endian, as its DBC signal)."""
    return int.from_bytes(bytes(data[at:at + bits // 8]), "little")


def _tag(template, announcement, data) -> bytes:
    """The truncated MAC of an announcement: CMAC over SecOCDataID and every byte before the MAC."""
    c = template.copy()
    c.update(announcement.data_id.to_bytes(2, "big") + bytes(data[:announcement.mac_byte]))
    return c.finalize()[:announcement.mac_bits // 8]


class SecOC:
    """The SecOC layer of one node's :class:`~shiftbench.port.Port`: secures what it sends, verifies what it takes.

    ``node``: the contract's node name (``PLANT``, ``TCU``, ``BENCH``).  The node
    secures the secured PDUs it sends (their authentic frames go out as secured
    frames, one per verifier) and verifies those whose session message it sends
    (their frames, and only those, are taken; a bare authentic PDU is rejected as
    unsecured); it announces its own session value and takes the other nodes'
    from their announcements (module docstring), which it handles entirely: the
    port never sees them.  ``rng``: the session values (default: the OS's
    cryptographic source).
    """

    def __init__(self, key: bytes, contract, node: str, params: SecOCParams | None = None, rng=None):
        if len(key) != KEY_BYTES:
            raise UsageError(f"a SecOC key has {KEY_BYTES} bytes, not {len(key)}")
        self.key, self.params, self.contract, self.node = key, params or SecOCParams(enabled=True), contract, node
        self._rng = rng or (lambda: secrets.randbits(SESSION_BITS))
        secured = [s for specs in contract.secured.values() for s in specs]
        #: secured PDU name -> the node that verifies it (the sender of its session message)
        self.verifier = {s.name: contract.spec(s.secoc.session).sender for s in secured}
        self.sends = {}                                   # authentic frame ID -> the secured PDUs sent for it
        for s in secured:
            if s.sender == node:
                authentic = contract.spec(s.secoc.authentic).frame_id
                self.sends[authentic] = self.sends.get(authentic, ()) + (s,)
        self.verifies = {s.frame_id: s for s in secured if self.verifier[s.name] == node}
        self.verified_authentic = {contract.spec(s.secoc.authentic).frame_id: s for s in self.verifies.values()}
        self.own = contract.announcements[node]           # this node's announcement
        self.peers = {s.frame_id: s for n, s in contract.announcements.items() if n != node}
        #: what this layer takes beside the frames its node consumes: the other nodes' announcements and the
        #: secured PDUs it verifies (a node's acceptance filter lets them through)
        self.consumes = tuple(s.name for s in (*self.peers.values(), *self.verifies.values()))
        self.session = None                               # this node's session value (None: not drawn yet)
        self.mine = set()                                 # every value it has had
        self.heard = {}                                   # node -> the value it announced last (answered here)
        self.learned = {}                                 # node -> its value, bound to ours: what we secure with
        self.left = collections.defaultdict(set)          # node -> its values learned and replaced since
        self.counters = {s.name: 0 for specs in self.sends.values() for s in specs}   # sender's message counters
        self.state = {s.name: _Verified() for s in self.verifies.values()}
        cyclic = sorted(s.frame_id for s in contract.messages if s.sender == node and s.cycle_time is not None
                        and s.group == "Control" and not s.sensor_kinds)
        self._cycle_id = cyclic[0] if cyclic else None    # one frame of it per own cycle, whatever the sensor kind
        self.cycles = 0
        self._announced_cycle = None
        self._announced_at = 0.0
        self.outbox = []                                  # frames the port sends next
        self.announcements = 0
        self.sessions = 0
        self.withheld = 0                                 # secured PDUs not sent: their verifier's value unknown
        gap = self.own.min_interval or 0.1
        self._gap_cycles = max(1, math.ceil(gap / contract.loop_time - 1e-9))   # GenMsgDelayTime in own cycles
        self._template = CMAC(algorithms.AES(key))

    # --- this node's session ---------------------------------------------------------------------
    def announce(self, new_session: bool = False):
        """Queue this node's announcement; a new session value first when asked (or none yet)."""
        if new_session or self.session is None:
            value = NULL_SESSION
            while value == NULL_SESSION or value in self.mine:
                value = self._rng() & ((1 << SESSION_BITS) - 1)
            self.session = value
            self.mine.add(value)
            self.sessions += 1
            for st in self.state.values():
                st.counter, st.failing_since = 0, None
        a = self.own.announcement
        data = bytearray(self.own.length)
        data[a.value_byte:a.value_byte + a.value_bits // 8] = self.session.to_bytes(a.value_bits // 8, "little")
        for node, at in a.slots.items():
            data[at:at + a.value_bits // 8] = self.heard.get(node, NULL_SESSION).to_bytes(a.value_bits // 8, "little")
        data[a.mac_byte:a.mac_byte + a.mac_bits // 8] = _tag(self._template, a, data)
        self.outbox.append(can.Message(arbitration_id=self.own.frame_id, data=data, is_extended_id=False,
                                       dlc=self.own.length, is_fd=self.own.fd, bitrate_switch=self.own.brs))
        self.announcements += 1
        self._announced_cycle, self._announced_at = self.cycles, time.monotonic()

    def _may_repeat(self) -> bool:
        """Another announcement is due: ``GenMsgDelayTime`` of own cycles since the last, or idle for
        ``idle_announce`` s (no cycles since it)."""
        if self._announced_cycle is None:
            return True
        if self._announced_cycle != self.cycles:
            return self.cycles - self._announced_cycle >= self._gap_cycles
        return time.monotonic() - self._announced_at >= self.params.idle_announce

    def idle(self):
        """Called when the port waited without a frame: an idle node re-announces every ``idle_announce`` s."""
        if self.session is not None and self._announced_cycle == self.cycles and self._may_repeat():
            self.announce()

    def knows(self, name: str) -> bool:
        """True when this node can secure message ``name``: it has taken the value of each of its verifiers."""
        return all(self.verifier[s.name] in self.learned for s in self.contract.secured.get(name, ()))

    # --- sending ---------------------------------------------------------------------------------
    def protect(self, msg) -> list:
        """The frames to put on the bus for ``msg``: its secured PDUs if this node secures it, else ``msg``.

        A secured PDU whose verifier's session value this node has not taken yet is withheld (counted):
        no verifier could take it, and a log would show a genuine frame failing.
        """
        if msg.arbitration_id == self._cycle_id:
            self.cycles += 1
        specs = self.sends.get(msg.arbitration_id)
        if specs is None:
            return [msg]
        out = [self._secure(spec, msg) for spec in specs if self.verifier[spec.name] in self.learned]
        self.withheld += len(specs) - len(out)
        return out

    def _secure(self, spec, msg):
        sc = spec.secoc
        session = self.learned[self.verifier[spec.name]]
        counter = self.counters[spec.name] = (self.counters[spec.name] + 1) % (1 << COUNTER_BITS)
        pdu = bytes(msg.data).ljust(sc.authentic_length, b"\0")
        data = bytearray(spec.length)
        data[:sc.authentic_length] = pdu
        data[sc.fv_byte:sc.fv_byte + sc.fv_bits // 8] = (counter % (1 << sc.fv_bits)).to_bytes(sc.fv_bits // 8, "big")
        mac = self._mac(sc, pdu, session, counter)
        data[sc.mac_byte:sc.mac_byte + len(mac)] = mac
        return can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False, dlc=spec.length,
                           is_fd=spec.fd, bitrate_switch=spec.brs, timestamp=msg.timestamp)

    # --- receiving -------------------------------------------------------------------------------
    def accept(self, msg, rejects):
        """The authentic frame of a verified secured PDU, ``msg`` itself if not secured here, or None.

        Announcements are taken here (None).  Rejections are counted in ``rejects`` (message
        name -> reason -> count: the receiver's counters), those of a secured PDU under the
        authentic PDU's name.
        """
        key = msg.arbitration_id
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return msg
        peer = self.peers.get(key)
        if peer is not None:
            return self._hear(msg, peer, rejects)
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
        if bool(msg.is_fd) != spec.fd:   # the right bytes as a classic frame: not the frame the contract sends
            return self._reject(spec, RejectReason.FORMAT, rejects)
        st = self.state[spec.name]
        reason, candidate = verify(self._template, sc, data, self.session, st.counter, self.params.window)
        if reason is not None:
            return self._reject(spec, reason, rejects)
        pdu = data[:sc.authentic_length]
        st.counter, st.failing_since = candidate, None
        authentic = self.contract.spec(sc.authentic)
        return can.Message(arbitration_id=authentic.frame_id, data=pdu, is_extended_id=False,
                           dlc=sc.authentic_length, timestamp=msg.timestamp)

    def _hear(self, msg, spec, rejects):
        """Take another node's announcement (module docstring); what is refused is counted under its name."""
        a, data = spec.announcement, bytes(msg.data)
        if len(data) != spec.length:
            rejects[spec.name][RejectReason.DLC] += 1
            return None
        if bool(msg.is_fd) != spec.fd:
            rejects[spec.name][RejectReason.FORMAT] += 1
            return None
        if not hmac.compare_digest(data[a.mac_byte:a.mac_byte + a.mac_bits // 8], _tag(self._template, a, data)):
            rejects[spec.name][RejectReason.SECOC_MAC] += 1   # forged, or corrupted: no one without the key made it
            return None
        node = spec.sender
        value, ours = _value(data, a.value_byte, a.value_bits), _value(data, a.slots[self.node], a.value_bits)
        if value == NULL_SESSION or value in self.left[node] or (ours != NULL_SESSION and ours not in self.mine):
            rejects[spec.name][RejectReason.SECOC_FRESHNESS] += 1   # a value replaced since, or another run's
            return None
        new = value != self.heard.get(node)
        self.heard[node] = value
        if ours == self.session and self.learned.get(node) != value:
            if node in self.learned:
                self.left[node].add(self.learned[node])
            self.learned[node] = value
            for specs in self.sends.values():              # the PDUs that node verifies restart their counters
                for s in specs:
                    if self.verifier[s.name] == node:
                        self.counters[s.name] = 0
        if new or (ours != self.session and self._may_repeat()):
            self.announce()                                # answer: bound to its value, with ours
        return None

    def _reject(self, spec, reason, rejects):
        """Count a rejected secured frame; re-announce the session, or resynchronise with a new one."""
        rejects[spec.secoc.authentic][reason] += 1
        st = self.state[spec.name]
        if st.failing_since is None:
            st.failing_since = self.cycles
        if self.cycles - st.failing_since >= self.params.resync_cycles:
            self.announce(new_session=True)            # nothing verifies any more: a new session, the sender restarts
        elif self._may_repeat():
            self.announce()                            # the sender may not have heard the session
        return None

    def _mac(self, sc, pdu, session, counter):
        c = self._template.copy()
        c.update(sc.data_id.to_bytes(2, "big") + bytes(pdu) + _fv_bytes(session, counter))
        return c.finalize()[:sc.mac_bits // 8]

    def describe(self) -> dict:
        """For a node's provenance: the settings and the key's fingerprint (never the key)."""
        return {**self.params.values(), "key_id": key_id(self.key)}
