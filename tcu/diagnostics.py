"""The TCU's UDS server (ISO 14229-1): request bytes in, response bytes out, bus-free.

:class:`DiagnosticServer` serves one TCU (the :class:`~.node.TcuNode` it reads and acts
on, duck-typed) with the identifiers of ``dbc/diagnostics.toml``
(:mod:`shiftbench.dbc.diagnostics`); requests are parsed and responses built with
udsoncan's ``Request``/``Response``, its service classes and constants.  Services:

* DiagnosticSessionControl (0x10): default (1) and extended (3); a non-default session
  ends after ``s3`` s without a request (security locked again);
* TesterPresent (0x3E), also functional with the suppress-positive-response bit;
* SecurityAccess (0x27): requestSeed / sendKey of the file's level, in the extended
  session; key = HMAC-SHA256(secret, seed) cut to ``key_bytes`` (the secret is the
  file's or the TCU's ``--diag-secret``, never the SecOC key); ``attempts`` invalid keys
  lock seeds out for ``lockout`` s;
* ReadDataByIdentifier (0x22): gear, shift phase, speeds, pressures, adaptation,
  calibration cells, software identification (at most ``dids_per_request`` per request);
* WriteDataByIdentifier (0x2E): calibration cells, extended session after SecurityAccess;
  a value the calibration's bounds refuse is out of range;
* ReadDTCInformation (0x19): the fault memory (tcu/safety.py) as DTCs (fault code << 8),
  with status bits testFailed (active), testFailedThisOperationCycle and pendingDTC
  (failed since the last ECUReset or clear), confirmedDTC and testFailedSinceLastClear
  (held in the memory); sub-functions 0x01, 0x02, 0x04 (the freeze frame), 0x0A;
* ClearDiagnosticInformation (0x14): all groups (0xFFFFFF) or one DTC;
* RoutineControl (0x31): reset adaptation, a test shift (start; results);
* ECUReset (0x11): hard (1) and soft (3) reset of the diagnostic layer: default session,
  security locked, a new operation cycle of the DTC status; the control loop runs on
  (a bench's powertrain is reset with BenchReset).

Every wrong request gets its negative response (ISO 14229-1 NRC), counted in
:attr:`DiagnosticServer.negative` by NRC name; functional requests get none for an
unsupported service, sub-function or identifier.  Times in s from ``clock``.
"""
from __future__ import annotations

import collections
import functools
import os
import time

from udsoncan import Dtc, Request, Response, services
from udsoncan.BaseService import BaseService

from ..dbc.diagnostics import Identifiers, identifiers, security_key
from ..dbc.enums import ShiftPhase, gear_code
from ..errors import ParameterError

__all__ = ["DiagnosticServer", "dtc_of", "STATUS_AVAILABILITY"]

NRC = Response.Code
Session = services.DiagnosticSessionControl.Session
DTCInfo = services.ReadDTCInformation.Subfunction
#: the status bits this server supports (testFailed, this operation cycle, pending, confirmed, since last clear)
STATUS_AVAILABILITY = 0x2F
ALL_GROUPS = 0xFFFFFF
#: functional requests answer none of these (ISO 14229-1, 7.5)
_SILENT_FUNCTIONAL = {NRC.ServiceNotSupported, NRC.SubFunctionNotSupported, NRC.RequestOutOfRange,
                      NRC.ServiceNotSupportedInActiveSession, NRC.SubFunctionNotSupportedInActiveSession}


def dtc_of(code: int) -> int:
    """The 3-byte DTC of a fault-memory code: the code, failure type byte 0."""
    return code << 8


class Refused(Exception):
    """A negative response: its NRC."""

    def __init__(self, nrc):
        super().__init__(nrc)
        self.nrc = nrc


class DiagnosticServer:
    """UDS for ``tcu``; :meth:`handle` one request, :meth:`after_cycle` at the end of each control cycle."""

    def __init__(self, tcu, ids: Identifiers | None = None, clock=time.monotonic, seeds=os.urandom):
        self.tcu, self.ids, self.clock, self.seeds = tcu, ids or identifiers(), clock, seeds
        self.requests = 0
        self.negative = collections.Counter()   # NRC name -> negative responses sent
        self.freeze = {}           # fault code -> {DID: bytes} at the end of the cycle it was set in
        self._counts = {}          # fault code -> occurrences seen (a new one is a new failure)
        self._this_cycle = set()   # codes failed in this operation cycle (since the last reset or clear)
        self._failed_keys = 0      # invalid keys in a row; the lock-out outlives sessions and resets
        self._locked_until = 0.0
        self._reset_layer()
        self._live = self._live_values()
        missing = {d.name for d in self.ids.dids.values() if d.cell is None} - set(self._live) | {
            f"{d.name} (cell {d.cell})" for d in self.ids.dids.values() if d.cell and not hasattr(tcu.cal, d.cell)}
        if missing:
            raise ParameterError(f"diagnostics identifiers without a value in the TCU: {', '.join(sorted(missing))}")

    def _reset_layer(self):
        self.session = Session.defaultSession
        self.unlocked = False
        self._seed = None
        self._last_request = self.clock()

    # --- what the TCU shows -----------------------------------------------------------------------
    def _live_values(self):
        tcu = self.tcu

        def last(i, field, default=0):
            return getattr(tcu.last[i], field) if tcu.last is not None else default

        from .. import __version__
        digest = [None, ""]   # (calibration, its SHA-256): hashing every value takes a millisecond

        def calibration_digest():
            if digest[0] is not tcu.cal:
                digest[:] = tcu.cal, tcu.cal.summary()["sha256"]
            return digest[1]

        return {
            "ActiveDiagnosticSession": lambda: self.session,
            "EcuSoftwareNumber": lambda: f"shiftbench {__version__}",
            "SystemName": lambda: "shiftbench TCU",
            "CalibrationDigest": calibration_digest,
            "ControlSoftware": lambda: "/".join((tcu.strategy.name, tcu.quality,
                                                 tcu.source.describe()["source"])),
            "PlantCycle": lambda: last(0, "cycle"),
            "Gear": lambda: gear_code(last(2, "gear", 1)),
            "TargetGear": lambda: gear_code(last(2, "target_gear", 1)),
            "ShiftPhase": lambda: int(last(2, "phase", ShiftPhase.IDLE)),
            "InputShaftSpeed": lambda: last(0, "w_1"),
            "OutputShaftSpeed": lambda: last(0, "w_2"),
            "WheelSpeed": lambda: last(0, "w_wf"),
            "EngineSpeed": lambda: last(0, "w_e"),
            "PressureC1": lambda: last(0, "P_c1"),
            "PressureC2": lambda: last(0, "P_c2"),
            "CommandC1": lambda: last(1, "P_d1"),
            "CommandC2": lambda: last(1, "P_d2"),
            "LearnedFillTime": lambda: tcu.adaptation.signals()["LearnedFillTime"],
            "LearnedFriction": lambda: tcu.adaptation.learned.friction,
            "ShiftsLearned": lambda: tcu.adaptation.learned.shifts,
            "AdaptOutcome": lambda: int(tcu.adaptation.outcome),
            "NegativeResponses": lambda: sum(self.negative.values()),
        }

    def value(self, did) -> bytes:
        d = self.ids.dids[did]
        return d.encode(getattr(self.tcu.cal, d.cell) if d.cell is not None else self._live[d.name]())

    def line(self) -> str:
        """The server's summary: requests and negative responses by NRC."""
        nrcs = ", ".join(f"{n} {name}" for name, n in sorted(self.negative.items()))
        return (f"tcu: diagnostics: {self.requests} requests, {sum(self.negative.values())} negative responses"
                + (f" ({nrcs})" if nrcs else ""))

    # --- the control loop's side ------------------------------------------------------------------
    def after_cycle(self):
        """The end of a control cycle: a fault-memory entry set in it gets its freeze frame; the S3 timer."""
        entries = self.tcu.safety.memory.entries
        if (entries or self._counts) and (len(entries) != len(self._counts) or
                                          any(self._counts[c] != e.count for c, e in entries.items())):
            for code, e in entries.items():
                if self._counts.get(code) != e.count:
                    self._counts[code] = e.count
                    self._this_cycle.add(code)
                    self.freeze.setdefault(code, {d: self.value(d) for d in self.ids.freeze_dids})
        if self.session != Session.defaultSession and self.clock() - self._last_request > self.ids.s3:
            self._reset_layer()

    # --- requests ---------------------------------------------------------------------------------
    def handle(self, payload: bytes, functional: bool = False) -> bytes | None:
        """The response to one request (None: none is sent -- suppressed, or a functional request's NRC)."""
        self.requests += 1
        now = self.clock()
        if self.session != Session.defaultSession and now - self._last_request > self.ids.s3:
            self._reset_layer()
        self._last_request = now
        req = _parse(bytes(payload))
        try:
            if req is None:
                service = _unknown(payload[0] if payload else 0)
                raise Refused(NRC.ServiceNotSupported)
            service = req.service
            if service.use_subfunction() and req.subfunction is None:
                raise Refused(NRC.IncorrectMessageLengthOrInvalidFormat)
            data = self._SERVICES[service](self, req, req.data or b"")
        except Refused as r:
            if functional and r.nrc in _SILENT_FUNCTIONAL:
                return None
            self.negative[_nrc_name(r.nrc)] += 1
            return _negative(service, r.nrc)
        if req.suppress_positive_response:
            return None
        # Response(...).get_payload() is this; building a Response looks its code's name up (~0.5 ms)
        sub = bytes([req.subfunction]) if service.use_subfunction() else b""
        return bytes([service.response_id()]) + sub + data

    def _extended(self, secured=False):
        if self.session != Session.extendedDiagnosticSession:
            raise Refused(NRC.ServiceNotSupportedInActiveSession)
        if secured and not self.unlocked:
            raise Refused(NRC.SecurityAccessDenied)

    @staticmethod
    def _length(data, n):
        if len(data) != n:
            raise Refused(NRC.IncorrectMessageLengthOrInvalidFormat)

    def _session(self, req, data):
        self._length(data, 0)
        if req.subfunction not in (Session.defaultSession, Session.extendedDiagnosticSession):
            raise Refused(NRC.SubFunctionNotSupported)
        self._reset_layer()   # a session change locks security again (ISO 14229-1, 9.2)
        self.session = req.subfunction
        return round(self.ids.p2 * 1000).to_bytes(2, "big") + round(self.ids.p2_star * 100).to_bytes(2, "big")

    def _tester_present(self, req, data):
        self._length(data, 0)
        if req.subfunction != 0:
            raise Refused(NRC.SubFunctionNotSupported)
        return b""

    def _security(self, req, data):
        level = self.ids.security_level
        if req.subfunction not in (level, level + 1):
            raise Refused(NRC.SubFunctionNotSupported)
        if self.session != Session.extendedDiagnosticSession:
            raise Refused(NRC.SubFunctionNotSupportedInActiveSession)
        if req.subfunction == level:
            self._length(data, 0)
            if self.clock() < self._locked_until:
                raise Refused(NRC.RequiredTimeDelayNotExpired)
            if self.unlocked:
                return bytes(self.ids.seed_bytes)   # already unlocked: the zero seed
            self._seed = bytes(self.seeds(self.ids.seed_bytes))
            return self._seed
        self._length(data, self.ids.key_bytes)
        if self._seed is None:
            raise Refused(NRC.RequestSequenceError)
        seed, self._seed = self._seed, None
        if data != security_key(self.ids, seed):
            self._failed_keys += 1
            if self._failed_keys >= self.ids.attempts:
                self._failed_keys, self._locked_until = 0, self.clock() + self.ids.lockout
                raise Refused(NRC.ExceedNumberOfAttempts)
            raise Refused(NRC.InvalidKey)
        self.unlocked, self._failed_keys = True, 0
        return b""

    def _read(self, req, data):
        if not data or len(data) % 2:
            raise Refused(NRC.IncorrectMessageLengthOrInvalidFormat)
        dids = [int.from_bytes(data[i:i + 2], "big") for i in range(0, len(data), 2)]
        if len(dids) > self.ids.dids_per_request:
            raise Refused(NRC.IncorrectMessageLengthOrInvalidFormat)
        if any(d not in self.ids.dids for d in dids):
            raise Refused(NRC.RequestOutOfRange)
        return b"".join(d.to_bytes(2, "big") + self.value(d) for d in dids)

    def _write(self, req, data):
        if len(data) < 3:
            raise Refused(NRC.IncorrectMessageLengthOrInvalidFormat)
        did = int.from_bytes(data[:2], "big")
        d = self.ids.dids.get(did)
        if d is None or d.cell is None:
            raise Refused(NRC.RequestOutOfRange)
        self._extended(secured=True)
        self._length(data[2:], d.length)
        try:
            cal = self.tcu.cal.replace(**{d.cell: d.decode(data[2:])})
        except (ParameterError, ValueError):   # outside the calibration's bounds, or not a number
            raise Refused(NRC.RequestOutOfRange) from None
        self.tcu.cal = self.tcu.adaptation.cal = cal   # the next shift runs with it (Adaptation.calibration)
        return data[:2]

    def _status(self, code, entry):
        s = Dtc.Status()
        s.test_failed = entry.active
        s.test_failed_this_operation_cycle = s.pending = code in self._this_cycle
        s.confirmed = s.test_failed_since_last_clear = True   # held in the memory: set at its first failure
        return s.get_byte_as_int() & STATUS_AVAILABILITY

    def _dtc_info(self, req, data):
        entries = self.tcu.safety.memory.entries
        sub = req.subfunction
        if sub in (DTCInfo.reportNumberOfDTCByStatusMask, DTCInfo.reportDTCByStatusMask):
            self._length(data, 1)
            found = [(c, st) for c, e in sorted(entries.items()) if (st := self._status(c, e)) & data[0]]
            if sub == DTCInfo.reportNumberOfDTCByStatusMask:
                # DTC format identifier 0x01: ISO 14229-1 DTC format
                return bytes([STATUS_AVAILABILITY, 0x01]) + len(found).to_bytes(2, "big")
            return bytes([STATUS_AVAILABILITY]) + b"".join(dtc_of(c).to_bytes(3, "big") + bytes([st])
                                                          for c, st in found)
        if sub == DTCInfo.reportSupportedDTCs:
            self._length(data, 0)
            return bytes([STATUS_AVAILABILITY]) + b"".join(dtc_of(c).to_bytes(3, "big") + bytes([self._status(c, e)])
                                                          for c, e in sorted(entries.items()))
        if sub == DTCInfo.reportDTCSnapshotRecordByDTCNumber:
            self._length(data, 4)
            dtc, record = int.from_bytes(data[:3], "big"), data[3]
            code = dtc >> 8
            if dtc & 0xFF or code not in entries or record not in (self.ids.freeze_record, 0xFF):
                raise Refused(NRC.RequestOutOfRange)
            out = dtc.to_bytes(3, "big") + bytes([self._status(code, entries[code])])
            frame = self.freeze.get(code)
            if frame is not None:
                out += bytes([self.ids.freeze_record, len(frame)]) + b"".join(
                    did.to_bytes(2, "big") + value for did, value in frame.items())
            return out
        raise Refused(NRC.SubFunctionNotSupported)

    def _clear(self, req, data):
        self._length(data, 3)
        group = int.from_bytes(data, "big")
        memory = self.tcu.safety.memory
        if group == ALL_GROUPS:
            codes = list(memory.entries)
        elif group & 0xFF == 0 and group >> 8 in memory.entries:
            codes = [group >> 8]
        else:
            raise Refused(NRC.RequestOutOfRange)
        for code in codes:
            del memory.entries[code]
            self._counts.pop(code, None)
            self.freeze.pop(code, None)
            self._this_cycle.discard(code)
        return b""

    def _routine(self, req, data):
        if len(data) < 2:
            raise Refused(NRC.IncorrectMessageLengthOrInvalidFormat)
        rid, option = int.from_bytes(data[:2], "big"), data[2:]
        routine = self.ids.routines.get(rid)
        control = services.RoutineControl.ControlType
        if routine is None:
            raise Refused(NRC.RequestOutOfRange)
        self._extended(secured=True)
        tcu = self.tcu
        if routine.name == "ResetAdaptation" and req.subfunction == control.startRoutine:
            self._length(option, 0)
            tcu.adaptation.reset()
            return data[:2]
        if routine.name == "TestShift" and req.subfunction == control.startRoutine:
            self._length(option, 1)
            if option[0] not in (1, 2):
                raise Refused(NRC.RequestOutOfRange)
            phase = ShiftPhase(int(tcu.last[2].phase)) if tcu.last is not None else ShiftPhase.IDLE
            if tcu.last is None or phase.active or tcu.safety.active:
                raise Refused(NRC.ConditionsNotCorrect)
            tcu.test_shift(option[0])
            return data[:2]
        if routine.name == "TestShift" and req.subfunction == control.requestRoutineResults:
            self._length(option, 0)
            return data[:2] + self.value(self.ids.by_name("ShiftPhase").id) + self.value(self.ids.by_name("Gear").id)
        raise Refused(NRC.SubFunctionNotSupported)

    def _reset(self, req, data):
        self._length(data, 0)
        if req.subfunction not in (services.ECUReset.ResetType.hardReset, services.ECUReset.ResetType.softReset):
            raise Refused(NRC.SubFunctionNotSupported)
        self._reset_layer()
        self._this_cycle = set()   # a new operation cycle
        return b""

    _SERVICES = {
        services.DiagnosticSessionControl: _session,
        services.TesterPresent: _tester_present,
        services.SecurityAccess: _security,
        services.ReadDataByIdentifier: _read,
        services.WriteDataByIdentifier: _write,
        services.ReadDTCInformation: _dtc_info,
        services.ClearDiagnosticInformation: _clear,
        services.RoutineControl: _routine,
        services.ECUReset: _reset,
    }


_SERVED = {service.request_id(): service for service in DiagnosticServer._SERVICES}


def _parse(payload: bytes) -> Request | None:
    """udsoncan's ``Request`` of ``payload``, None for a service not served.

    As ``Request.from_payload``, with the service looked up among those served: ``from_payload`` walks
    every udsoncan service class for each request (~0.3 ms on a loaded machine, inside the TCU's loop).
    """
    service = _SERVED.get(payload[0]) if payload else None
    if service is None:
        return None
    if not service.use_subfunction():
        return Request(service, data=payload[1:])
    if len(payload) < 2:
        return Request(service)
    return Request(service, subfunction=payload[1] & 0x7F, suppress_positive_response=bool(payload[1] & 0x80),
                   data=payload[2:])


@functools.lru_cache(maxsize=None)
def _nrc_name(nrc: int) -> str:
    return NRC.get_name(nrc)


@functools.lru_cache(maxsize=256)
def _negative(service, nrc: int) -> bytes:
    """The negative response of ``service`` with ``nrc`` (udsoncan's ``Response``; built once each)."""
    return Response(service, code=nrc).get_payload()


@functools.lru_cache(maxsize=256)
def _unknown(sid):
    """A udsoncan service for a request ID it does not know (or serves here): its negative response names it."""
    return type("UnsupportedService", (BaseService,), {"_sid": sid})
