"""Encode and check the frames of the contract.

:class:`Sender` turns a dict of physical values into a ``can.Message`` (packed
with the contract's bit layout, :class:`.vector.Layout`; cantools for layouts it
does not cover): values
beyond a signal's range are saturated to it (and counted), wrap-around counters
are taken modulo their width, and protected messages get their alive counter
and CRC.  :class:`Receiver` takes any ``can.Message`` and never raises: frames
with an unknown ID, a wrong length, an E2E error or a value outside its
signal's range are rejected and counted per message and reason.
"""
from __future__ import annotations

import collections
import math
from typing import NamedTuple

import can

from ..errors import ContractError
from .spec import Contract, contract
from .e2e import ACCEPTED, COUNTER_MODULO, E2EStatus, P01Checker, protect
from .enums import RejectReason
from .vector import Layout

__all__ = ["Sender", "Receiver", "Frame", "e2e_reason", "id_name", "EXTENDED"]


_E2E_REASON = {
    E2EStatus.WRONGCRC: RejectReason.WRONGCRC,
    E2EStatus.WRONGSEQUENCE: RejectReason.WRONGSEQUENCE,
    E2EStatus.REPEATED: RejectReason.REPEATED,
}


#: bit 31 marks an extended (29-bit) ID in frame keys (a CAN ID has at most 29 bits)
EXTENDED = 0x8000_0000


def id_name(key: int) -> str:
    """The name of a frame ID in reject counts and log health: ``0x100`` standard, ``0x00000100`` extended.

    ``key`` is the arbitration ID, with :data:`EXTENDED` set for a 29-bit ID;
    extended IDs are written with 8 hex digits, as candump writes them.
    """
    return f"0x{key & ~EXTENDED:08X}" if key & EXTENDED else f"0x{key:03X}"


def _key(msg) -> int:
    return msg.arbitration_id | (EXTENDED if msg.is_extended_id else 0)


def e2e_reason(status: E2EStatus) -> RejectReason:
    """The reject reason of an E2E status a receiver may not use (WRONGCRC, WRONGSEQUENCE, REPEATED)."""
    return _E2E_REASON[status]


class Frame(NamedTuple):
    """An accepted frame: message name, physical signal values, E2E status (None when unprotected)."""

    name: str
    signals: dict
    status: E2EStatus | None


class Sender:
    """Encodes the frames one node sends; keeps the alive counter of each protected message."""

    def __init__(self, contract_: Contract | None = None):
        self.contract = contract_ or contract()
        self.counters = collections.defaultdict(int)
        self.clamped = collections.Counter()   # message name -> values saturated to their range
        self._layouts = {}

    def encode(self, name: str, signals: dict) -> can.Message:
        """The frame ``name`` with ``signals`` (physical units; E2E header filled in for protected messages).

        Raises :class:`ContractError` for an unknown message, unknown or missing
        signals, or a value that is not a finite number.
        """
        spec = self.contract.spec(name)
        extra = set(signals) - set(spec.payload)
        if extra:
            raise ContractError(f"{name}: no signal(s) {', '.join(sorted(extra))} (expected {', '.join(spec.payload)})")
        values = {}
        for key, value in signals.items():
            bits = spec.wrap_bits.get(key)
            if bits is not None:
                values[key] = int(value) % (1 << bits)
                continue
            value = float(value)
            if math.isnan(value):
                raise ContractError(f"{name}.{key} = nan is not a number")
            lo, hi = spec.ranges[key]
            if value < lo or value > hi:
                self.clamped[name] += 1
                value = lo if value < lo else hi
            values[key] = value
        if spec.multiplexer is None and len(values) != len(spec.payload):
            missing = sorted(set(spec.payload) - set(values))
            raise ContractError(f"{name}: cannot encode (missing signal(s) {', '.join(missing)})")
        if spec.protected:
            values["CRC"] = 0
            values["AliveCounter"] = self.counters[name]
        layout = self._layouts.get(name)
        if layout is None:
            layout = self._layouts[name] = Layout(spec.message)
        if layout.vectorised:
            data = bytearray(layout.pack_one(values))
        else:
            try:
                # values are already saturated to their ranges above: cantools need not check them again
                data = bytearray(spec.message.encode(values, scaling=True, padding=False, strict=False))
            except Exception as exc:  # cantools EncodeError / KeyError for missing signals
                raise ContractError(f"{name}: cannot encode ({type(exc).__name__}: {exc})") from None
        if spec.protected:
            protect(data, spec.data_id, self.counters[name])
            self.counters[name] = (self.counters[name] + 1) % COUNTER_MODULO
        return can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False, dlc=spec.length,
                           is_fd=spec.fd, bitrate_switch=spec.brs)


class Receiver:
    """Decodes and checks the frames one node listens to.

    ``names``: the messages this node consumes (default: all); frames of other
    known messages are ignored (counted in :attr:`ignored`), not rejected.
    Call :meth:`end_cycle` once per node cycle: it feeds "no new data" to the
    E2E state of protected messages that did not arrive and advances the
    deadline monitor of every cyclic message.
    """

    def __init__(self, names=None, contract_: Contract | None = None, max_delta_counter: int = 1,
                 deadline_cycles: int = 3):
        self.contract = contract_ or contract()
        specs = self.contract.messages if names is None else [self.contract.spec(n) for n in names]
        self._specs = {s.frame_id: s for s in specs}
        self.deadline_cycles = deadline_cycles
        self.checkers = {s.name: P01Checker(s.data_id, max_delta_counter) for s in specs if s.protected}
        self.rejects = collections.defaultdict(collections.Counter)   # name -> reason -> count
        self.ignored = 0
        self.accepted = collections.Counter()
        self.missing_cycles = {s.name: 0 for s in specs if s.cycle_time is not None}
        self._seen = set()          # protected messages checked this cycle
        self._valid = set()         # messages accepted this cycle

    def _reject(self, key, reason):
        self.rejects[key][reason] += 1
        return None

    def receive(self, msg: can.Message) -> Frame | None:
        """The accepted :class:`Frame`, or ``None`` (rejected, ignored or not a data frame); never raises."""
        try:
            return self._receive(msg)
        except Exception:  # defensive: a receiver must survive any frame
            return self._reject(id_name(getattr(msg, "arbitration_id", 0)), RejectReason.DECODE)

    def _receive(self, msg):
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return self._reject(id_name(_key(msg)), RejectReason.NOT_DATA)
        spec = self._specs.get(msg.arbitration_id)
        if spec is None:
            if msg.arbitration_id in self.contract.by_id:
                self.ignored += 1
                return None
            return self._reject(id_name(msg.arbitration_id), RejectReason.UNKNOWN_ID)
        data = bytes(msg.data)
        if len(data) != spec.length:
            return self._reject(spec.name, RejectReason.DLC)
        status = None
        if spec.protected:
            self._seen.add(spec.name)
            status = self.checkers[spec.name].check(data)
            if status not in ACCEPTED:
                return self._reject(spec.name, e2e_reason(status))
        try:
            values = spec.message.decode(data, decode_choices=False, scaling=True)
        except Exception:
            return self._reject(spec.name, RejectReason.DECODE)
        ranges = spec.ranges
        for key, value in values.items():
            lo, hi = ranges[key]
            # relative slack: the decoded range ends may differ from the DBC limits in the last bit
            if not lo - 1e-9 * (abs(lo) + 1) <= value <= hi + 1e-9 * (abs(hi) + 1):
                return self._reject(spec.name, RejectReason.RANGE)
        self.accepted[spec.name] += 1
        self._valid.add(spec.name)
        return Frame(spec.name, values, status)

    def end_cycle(self):
        """Close one node cycle: NONEWDATA for protected messages not seen, deadline counters for all."""
        for name, checker in self.checkers.items():
            if name not in self._seen and name in self.missing_cycles:
                checker.check(None)
        for name in self.missing_cycles:
            self.missing_cycles[name] = 0 if name in self._valid else self.missing_cycles[name] + 1
        self._seen.clear()
        self._valid.clear()

    def status(self, name) -> E2EStatus:
        """Last E2E status of a protected message."""
        return self.checkers[name].status

    def timed_out(self, name) -> bool:
        """True when ``name`` has had no valid frame for ``deadline_cycles`` consecutive cycles."""
        return self.missing_cycles[name] >= self.deadline_cycles

    def reject_count(self, name=None) -> int:
        """Rejected frames of one message (or unknown-ID key), or of all."""
        if name is not None:
            return sum(self.rejects[name].values())
        return sum(sum(c.values()) for c in self.rejects.values())
