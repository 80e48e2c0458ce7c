"""Encode and check the frames of the contract.

:class:`Sender` turns a dict of physical values into a ``can.Message``: values
beyond a signal's range are saturated to it (and counted), wrap-around counters
are taken modulo their width, and protected messages get their alive counter
and CRC.  :class:`Receiver` takes any ``can.Message`` and never raises: frames
with an unknown ID, a wrong length, the wrong frame format (classic CAN or CAN
FD, as the DBC says), an E2E error or a value outside its signal's range are rejected and counted per message and reason.

Both work frame by frame, a few hundred times per simulated second per node,
so each message's codec is compiled once (:func:`compile_encoder`,
:func:`compile_decoder`): its bit layout, scaling, saturation and range checks
become one straight-line Python function, a few times faster than cantools'
generic ``encode``/``decode`` and bit for bit the same (the tests compare them
on every message).  Layouts the compiler does not cover (big-endian or float
signals of another vehicle's DBC, multiplexed decoding) go through cantools.
"""
from __future__ import annotations

import collections
import functools
from typing import NamedTuple

import can

from ..errors import ContractError
from .spec import Contract, MessageSpec, contract
from .e2e import ACCEPTED, COUNTER_MODULO, E2EStatus, P01Checker, protect
from .enums import RejectReason
from .vector import Layout

__all__ = ["Sender", "Receiver", "Frame", "e2e_reason", "id_name", "EXTENDED", "compile_encoder", "compile_decoder"]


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


#: ``Frame(name, signals, status)`` from a tuple without the named tuple's Python-level ``__new__`` (every frame)
_frame = functools.partial(tuple.__new__, Frame)


# --- the compiled per-message codec ---------------------------------------------------------------

def _raw_range(sig):
    return (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)


def _linear(sig):
    """(scale, offset) of ``raw * scale + offset`` as cantools decodes: ints where its result is an int."""
    kind = int if isinstance(sig.conversion.raw_to_scaled(1, False), int) else float
    return kind(sig.scale), kind(sig.offset)


def _function(name, args, lines, namespace):
    code = f"def {name}({', '.join(args)}):\n" + "".join(f"    {line}\n" for line in lines)
    exec(compile(code, f"<shiftbench codec {name}>", "exec"), namespace)
    return namespace[name]


_COMPILED = {}   # (id of the MessageSpec, what) -> (the spec, kept alive for its id, compiled function)


def _cached(spec, what, make):
    key = (id(spec), what)
    hit = _COMPILED.get(key)
    if hit is None:
        hit = _COMPILED[key] = (spec, make())
    return hit[1]


def compile_encoder(spec: MessageSpec, names: tuple):
    """``f(clamped, counter, *values) -> can.Message``: the frame of physical ``values`` of signals ``names``.

    The rules of :meth:`Sender.encode`: wrap-around counters modulo their width,
    other values saturated to their signal's range (each saturation counted in
    ``clamped[spec.name]``), rounded to the signal's resolution, NaN refused; a
    protected message gets the alive counter ``counter`` and its CRC
    (:func:`.e2e.protect`).  Raises :class:`ContractError` for ``names`` the
    message does not have, or (unless multiplexed) does not cover.  Compiled
    once per message and signal order.
    """
    _check_names(spec, names)
    return _cached(spec, names, lambda: _encoder_function(spec, names))


def _encoder_function(spec, names):
    env = {"_name": spec.name, "_nan": _not_a_number, "_Message": can.Message, "_protect": protect}
    lines = ["w = 0"]
    for i, key in enumerate(names):
        sig = spec.message.get_signal_by_name(key)
        lo_raw, hi_raw = _raw_range(sig)
        scaled = f"round((x - {sig.offset!r}) / {sig.scale!r})"
        bits = spec.wrap_bits.get(key)
        if bits is not None:
            lines.append(f"x = int(v{i}) % {1 << bits}")
            if sig.scale == 1 and sig.offset == 0:
                scaled = "x"
        else:
            lo, hi = spec.ranges[key]
            lines += [f"x = float(v{i})",
                      f"if x != x: _nan({spec.name!r}, {key!r})",
                      f"if x < {lo!r}: x = {lo!r}; _clamped[_name] += 1",
                      f"elif x > {hi!r}: x = {hi!r}; _clamped[_name] += 1"]
        lines += [f"r = {scaled}",
                  f"if r < {lo_raw}: r = {lo_raw}",
                  f"elif r > {hi_raw}: r = {hi_raw}",
                  f"w |= (r & {(1 << sig.length) - 1}) << {sig.start}"]
    lines.append(f"data = bytearray(w.to_bytes({spec.length}, 'little'))")
    if spec.protected:
        lines.append(f"_protect(data, {spec.data_id}, _counter)")
    fd = f", is_fd=True, bitrate_switch={spec.brs}" if spec.fd else ""
    lines.append(f"return _Message(arbitration_id={spec.frame_id}, data=data, is_extended_id=False, "
                 f"dlc={spec.length}{fd})")
    return _function(f"encode_{spec.name}", ["_clamped", "_counter"] + [f"v{i}" for i in range(len(names))],
                     lines, env)


def _check_names(spec, names):
    """ContractError for signal ``names`` the message does not have, or (unless multiplexed) does not cover."""
    extra = set(names) - set(spec.payload)
    if extra:
        raise ContractError(f"{spec.name}: no signal(s) {', '.join(sorted(extra))} "
                            f"(expected {', '.join(spec.payload)})")
    if spec.multiplexer is None and len(set(names)) != len(spec.payload):
        missing = sorted(set(spec.payload) - set(names))
        raise ContractError(f"{spec.name}: cannot encode (missing signal(s) {', '.join(missing)})")


def _not_a_number(message, signal):
    raise ContractError(f"{message}.{signal} = nan is not a number")


def compile_decoder(spec: MessageSpec):
    """``f(data) -> dict | None``: physical values of a frame of ``spec`` (its length checked by the caller).

    Values as cantools' ``decode(scaling=True, decode_choices=False)`` gives them
    (int for integer conversions); None when a value lies outside its signal's
    range (with a relative slack of 1e-9: the decoded range ends may differ from
    the DBC limits in the last bit).  Only the checks a raw value can fail are
    compiled in.  Not for multiplexed messages.  Compiled once per message.
    """
    return _cached(spec, "decode", lambda: _decoder_function(spec))


def _decoder_function(spec):
    lines = ["w = int.from_bytes(data, 'little')"]
    for i, sig in enumerate(spec.message.signals):
        lo_raw, hi_raw = _raw_range(sig)
        lines.append(f"r = (w >> {sig.start}) & {(1 << sig.length) - 1}")
        if sig.is_signed:
            lines.append(f"if r > {hi_raw}: r -= {1 << sig.length}")
        scale, offset = _linear(sig)
        identity = (scale, offset) == (1, 0) and isinstance(scale, int)
        lines.append(f"v{i} = r" if identity else f"v{i} = r * {scale!r} + {offset!r}")
        lo, hi = spec.ranges[sig.name]
        lo, hi = lo - 1e-9 * (abs(lo) + 1), hi + 1e-9 * (abs(hi) + 1)
        ends = [r * scale + offset for r in (lo_raw, hi_raw)]
        if not lo <= min(ends) <= max(ends) <= hi:   # raw * scale + offset is monotonic in raw
            lines.append(f"if not {lo!r} <= v{i} <= {hi!r}: return None")
    lines.append("return {" + ", ".join(f"{s.name!r}: v{i}" for i, s in enumerate(spec.message.signals)) + "}")
    return _function(f"decode_{spec.name}", ["data"], lines, {})


class Sender:
    """Encodes the frames one node sends; keeps the alive counter of each protected message."""

    def __init__(self, contract_: Contract | None = None):
        self.contract = contract_ or contract()
        self.counters = collections.defaultdict(int)
        self.clamped = collections.Counter()   # message name -> values saturated to their range
        self._encoders = {}                    # (name, signal names) -> (spec, compiled encoder or None)

    def encode(self, name: str, signals: dict) -> can.Message:
        """The frame ``name`` with ``signals`` (physical units; E2E header filled in for protected messages).

        Raises :class:`ContractError` for an unknown message, unknown or missing
        signals, or a value that is not a finite number.
        """
        key = (name, tuple(signals))
        entry = self._encoders.get(key)
        if entry is None:
            entry = self._encoders[key] = self._encoder(name, key[1])
        spec, encoder = entry
        counter = self.counters[name]
        if encoder is None:
            msg = self._encode_cantools(spec, signals, counter)
        else:
            try:
                msg = encoder(self.clamped, counter, *signals.values())
            except (TypeError, ValueError) as exc:   # a value that is not a number at all
                raise ContractError(f"{name}: cannot encode ({type(exc).__name__}: {exc})") from None
        if spec.data_id is not None:
            self.counters[name] = (counter + 1) % COUNTER_MODULO
        return msg

    def _encoder(self, name, names):
        spec = self.contract.spec(name)
        if Layout(spec.message).vectorised:
            return spec, compile_encoder(spec, names)
        _check_names(spec, names)
        return spec, None

    def _encode_cantools(self, spec, signals, counter):
        values = {}
        for key, value in signals.items():
            bits = spec.wrap_bits.get(key)
            if bits is not None:
                values[key] = int(value) % (1 << bits)
                continue
            value = float(value)
            if value != value:
                _not_a_number(spec.name, key)
            lo, hi = spec.ranges[key]
            if value < lo or value > hi:
                self.clamped[spec.name] += 1
                value = lo if value < lo else hi
            values[key] = value
        if spec.protected:
            values["CRC"] = 0
            values["AliveCounter"] = counter
        try:
            # values are already saturated to their ranges above: cantools need not check them again
            data = bytearray(spec.message.encode(values, scaling=True, padding=False, strict=False))
        except Exception as exc:  # cantools EncodeError / KeyError for missing signals
            raise ContractError(f"{spec.name}: cannot encode ({type(exc).__name__}: {exc})") from None
        if spec.protected:
            protect(data, spec.data_id, counter)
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
        self.deadline_cycles = deadline_cycles
        self.checkers = {s.name: P01Checker(s.data_id, max_delta_counter) for s in specs if s.protected}
        # frame ID -> (spec, compiled decoder or None, E2E checker or None)
        self._consumed = {s.frame_id: (s, compile_decoder(s) if Layout(s.message).vectorised and s.multiplexer is None else None,
                                       self.checkers.get(s.name)) for s in specs}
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
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                return self._reject(id_name(_key(msg)), RejectReason.NOT_DATA)
            entry = self._consumed.get(msg.arbitration_id)
            if entry is None:
                if msg.arbitration_id in self.contract.by_id:
                    self.ignored += 1
                    return None
                return self._reject(id_name(msg.arbitration_id), RejectReason.UNKNOWN_ID)
            spec, decoder, checker = entry
            data = bytes(msg.data)
            if len(data) != spec.length:
                return self._reject(spec.name, RejectReason.DLC)
            if bool(msg.is_fd) != spec.fd:
                return self._reject(spec.name, RejectReason.FORMAT)
            status = None
            if checker is not None:
                self._seen.add(spec.name)
                status = checker.check(data)
                if status not in ACCEPTED:
                    return self._reject(spec.name, e2e_reason(status))
            if decoder is not None:
                values = decoder(data)
            else:
                try:
                    values = spec.message.decode(data, decode_choices=False, scaling=True)
                except Exception:
                    return self._reject(spec.name, RejectReason.DECODE)
                values = values if self._in_range(spec, values) else None
            if values is None:
                return self._reject(spec.name, RejectReason.RANGE)
            self.accepted[spec.name] += 1
            self._valid.add(spec.name)
            return _frame((spec.name, values, status))
        except Exception:  # defensive: a receiver must survive any frame
            return self._reject(id_name(getattr(msg, "arbitration_id", 0)), RejectReason.DECODE)

    @staticmethod
    def _in_range(spec, values):
        for key, value in values.items():
            lo, hi = spec.ranges[key]
            # relative slack: the decoded range ends may differ from the DBC limits in the last bit
            if not lo - 1e-9 * (abs(lo) + 1) <= value <= hi + 1e-9 * (abs(hi) + 1):
                return False
        return True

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
