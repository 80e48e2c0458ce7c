"""Typed, validated parameter sets loadable from TOML.

Every parameter of shiftbench belongs to exactly one set with one owner
(docs/parameters.md): ``PlantParams`` and ``SensorParams`` are the truth and
only the plant reads them, ``Calibration`` is the TCU's belief and only the TCU
reads it, ``Scenario`` says what is run.  A set is a frozen dataclass derived
from :class:`ParameterSet` whose fields carry a unit, a check and a line of
documentation (:func:`param`).  Values are checked on construction; a set
loads from one TOML table; it remembers which fields were given explicitly
(:attr:`ParameterSet.explicit`: keyword arguments, TOML keys, ``replace``), so
that a scenario that sets one quantity twice can be refused; and it describes
itself for the provenance a run puts in its log (:meth:`ParameterSet.summary`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys

from .errors import ParameterError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = ["ParameterError", "ParameterSet", "param", "range_text", "kind_of", "read_toml", "check_tables", "MAX_TOML_DEPTH"]

_CHECKS = {
    "positive": (lambda v: v > 0, "must be > 0"),
    "nonnegative": (lambda v: v >= 0, "must be >= 0"),
    "fraction": (lambda v: 0 <= v <= 1, "must be within [0, 1]"),
    "finite": (lambda v: True, "must be finite"),
    "count": (lambda v: v >= 1, "must be >= 1"),
    "index": (lambda v: v >= 0, "must be >= 0"),
}
#: the lower end each check implies: (value, open)
_CHECK_LOWER = {"positive": (0, True), "nonnegative": (0, False), "fraction": (0, False), "count": (1, False),
                "index": (0, False)}


def param(default, unit="", check="finite", doc="", kind=None, lo=None, hi=None):
    """A dataclass field for a parameter with its unit, validity check, range and meaning.

    The type of the parameter is ``kind``, or that of the default: a float
    parameter takes any real number but not a boolean, an int one only whole
    numbers, a bool one only true/false, a str one only text, a dict one a table
    of name = number, a tuple one a list of real numbers (TOML ``[0.3, 0.32]``;
    ``check``, ``lo`` and ``hi`` hold for each); a default of None means "not set"
    (give ``kind`` for its type).  ``check`` names a numeric rule of ``_CHECKS``
    (None: none); ``lo``/``hi`` close the physically sensible range (inclusive;
    :func:`range_text` writes it as the docs show it).
    """
    return dataclasses.field(default=default, metadata={"unit": unit, "check": check, "doc": doc, "kind": kind,
                                                        "lo": lo, "hi": hi})


def _bounds(f):
    """((lower, open), upper) of a numeric field: its check's lower end or ``lo``, and ``hi`` (None: none)."""
    m = f.metadata
    lower = _CHECK_LOWER.get(m.get("check"))
    if m.get("lo") is not None and (lower is None or m["lo"] > lower[0] or (m["lo"] == lower[0] and not lower[1])):
        lower = (m["lo"], False)
    upper = m.get("hi")
    if upper is None and m.get("check") == "fraction":
        upper = 1
    return lower, upper


def range_text(f) -> str:
    """The range of a numeric parameter as the docs write it: ``(0, 10]``, ``[1, 64]``, ``> 0`` ..., or ''."""
    lower, upper = _bounds(f)
    g = lambda v: format(v, "g")
    if lower is not None and upper is not None:
        return f"{'(' if lower[1] else '['}{g(lower[0])}, {g(upper)}]"
    if lower is not None:
        return f"{'>' if lower[1] else '>='} {g(lower[0])}"
    return f"<= {g(upper)}" if upper is not None else ""


def kind_of(f):
    """The type of a parameter field: ``kind``, else that of its default (None: untyped)."""
    if f.metadata.get("kind") is not None:
        return f.metadata["kind"]
    for kind in (bool, int, float, str, tuple):   # bool before int: True is an int to Python
        if isinstance(f.default, kind):
            return kind
    return None


def _coerce(owner, f, value):
    """``value`` as the type of field ``f`` (int 2 -> 2.0 for a float), or ParameterError naming it."""
    kind = kind_of(f)
    name = f"{owner}.{f.name}"
    if kind is None or value is None and f.default is None:
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise ParameterError(f"{name} = {value!r} must be true or false")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ParameterError(f"{name} = {value!r} must be text")
        return value
    if kind is dict:
        if not isinstance(value, dict) or not all(
                isinstance(k, str) and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for k, v in value.items()):
            raise ParameterError(f"{name} = {value!r} must be a table of name = number")
        return {k: float(v) for k, v in value.items()}
    if kind is tuple:
        if not isinstance(value, (list, tuple)) or any(isinstance(v, bool) or not isinstance(v, (int, float))
                                                       for v in value):
            raise ParameterError(f"{name} = {value!r} must be a list of numbers")
        return tuple(float(v) for v in value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{name} = {value!r} is not a number")
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise ParameterError(f"{name} = {value!r} must be a whole number")
        return int(value)
    return float(value)


def _validate(obj):
    owner = type(obj).__name__
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        coerced = _coerce(owner, f, value)
        if coerced is not value:
            object.__setattr__(obj, f.name, coerced)
        if f.metadata.get("check") is None:
            continue
        if isinstance(coerced, tuple):
            for i, item in enumerate(coerced):
                _check_number(f"{owner}.{f.name}[{i}]", f, item, item)
        elif isinstance(coerced, (int, float)) and not isinstance(coerced, bool):
            _check_number(f"{owner}.{f.name}", f, value, coerced)


def _check_number(name, f, value, coerced):
    """Field ``f``'s check and range on one number (``value`` as given, for the message)."""
    if not math.isfinite(coerced):
        raise ParameterError(f"{name} = {value!r} must be finite")
    unit = f" {f.metadata['unit']}" if f.metadata.get("unit") else ""
    ok, what = _CHECKS[f.metadata["check"]]
    if not ok(coerced):
        raise ParameterError(f"{name} = {value!r}{unit} {what}")
    lower, upper = _bounds(f)
    if (lower is not None and (coerced < lower[0] or lower[1] and coerced == lower[0])
            or upper is not None and coerced > upper):
        raise ParameterError(f"{name} = {value!r}{unit} is outside its range {range_text(f)}"
                             f"{unit} ({f.metadata.get('doc') or 'see docs/parameters.md'})")


#: tables and lists nested inside each other, at most (the shipped files nest 3 deep)
MAX_TOML_DEPTH = 32


def read_toml(path):
    """Read a parameter TOML file (:func:`shiftbench.files.read_input`: a regular file of at most 1 MiB);
    missing files, syntax errors and nesting deeper than :data:`MAX_TOML_DEPTH` are a :class:`ParameterError`."""
    from .files import read_input
    raw = read_input(path, "toml", ParameterError)
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ParameterError(f"{path}: nested deeper than {MAX_TOML_DEPTH} levels") from None
    _check_depth(data, path)
    return data


def _check_depth(data, path):
    """Refuse values nested deeper than :data:`MAX_TOML_DEPTH` (walked without recursion)."""
    level = [data]
    for depth in range(MAX_TOML_DEPTH + 1):
        level = [v for item in level for v in (item.values() if isinstance(item, dict) else item)
                 if isinstance(v, (dict, list))]
        if not level:
            return
    raise ParameterError(f"{path}: nested deeper than {MAX_TOML_DEPTH} levels")


def check_tables(data, path, allowed):
    """Refuse top-level tables of a TOML file other than ``allowed`` (a misspelt table is never ignored)."""
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise ParameterError(f"{path}: unknown table(s) {', '.join(f'[{u}]' for u in unknown)} "
                             f"(known: {', '.join(f'[{a}]' for a in allowed)})")


class _RemembersExplicit(type):
    """Records, on every new parameter set, which fields the caller gave (keywords or positions)."""

    def __call__(cls, *args, **kwargs):
        obj = super().__call__(*args, **kwargs)
        names = [f.name for f in dataclasses.fields(cls)][:len(args)]
        object.__setattr__(obj, "_explicit", frozenset(names) | frozenset(kwargs))
        return obj


class ParameterSet(metaclass=_RemembersExplicit):
    """Base of the frozen parameter dataclasses: checked on construction, loadable from TOML.

    Subclasses name their TOML table in ``TOML_TABLE`` and put rules that tie
    several fields together in :meth:`check`.
    """

    TOML_TABLE = None

    def __post_init__(self):
        _validate(self)
        self.check()

    def check(self):
        """Cross-field rules; raise :class:`ParameterError` naming the parameters."""

    @property
    def explicit(self) -> frozenset:
        """Names of the fields given explicitly (not left at their defaults by omission)."""
        return self._explicit

    @classmethod
    def from_mapping(cls, mapping, where=None):
        """From a mapping of field names to values (one TOML table); an unknown name is an error."""
        where = where or f"{cls.__name__} parameters"
        if not isinstance(mapping, dict):
            raise ParameterError(f"{where} must be a table of name = value")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(mapping) - known)
        if unknown:
            raise ParameterError(f"{where}: unknown parameter(s) {', '.join(unknown)} for {cls.__name__} "
                                 f"(known: {', '.join(sorted(known))})")
        return cls(**mapping)

    @classmethod
    def from_toml(cls, path, table=None):
        """From table ``[TOML_TABLE]`` (or ``table``) of a TOML file; missing keys keep the defaults."""
        table = table or cls.TOML_TABLE
        section = read_toml(path).get(table, {})
        return cls.from_mapping(section, where=f"{path} [{table}]")

    def replace(self, **changes):
        """A copy with ``changes``; the changed fields count as explicit."""
        new = dataclasses.replace(self, **changes)
        object.__setattr__(new, "_explicit", self._explicit | frozenset(changes))
        return new

    def values(self) -> dict:
        """Every field and its value."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def non_default(self) -> dict:
        """The fields whose value differs from the default."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) != f.default}

    def summary(self) -> dict:
        """``{"sha256": digest of every value, "set": non-default values}``: the set in a run's provenance.

        The digest is over the canonical JSON of :meth:`values`, so two runs with
        equal digests had equal parameters, whatever the defaults of their versions.
        """
        text = json.dumps(self.values(), sort_keys=True, separators=(",", ":"))
        return {"sha256": hashlib.sha256(text.encode()).hexdigest(), "set": self.non_default()}

    @classmethod
    def from_summary(cls, summary):
        """The set a :meth:`summary` describes (its non-default values on this version's defaults)."""
        return cls.from_mapping(dict(summary.get("set", {})), where=f"{cls.__name__} in the provenance")
