"""Typed, validated parameter sets loadable from TOML.

Both nodes load their calibrations this way (the plant its physical
parameters, the TCU its calibration), so the helper lives beside the
communication contract that is the only thing ``plant`` and ``tcu`` share.

A parameter set is a frozen dataclass whose fields carry a ``unit`` and a
``check`` in their metadata; :func:`validate` enforces the checks and
:func:`from_toml` builds an instance from one TOML table.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib


class ParameterError(ValueError):
    """A parameter value or parameter file is invalid; the message names the parameter."""


_CHECKS = {
    "positive": (lambda v: v > 0, "must be > 0"),
    "nonnegative": (lambda v: v >= 0, "must be >= 0"),
    "fraction": (lambda v: 0 <= v <= 1, "must be within [0, 1]"),
    "finite": (lambda v: True, "must be finite"),
    "count": (lambda v: v >= 1 and v == int(v), "must be a whole number >= 1"),
    "index": (lambda v: v >= 0 and v == int(v), "must be a whole number >= 0"),
}


def param(default, unit="", check="finite", doc=""):
    """A dataclass field for a physical parameter with its unit and validity check."""
    return dataclasses.field(default=default, metadata={"unit": unit, "check": check, "doc": doc})


def validate(obj):
    """Raise :class:`ParameterError` naming the first field that violates its check."""
    name = type(obj).__name__
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        check = f.metadata.get("check")
        if check is None or isinstance(value, (str, bool)):
            continue
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise ParameterError(f"{name}.{f.name} = {value!r} is not a number") from None
        if not math.isfinite(number):
            raise ParameterError(f"{name}.{f.name} = {value!r} must be finite")
        ok, what = _CHECKS[check]
        if not ok(number):
            unit = f" {f.metadata['unit']}" if f.metadata.get("unit") else ""
            raise ParameterError(f"{name}.{f.name} = {value!r}{unit} {what}")


def from_mapping(cls, mapping, where="parameters"):
    """Build ``cls`` from a mapping of field names to values; unknown names are an error."""
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(known))
    if unknown:
        raise ParameterError(f"{where}: unknown parameter(s) {', '.join(unknown)} for {cls.__name__}")
    values = {}
    for key, value in mapping.items():
        default = known[key].default
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(default, (int, float)) and not isinstance(default, bool) and not isinstance(value, (int, float)):
            raise ParameterError(f"{where}: {key} = {value!r} is not a number")
        values[key] = value
    return cls(**values)


def read_toml(path):
    """Read a TOML file, turning missing files and syntax errors into :class:`ParameterError`."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ParameterError(f"{path}: no such parameter file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{path}: not valid TOML ({exc})") from None


def from_toml(cls, path, table):
    """Build ``cls`` from table ``[table]`` of a TOML file (missing table: all defaults)."""
    data = read_toml(path)
    section = data.get(table, {})
    if not isinstance(section, dict):
        raise ParameterError(f"{path}: [{table}] must be a table")
    return from_mapping(cls, section, where=f"{path} [{table}]")


def describe(cls):
    """Rows (name, default, unit, doc) for documentation and ``--help`` listings."""
    return [(f.name, f.default, f.metadata.get("unit", ""), f.metadata.get("doc", "")) for f in dataclasses.fields(cls)]


class ParameterSet:
    """Base of the frozen parameter dataclasses: checked on construction, loadable from TOML.

    Subclasses name their TOML table in ``TOML_TABLE`` and put rules that tie
    several fields together in :meth:`check`.
    """

    TOML_TABLE = None

    def __post_init__(self):
        validate(self)
        self.check()

    def check(self):
        """Cross-field rules; raise :class:`ParameterError` naming the parameters."""

    @classmethod
    def from_toml(cls, path, table=None):
        """From table ``[TOML_TABLE]`` (or ``table``) of a TOML file; missing keys keep the defaults."""
        return from_toml(cls, path, table or cls.TOML_TABLE)

    @classmethod
    def from_mapping(cls, mapping):
        return from_mapping(cls, mapping, where=f"{cls.__name__} parameters")

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)
