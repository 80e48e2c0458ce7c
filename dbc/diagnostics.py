"""The TCU's UDS identifiers (``diagnostics.toml`` beside the DBC), for its server and for testers.

The file holds the transport IDs (ISO 15765-2 normal 11-bit addressing), the
session timing, the SecurityAccess algorithm and its secret, the data identifiers
(their format, unit, and for calibration cells the ``Calibration`` field), the
freeze-frame record and the routines.  Bus-free: the TCU's server
(:mod:`shiftbench.tcu.diagnostics`) and the tester (``shiftbench diag``) load the
same :class:`Identifiers`.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import hmac
import struct
from importlib import resources

from ..errors import ContractError

__all__ = ["Identifiers", "DataIdentifier", "Routine", "identifiers", "security_key", "DIAGNOSTICS_RESOURCE"]

DIAGNOSTICS_RESOURCE = "diagnostics.toml"
_ALGORITHMS = {"hmac-sha256": hashlib.sha256}


@dataclasses.dataclass(frozen=True)
class DataIdentifier:
    """One DID: ``format`` a big-endian struct format or ``"ascii"`` (space-padded to ``length`` bytes);
    ``cell``: the ``Calibration`` field it reads and writes (None: read only)."""

    id: int
    name: str
    format: str
    length: int
    unit: str = ""
    doc: str = ""
    cell: str | None = None

    def encode(self, value) -> bytes:
        """The value's bytes (a number outside its format's range saturates; text is cut to ``length``)."""
        if self.format == "ascii":
            return str(value).encode("ascii", "replace")[:self.length].ljust(self.length)
        if self.format[-1] in "fd":
            return struct.pack(self.format, float(value))
        bits = 8 * self.length
        return struct.pack(self.format, min(max(int(value), 0), 2 ** bits - 1))

    def decode(self, data: bytes):
        """The value of ``data`` (exactly ``length`` bytes); ValueError otherwise."""
        if len(data) != self.length:
            raise ValueError(f"{self.name}: {len(data)} bytes, it has {self.length}")
        if self.format == "ascii":
            return data.decode("ascii", "replace").rstrip()
        return struct.unpack(self.format, data)[0]


@dataclasses.dataclass(frozen=True)
class Routine:
    id: int
    name: str
    doc: str = ""


@dataclasses.dataclass(frozen=True)
class Identifiers:
    """The loaded ``diagnostics.toml`` (times in s)."""

    request: int
    response: int
    functional: int
    s3: float
    p2: float
    p2_star: float
    security_level: int
    algorithm: str
    secret: bytes
    seed_bytes: int
    key_bytes: int
    attempts: int
    lockout: float
    dids_per_request: int
    dids: dict            # DID -> DataIdentifier
    freeze_record: int
    freeze_dids: tuple
    routines: dict        # routine ID -> Routine

    def by_name(self, name: str) -> DataIdentifier:
        for did in self.dids.values():
            if did.name == name:
                return did
        raise KeyError(name)

    def routine(self, name: str) -> Routine:
        return next(r for r in self.routines.values() if r.name == name)

    def with_secret(self, secret: str) -> Identifiers:
        """The same identifiers with another SecurityAccess secret (a TCU's ``--diag-secret``)."""
        return dataclasses.replace(self, secret=secret.encode())


def security_key(ids: Identifiers, seed: bytes) -> bytes:
    """The SecurityAccess key of ``seed``: the first ``key_bytes`` bytes of HMAC(secret, seed)."""
    return hmac.new(ids.secret, bytes(seed), _ALGORITHMS[ids.algorithm]).digest()[:ids.key_bytes]


def _did(entry, where) -> DataIdentifier:
    fmt = entry["format"]
    if fmt == "ascii":
        length = int(entry["length"])
    else:
        try:
            length = struct.calcsize(fmt)
        except struct.error:
            raise ContractError(f"{where}: DID {entry['name']}: format {fmt!r} is not a struct format") from None
        if not fmt.startswith(">") or len(fmt) != 2 or fmt[1] not in "BHIfd":
            raise ContractError(f"{where}: DID {entry['name']}: format {fmt!r}: use >B, >H, >I, >f, >d or ascii")
    return DataIdentifier(int(entry["id"]), str(entry["name"]), fmt, length, str(entry.get("unit", "")),
                          str(entry.get("doc", "")), entry.get("cell"))


def load(path=None) -> Identifiers:
    """The identifiers of ``path`` (default: the installed ``diagnostics.toml``); a bad file is a ContractError."""
    import tomllib

    where = path or DIAGNOSTICS_RESOURCE
    try:
        text = (open(path, encoding="utf-8").read() if path else
                (resources.files(__package__) / DIAGNOSTICS_RESOURCE).read_text(encoding="utf-8"))
        doc = tomllib.loads(text)
        t, s, sec = doc["transport"], doc["session"], doc["security"]
        dids = [_did(e, where) for e in doc["did"]]
        ids = Identifiers(
            int(t["request"]), int(t["response"]), int(t["functional"]), float(s["s3"]), float(s["p2"]),
            float(s["p2_star"]), int(sec["level"]), str(sec["algorithm"]), str(sec["secret"]).encode(),
            int(sec["seed_bytes"]), int(sec["key_bytes"]), int(sec["attempts"]), float(sec["lockout"]),
            int(doc["limits"]["dids_per_request"]), {d.id: d for d in dids}, int(doc["freeze_frame"]["record"]),
            tuple(int(i) for i in doc["freeze_frame"]["dids"]),
            {int(r["id"]): Routine(int(r["id"]), str(r["name"]), str(r.get("doc", ""))) for r in doc["routine"]})
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as exc:
        why = f"no {exc.args[0]!r} in it" if isinstance(exc, KeyError) else f"{type(exc).__name__}: {exc}"
        raise ContractError(f"{where}: not a diagnostics identifier file ({why})") from None
    if len(ids.dids) != len(dids) or ids.algorithm not in _ALGORITHMS or not set(ids.freeze_dids) <= set(ids.dids):
        raise ContractError(f"{where}: duplicate DIDs, an unknown algorithm (use {', '.join(_ALGORITHMS)}) or a "
                            f"freeze-frame DID that is not defined")
    return ids


@functools.lru_cache(maxsize=1)
def identifiers() -> Identifiers:
    """The installed identifiers, loaded once."""
    return load()
