"""Drive cycles: the standard speed traces shipped as data, and any user cycle read from CSV.

A :class:`Cycle` is a speed trace over time (s, m/s) with an optional road grade (per cent, as the
plant's ``grade``). :func:`load_cycle` takes a shipped cycle's name (:data:`CYCLES`) or a CSV path.

**The shipped files** (the package folder ``cycle_files/``; their sources, licences and checksums in ``NOTICE`` and the test
suite) are not typed in: ``wltc_3b``, ``wltc_3a``, ``udds``, ``us06`` and ``hwfet`` are FASTSim 2.1.5's
cycle files unchanged (NREL, Apache-2.0: ``LICENSE-fastsim``, ``NOTICE-fastsim``); ``nedc`` is the
NEDC of UN Regulation No. 83 (manual-gearbox trace: four ECE-15 urban parts and the EUDC), sampled
at 1 Hz from the breakpoints co2mpas 4.3.7 tabulates (European Commission JRC, EUPL 1.1+). ``ftp75``
is not a file: it is the UDDS followed by its first 505 s again, the hot-start bag, without the
10-minute soak between them (the bench's engine does not stop; cold start is not modelled).

**CSV format.** A header row names the columns; times must increase strictly, speeds be finite and
non-negative. The time column is ``time_s`` (or ``time``); the speed column's name gives its unit:
``speed_kmh`` (km/h) or ``speed_mps`` (m/s); an optional ``grade_percent`` (per cent, uphill > 0).
FASTSim's own columns (``cycSecs``, ``cycMps``, ``cycGrade`` as rise over run) are read too.
"""
from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass
from importlib import resources

import numpy as np

from ...errors import ParameterError
from ...files import read_input

__all__ = ["Cycle", "CYCLES", "load_cycle", "read_cycle_csv", "TraceError", "trace_error", "TOLERANCE_SPEED",
           "TOLERANCE_TIME"]

#: the legal band of a trace (the speed trace tolerance of WLTP, UN GTR No. 15): ±2 km/h about the
#: highest / lowest cycle speed within ±1 s
TOLERANCE_SPEED, TOLERANCE_TIME = 2 / 3.6, 1.0   # m/s, s

#: column name -> (what it is, factor to the Cycle's unit: s, m/s, per cent)
COLUMNS = {
    "time_s": ("time", 1.0), "time": ("time", 1.0), "cycSecs": ("time", 1.0),
    "speed_kmh": ("speed", 1 / 3.6), "speed_mps": ("speed", 1.0), "cycMps": ("speed", 1.0),
    "grade_percent": ("grade", 1.0), "cycGrade": ("grade", 100.0),
}

#: the package folder of the shipped cycles' files, their notice and licences
FOLDER = "cycle_files"
#: shipped cycle name -> (file in FOLDER, what it is)
_FILES = {
    "wltc3b": ("wltc_3b.csv", "WLTC class 3b (UN GTR No. 15), low + medium + high + extra-high"),
    "wltc3a": ("wltc_3a.csv", "WLTC class 3a (UN GTR No. 15), low + medium + high + extra-high"),
    "udds": ("udds.csv", "EPA UDDS (FTP-72, LA-4), 40 CFR 86 App. I"),
    "us06": ("us06.csv", "EPA US06 supplemental FTP, 40 CFR 86 App. I"),
    "hwfet": ("hwfet.csv", "EPA highway fuel economy test, 40 CFR 600 App. I"),
    "nedc": ("nedc.csv", "NEDC (UN Regulation No. 83, manual-gearbox trace), 4 x ECE-15 + EUDC"),
}
#: the FTP-75's hot-start bag: the UDDS's first 505 s
FTP75_HOT_START_S = 505

#: every shipped cycle's name, for ``--cycle``
CYCLES = (*_FILES, "ftp75")


@dataclass(frozen=True)
class Cycle:
    """A speed trace: ``time`` (s, strictly increasing, from 0), ``speed`` (m/s), ``grade`` (per cent)."""

    name: str
    time: np.ndarray
    speed: np.ndarray
    grade: np.ndarray
    description: str = ""

    @property
    def duration(self) -> float:
        """The trace's length in s."""
        return float(self.time[-1] - self.time[0])

    @property
    def distance(self) -> float:
        """The trace's distance in m (trapezoidal, as the cycle's linear interpolation)."""
        return float(np.sum(np.diff(self.time) * (self.speed[1:] + self.speed[:-1]) / 2))

    @property
    def max_speed(self) -> float:
        """The trace's highest speed in m/s."""
        return float(self.speed.max())

    def speed_at(self, t):
        """The trace's speed (m/s) at time(s) ``t`` (s), linear between samples, 0 after the end."""
        return np.interp(t, self.time, self.speed, right=0.0)

    def window(self, start: float = 0.0, end: float | None = None) -> "Cycle":
        """The part from ``start`` to ``end`` s (default: the end), as a cycle of its own from time 0."""
        end = self.time[-1] if end is None else end
        if not (0.0 <= start < end <= self.time[-1] + 1e-9):
            raise ParameterError(f"cycle {self.name}: a window {start:g} .. {end:g} s must lie within 0 .. "
                                 f"{self.duration:g} s and be longer than 0 s")
        inner = (self.time > start) & (self.time < end)
        t = np.concatenate([[start], self.time[inner], [end]])
        name = self.name if (start, end) == (0.0, self.time[-1]) else f"{self.name}[{start:g}-{end:g}s]"
        return Cycle(name, t - start, self.speed_at(t), self.grade_at(t), self.description)

    def grade_at(self, t):
        """The grade (per cent) at time(s) ``t`` (s), linear between samples, the last one after the end."""
        return np.interp(t, self.time, self.grade)


@dataclass(frozen=True)
class TraceError:
    """How a driven speed trace kept to its cycle: ``rms`` (m/s) of v - v_ref(t), ``outside`` (s) the time
    outside the legal band, ``worst`` (m/s) the largest distance outside it (0 inside), ``duration`` (s) judged."""

    rms: float
    outside: float
    worst: float
    duration: float


def tolerance_band(cycle: Cycle, t):
    """The legal band (lower, upper) in m/s at times ``t`` (s): the cycle's lowest and highest speed within
    ±:data:`TOLERANCE_TIME`, widened by :data:`TOLERANCE_SPEED` (lower not below 0)."""
    from scipy.ndimage import maximum_filter1d, minimum_filter1d
    # a 0.05 s grid holds every knot of a 1 Hz (or 20 Hz) trace and both ends of each window, so the
    # filters' extremes are those of the piecewise-linear trace
    step = 0.05
    grid = np.arange(-TOLERANCE_TIME, cycle.time[-1] + TOLERANCE_TIME + step / 2, step)
    v = np.interp(grid, cycle.time, cycle.speed)
    width = 2 * int(round(TOLERANCE_TIME / step)) + 1
    upper = np.interp(t, grid, maximum_filter1d(v, width, mode="nearest")) + TOLERANCE_SPEED
    lower = np.maximum(np.interp(t, grid, minimum_filter1d(v, width, mode="nearest")) - TOLERANCE_SPEED, 0.0)
    return lower, upper


def trace_error(cycle: Cycle, t, v) -> TraceError:
    """Judge the speeds ``v`` (m/s) a car drove at times ``t`` (s, increasing, evenly or not) against ``cycle``:
    each sample stands for the time to the next (the last for the step before it)."""
    t, v = np.asarray(t, float), np.asarray(v, float)
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if len(t) > 1 else 0.0))
    lower, upper = tolerance_band(cycle, t)
    beyond = np.maximum(np.maximum(lower - v, v - upper), 0.0)
    return TraceError(float(np.sqrt(np.mean((v - cycle.speed_at(t)) ** 2))), float(np.sum(dt[beyond > 0])),
                      float(beyond.max(initial=0.0)), float(t[-1] - t[0] + dt[-1]))


def read_cycle_csv(text: str, name: str, description: str = "") -> Cycle:
    """A :class:`Cycle` from CSV ``text`` in the format of this module's docstring; ``name`` names it in errors."""
    rows = csv.reader(io.StringIO(text.lstrip("\ufeff")))
    header = next(rows, None)
    if not header:
        raise ParameterError(f"{name}: an empty drive cycle file")
    kinds = {}
    for i, col in enumerate(c.strip() for c in header):
        if col in COLUMNS:
            kind, factor = COLUMNS[col]
            if kind in kinds:
                raise ParameterError(f"{name}: two {kind} columns")
            kinds[kind] = (i, factor)
    for kind, columns in (("time", "time_s"), ("speed", "speed_kmh or speed_mps")):
        if kind not in kinds:
            raise ParameterError(f"{name}: no {kind} column (header {columns!r} expected, got {','.join(header)!r})")
    values = {kind: [] for kind in kinds}
    for line, row in enumerate(rows, start=2):
        if not any(cell.strip() for cell in row):
            continue
        for kind, (i, factor) in kinds.items():
            try:
                value = float(row[i]) * factor
            except (IndexError, ValueError):
                raise ParameterError(f"{name}:{line}: no number in the {header[i].strip()} column") from None
            if not math.isfinite(value):
                raise ParameterError(f"{name}:{line}: {header[i].strip()} is not finite")
            values[kind].append(value)
    time, speed = np.array(values["time"]), np.array(values["speed"])
    grade = np.array(values["grade"]) if "grade" in values else np.zeros_like(time)
    if len(time) < 2:
        raise ParameterError(f"{name}: a drive cycle needs at least two rows")
    if np.any(np.diff(time) <= 0):
        raise ParameterError(f"{name}:{int(np.argmax(np.diff(time) <= 0)) + 3}: times must increase strictly")
    if np.any(speed < 0):
        raise ParameterError(f"{name}:{int(np.argmax(speed < 0)) + 2}: a negative speed")
    return Cycle(name, time - time[0], speed, grade, description)


def _shipped(name: str) -> Cycle:
    file, description = _FILES[name]
    text = resources.files(__package__).joinpath(FOLDER, file).read_text(encoding="utf-8")
    return read_cycle_csv(text, name, description)


def load_cycle(name_or_path) -> Cycle:
    """A shipped cycle by name (:data:`CYCLES`) or a user's CSV file (``ParameterError`` on a bad one)."""
    key = os.fspath(name_or_path)
    if key in _FILES:
        return _shipped(key)
    if key == "ftp75":
        udds = _shipped("udds")
        bag = slice(1, FTP75_HOT_START_S + 1)
        return Cycle("ftp75", np.concatenate([udds.time, udds.time[-1] + udds.time[bag]]),
                     np.concatenate([udds.speed, udds.speed[bag]]), np.concatenate([udds.grade, udds.grade[bag]]),
                     "EPA FTP-75: the UDDS and its hot-start bag (its first 505 s), the 10-min soak left out")
    if not os.path.exists(key) and os.sep not in key and not key.endswith(".csv"):
        raise ParameterError(f"unknown drive cycle {key!r}: a CSV file or one of {', '.join(CYCLES)}")
    text = read_input(key, "cycle", ParameterError).decode("utf-8", errors="replace")
    return read_cycle_csv(text, key, f"user cycle {key}")
