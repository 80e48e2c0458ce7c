"""Robustness sweeps: many closed-loop shifts over parameter distributions, on Dask distributed.

A sweep SPEC is a scenario file (tables ``[scenario]``, ``[plant]``,
``[sensors]``, ``[tcu]``: the base run) with a ``[sweep]`` table::

    [sweep]
    name = "fill-time"
    seed = 1                  # the sampling and each point's sensor seed
    sampling = "random"       # "grid", "random" or "lhs" (Latin hypercube)
    samples = 200             # points drawn from the distribution axes
    [sweep.axes]
    "scenario.strategy" = ["hybrid", "scheme1", "scheme2"]
    "scenario.fill_time_error" = { uniform = [-0.1, 0.1] }

An axis names a key of one of the four tables as ``table.key`` and gives a
list of values, a ``range = [start, stop, step]`` (stop included) or a seeded
distribution: ``uniform = [low, high]``, ``normal = [mean, std]``,
``truncnormal = [mean, std, low, high]``.  Lists and ranges are crossed
(cartesian); with ``sampling = "random"`` or ``"lhs"`` each of their
combinations runs at the same ``samples`` points of the distribution axes
(common random numbers: strategies are compared on the same draws).  A
distribution axis of a whole-number parameter is rounded.  Each point also
gets its own sensor seed (``sensors.seed``) unless the SPEC sets one.

Before any run starts every run's :class:`~.scenario.Setup` is built, so an
unknown key, a value out of range or an empty axis is one line naming the key.
Every run is the real closed loop (:func:`.simulation.simulate`: the plant and
TCU nodes over the DBC codec with E2E, lockstep); its metrics come from the
plant's truth in-process, so runs send truth frames only where they are needed
(the ideal estimator, or ``--keep-logs``).  Runs end once their shift is
measured (``stop_after_shift``, the metrics are those of the full duration).

Results: one row per run, streamed to Parquet part files in ``DIR/results/``
(or ``DIR/results.csv``) as batches finish, compacted into one file at the
end; ``DIR/summary.json``; ``DIR/sweep.json`` ties the directory to its SPEC,
so a rerun resumes (finished run ids are skipped).  A run that raises or
exceeds ``timeout`` is a row with the error.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np

from ...errors import LogError, ParameterError, TimeLimit, UsageError
from ...files import remove_unfinished
from ...params import check_tables, read_toml
from ..logs.metrics import METRIC_NAMES
from ..faults.layer import load_faults
from .drive import FUEL_DENSITY, SET_BY_THE_DRIVE, DriveParams, start_setup, with_fill_offset
from .scenario import SCENARIO_TABLES, TABLE_SETS, setup_from_tables, table_set

__all__ = ["SweepSpec", "Axis", "Run", "load_spec", "design", "run_one", "drive_one", "run_batch", "run_sweep",
           "read_results", "summarize", "strategy_groups", "calibration_groups", "pareto", "bad_shifts", "wilson",
           "columns", "axis_unit", "FORMATS", "DIP_LIMIT", "MAX_RUNS", "DRIVE_COLUMNS", "DRIVEN"]

SAMPLINGS = ("grid", "random", "lhs")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "truncnormal": ("mean", "std", "low", "high")}
FORMATS = ("parquet", "csv")
#: a shift whose torque-phase dip ratio is below this is bad (the thesis's Schemes I/II at +-0.1 s fill error)
DIP_LIMIT = 0.5
_SWEEP_KEYS = {"name": str, "seed": int, "sampling": str, "samples": int, "timeout": (int, float),
               "stop_after_shift": bool, "axes": dict}
#: runs a design may have unless ``--max-runs`` allows more: each run's Setup is built and checked before
#: the first run starts (100,000 took 44 s and 0.4 GB at load 2.9); the distribution axes' samples and
#: each range's values count against it before they are drawn or listed
MAX_RUNS = 100_000
#: the parameter sets an axis may vary: the scenario tables', and a drive sweep's [drive]
AXIS_SETS = {**TABLE_SETS, "drive": DriveParams}
#: the axes that say what a drive sweep's run drives (the cycle and its window); every other axis is a calibration
DRIVEN = ("drive.cycle", "drive.start", "drive.end")
#: the TCU keys a drive does not read: with a gearbox file its fill times are its belief's elements'
#: (``Calibration.for_pair``), which ``drive.fill_time_offset`` moves
_UNREAD_BY_A_DRIVE = ("fill_time", "fill_time_1")
#: s of wall time per drive unless the SPEC's timeout says (a whole WLTC took 192 s at load 2)
DRIVE_TIMEOUT = 1800.0


@dataclasses.dataclass(frozen=True)
class Axis:
    """One varied key: ``kind`` "values" (listed or a range) or a distribution with its ``params``."""

    key: str                 # "table.key"
    kind: str
    params: tuple            # the values, or the distribution's parameters (DISTRIBUTIONS order)
    integer: bool = False    # the parameter takes whole numbers: draws are rounded

    def draw(self, u: np.ndarray) -> np.ndarray:
        """The distribution's values at probabilities ``u`` in [0, 1) (inverse CDF)."""
        from scipy import stats
        if self.kind == "uniform":
            low, high = self.params
            x = low + u * (high - low)
        elif self.kind == "normal":
            x = stats.norm.ppf(u, loc=self.params[0], scale=self.params[1])
        else:
            mean, std, low, high = self.params
            x = stats.truncnorm.ppf(u, (low - mean) / std, (high - mean) / std, loc=mean, scale=std)
        return np.rint(x) if self.integer else x


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    path: str
    name: str
    seed: int
    sampling: str
    samples: int
    timeout: float           # s of wall time per run
    stop_after_shift: bool
    axes: tuple              # of Axis
    tables: dict             # the base scenario's tables
    digest: str              # of the SPEC's content: a results directory belongs to one SPEC
    drive: bool = False      # a drive sweep: each run drives a cycle ([drive], drive.KEY axes), one row per drive

    @property
    def grid_axes(self):
        return [a for a in self.axes if a.kind == "values"]

    @property
    def random_axes(self):
        return [a for a in self.axes if a.kind != "values"]


@dataclasses.dataclass(frozen=True)
class Run:
    run: int                 # run id: its index in the design
    values: dict             # axis key -> value
    setup: object            # the run's Setup
    drive: tuple | None = None   # a drive sweep's run: (the cycle window, the TCU's shift schedule) it drives


def _field(key, where):
    table, _, name = key.partition(".")
    if table not in AXIS_SETS or not name:
        raise ParameterError(f"{where}: axis {key!r} must be table.key with a table of "
                             f"{', '.join(AXIS_SETS)}")
    fields = {f.name: f for f in dataclasses.fields(AXIS_SETS[table])}
    if name not in fields:
        raise ParameterError(f"{where}: axis {key!r}: {AXIS_SETS[table].__name__} has no parameter {name!r} "
                             f"(known: {', '.join(sorted(fields))})")
    return fields[name]


def axis_unit(key) -> str:
    """The unit of axis ``key`` (``table.key``): its parameter's, as docs/parameters.md gives it ("" for none)."""
    return _field(key, "sweep").metadata.get("unit", "")


def _flatten(axes):
    """``table.key`` -> value: TOML dotted keys (``scenario.strategy = [...]``) nest a table, quoted ones do not."""
    out = {}
    for key, value in axes.items():
        if "." not in key and isinstance(value, dict):
            out.update({f"{key}.{name}": v for name, v in value.items()})
        else:
            out[key] = value
    return out


def _numbers(key, what, value, count, where):
    if not (isinstance(value, list) and len(value) == count
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise ParameterError(f"{where}: axis {key}: {what} needs {count} finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _capped(count, what, where, max_runs):
    """Refuse a design, or a part of one, of more than ``max_runs`` runs, before it is built."""
    if count > max_runs:
        raise ParameterError(f"{where}: {what} makes {count} runs, more than {max_runs} (a design's runs are "
                             f"built and checked before any starts: give --max-runs {count} to allow them)")


def _axis(key, value, where, max_runs=MAX_RUNS):
    f = _field(key, where)
    integer = f.metadata.get("kind") is int or (f.metadata.get("kind") is None and type(f.default) is int)
    if isinstance(value, list):
        if not value:
            raise ParameterError(f"{where}: axis {key} is empty")
        return Axis(key, "values", tuple(value), integer)
    if not isinstance(value, dict) or len(value) != 1:
        raise ParameterError(f"{where}: axis {key}: give a list of values, or one of range, "
                             f"{', '.join(DISTRIBUTIONS)} (e.g. {{ uniform = [-0.1, 0.1] }}), got {value!r}")
    (kind, params), = value.items()
    if kind == "range":
        start, stop, step = _numbers(key, "range = [start, stop, step]", params, 3, where)
        if not step > 0:
            raise ParameterError(f"{where}: axis {key}: range step {step:g} must be > 0")
        count = int(math.floor((stop - start) / step + 1e-9)) + 1
        if count < 1:
            raise ParameterError(f"{where}: axis {key} is empty (range from {start:g} to {stop:g})")
        _capped(count, f"axis {key} (range from {start:g} to {stop:g} by {step:g})", where, max_runs)
        values = [start + i * step for i in range(count)]
        return Axis(key, "values", tuple(int(round(v)) if integer else v for v in values), integer)
    if kind not in DISTRIBUTIONS:
        raise ParameterError(f"{where}: axis {key}: unknown kind {kind!r} (range, {', '.join(DISTRIBUTIONS)})")
    names = DISTRIBUTIONS[kind]
    params = _numbers(key, f"{kind} = [{', '.join(names)}]", params, len(names), where)
    p = dict(zip(names, params))
    if "std" in p and not p["std"] > 0:
        raise ParameterError(f"{where}: axis {key}: {kind} std {p['std']:g} must be > 0")
    if "low" in p and not p["low"] < p["high"]:
        raise ParameterError(f"{where}: axis {key}: {kind} needs low < high, got [{p['low']:g}, {p['high']:g}]")
    return Axis(key, kind, params, integer)


def load_spec(path, faults_file=None, max_runs=MAX_RUNS) -> SweepSpec:
    """Read and check a sweep SPEC (the [sweep] table; the run tables are checked by :func:`design`).

    ``faults_file``: a ``--faults FILE`` whose ``[faults]`` table every run injects, as a SPEC's own would
    (a SPEC that has one as well is refused).  ``max_runs``: a design of more runs is refused (:data:`MAX_RUNS`).
    """
    data = read_toml(path)
    check_tables(data, path, SCENARIO_TABLES + ("sweep", "drive"))
    if faults_file is not None:
        if "faults" in data:
            raise ParameterError(f"{path} has a [faults] table and --faults {faults_file} was given: give the "
                                 f"faults once")
        load_faults(faults_file)   # says what is wrong with it, before any run
        data["faults"] = read_toml(faults_file)["faults"]
    where = f"{path} [sweep]"
    sweep = data.get("sweep")
    if not isinstance(sweep, dict):
        raise ParameterError(f"{path}: no [sweep] table (a sweep SPEC is a scenario file with [sweep] axes)")
    unknown = sorted(set(sweep) - set(_SWEEP_KEYS))
    if unknown:
        raise ParameterError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(_SWEEP_KEYS))})")
    for key, kind in _SWEEP_KEYS.items():
        if key in sweep and (not isinstance(sweep[key], kind) or isinstance(sweep[key], bool) and kind is not bool):
            raise ParameterError(f"{where}: {key} = {sweep[key]!r} has the wrong type")
    sampling = sweep.get("sampling", "random")
    if sampling not in SAMPLINGS:
        raise ParameterError(f"{where}: sampling = {sampling!r}: choose from {', '.join(SAMPLINGS)}")
    axes = tuple(_axis(key, value, where, max_runs) for key, value in _flatten(sweep.get("axes", {})).items())
    drive = "drive" in data or any(a.key.startswith("drive.") for a in axes)
    if drive:
        _check_drive(data, axes, path, faults_file)
    samples, seed = sweep.get("samples", 1), sweep.get("seed", 0)
    timeout = float(sweep.get("timeout", DRIVE_TIMEOUT if drive else 120.0))
    if samples < 1 or seed < 0 or not timeout > 0:
        raise ParameterError(f"{where}: samples ({samples}) must be >= 1, seed ({seed}) >= 0, timeout "
                             f"({timeout:g} s) > 0")
    name = sweep.get("name", Path(path).stem)
    if not name or "/" in name or "\\" in name or ".." in name or "\0" in name:
        raise ParameterError(f"{where}: name = {name!r}: a sweep's name names its folder (sweep-NAME): give one "
                             f"without a path separator or '..'")
    _capped(samples, f"samples = {samples}", where, max_runs)
    if not axes:
        raise ParameterError(f"{where}: no axes (add [sweep.axes] with at least one table.key)")
    if sampling == "grid" and any(a.kind != "values" for a in axes):
        raise ParameterError(f"{where}: sampling = \"grid\" takes lists and ranges only "
                             f"(axis {next(a.key for a in axes if a.kind != 'values')} is a distribution)")
    if sampling == "grid" and "samples" in sweep:
        raise ParameterError(f"{where}: samples is for random and lhs sampling, not grid")
    listed = [len(a.params) for a in axes if a.kind == "values"]
    crossed = " x ".join(map(str, listed)) + " listed values"
    _capped(math.prod(listed) * (1 if sampling == "grid" else samples),
            crossed if sampling == "grid" else f"{crossed} x {samples} samples" if listed else f"{samples} samples",
            where, max_runs)
    digest = hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()
    tables = {k: v for k, v in data.items() if k != "sweep"}
    return SweepSpec(str(path), name, seed, sampling, samples, timeout,
                     sweep.get("stop_after_shift", True), axes, tables, digest, drive)


def _check_drive(data, axes, path, faults_file):
    """Refuse what a drive sweep cannot vary or run: the scenario keys the drive sets itself, the TCU's fill
    times a drive does not read, faults, ``stop_after_shift``; and check its [drive] table's keys."""
    where = f"{path} [sweep]"
    for a in axes:
        table, _, name = a.key.partition(".")
        if table == "scenario" and name in SET_BY_THE_DRIVE:
            raise ParameterError(f"{where}: axis {a.key}: a drive sets it from its cycle (or does not use it): vary "
                                 f"the drive's cycle and calibration (drive.KEY) instead")
        if table == "tcu" and name in _UNREAD_BY_A_DRIVE:
            raise ParameterError(f"{where}: axis {a.key}: a drive's TCU takes its fill times from the gearbox "
                                 f"file's elements: vary drive.fill_time_offset instead")
    given = sorted(set(data.get("scenario", {})) & set(SET_BY_THE_DRIVE))
    if given:
        raise ParameterError(f"{path} [scenario]: {', '.join(given)}: a drive sets it from its cycle (or does not "
                             f"use it)")
    if "faults" in data or faults_file is not None:
        raise ParameterError(f"{path}: a drive sweep injects no faults (shiftbench drive has none): drop [faults] "
                             f"and --faults")
    if "cycle" not in data.get("drive", {}) and not any(a.key == "drive.cycle" for a in axes):
        raise ParameterError(f"{path}: a drive sweep names its cycle: [drive] cycle = \"wltc3b\" or a drive.cycle "
                             f"axis")
    if "stop_after_shift" in data.get("sweep", {}):
        raise ParameterError(f"{where}: stop_after_shift is for sweeps of one shift; a drive runs its cycle whole")
    DriveParams.from_mapping({"cycle": "axis", **data.get("drive", {})}, where=f"{path} [drive]")


def _unit_points(spec):
    """(samples, distribution axes) probabilities in [0, 1): independent draws or a Latin hypercube."""
    rng = np.random.default_rng(spec.seed)
    d = len(spec.random_axes)
    if spec.sampling == "lhs" and d:
        from scipy.stats import qmc
        return qmc.LatinHypercube(d=d, seed=rng).random(spec.samples)
    return rng.random((spec.samples, d))


def _plain(value):
    """numpy scalars as Python numbers (TOML values and table cells)."""
    return value.item() if isinstance(value, np.generic) else value


def _built(cache: dict, table: str, mapping: dict, where):
    """The parameter set of ``table`` from ``mapping``, checked once per distinct mapping (most runs share
    their plant and calibration: checking each again made building the design a serial cost of the
    sweep); None for a mapping holding lists, which :func:`.scenario.setup_from_tables` builds itself."""
    key = (table, tuple(sorted(mapping.items())))
    try:
        found = cache.get(key)
    except TypeError:   # unhashable values
        return None
    if found is None:
        found = cache[key] = table_set(table, mapping, f"{where} [{table}]")
    return found


def design(spec: SweepSpec, keep_logs: bool = False) -> list:
    """Every :class:`Run` of the sweep, its Setup built (and so checked) before anything runs.

    Order: each combination of the listed axes (the first axis outermost), and
    within it the ``samples`` points.  Each point's sensor seed comes from the
    sweep seed unless the SPEC sets ``sensors.seed``; truth frames are sent only
    where a run needs them (``estimator = "true"``, or ``keep_logs``) unless the
    SPEC sets ``scenario.truth``.  A drive sweep's run (:attr:`SweepSpec.drive`) also carries the cycle window
    and the shift schedule it drives, its Setup started where that window starts (:func:`.drive.start_setup`;
    the six-speed unless the SPEC names a gearbox) with the TCU's fill times moved by ``drive.fill_time_offset``.
    """
    grid = spec.grid_axes
    samples = 1 if spec.sampling == "grid" else spec.samples
    u = _unit_points(spec)
    draws = {a.key: a.draw(u[:, i]) for i, a in enumerate(spec.random_axes)}
    seeds = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(spec.seed).spawn(samples)]
    keys = {a.key for a in spec.axes}
    seed_given = "sensors.seed" in keys or "seed" in spec.tables.get("sensors", {})
    truth_given = "scenario.truth" in keys or "truth" in spec.tables.get("scenario", {})
    runs, built, files_read = [], {}, set()
    for combo in itertools.product(*(a.params for a in grid)):
        for i in range(samples):
            values = dict(zip((a.key for a in grid), combo))
            values.update({key: _plain(x[i]) for key, x in draws.items()})
            # the parameter tables (axes write into them) and any other table of the SPEC as it is ([faults])
            tables = {**{t: v for t, v in spec.tables.items() if t in SCENARIO_TABLES},
                      **{t: dict(spec.tables.get(t, {})) for t in (AXIS_SETS if spec.drive else TABLE_SETS)}}
            for key, value in values.items():
                table, _, name = key.partition(".")
                tables[table][name] = value
            if not seed_given:
                tables["sensors"]["seed"] = seeds[i]
            run = len(runs)
            # a sensor kind sets the plant's sensors and the TCU's alike (as --sensors KIND) unless [tcu] has one
            if "kind" in tables["sensors"] and "sensor_kind" not in tables["tcu"]:
                tables["tcu"]["sensor_kind"] = tables["sensors"]["kind"]
            driven = None
            try:
                sets = {t: _built(built, t, tables[t], spec.path) for t in ("plant", "sensors", "tcu")}

                def setup_of(**start):
                    return setup_from_tables(tables, spec.path, plant=sets["plant"], sensors=sets["sensors"],
                                             calibration=sets["tcu"], **start)

                if spec.drive:
                    tables["scenario"].setdefault("gearbox", "six-speed")
                    driven = _driven(built, tables["drive"], spec.path)
                    setup = with_fill_offset(start_setup(setup_of, *driven[:2]), driven[2])
                    driven = driven[:2]
                else:
                    setup = setup_of()
                if not truth_given:
                    truth = setup.scenario.estimator == "true" or keep_logs
                    setup = dataclasses.replace(setup, scenario=setup.scenario.replace(truth=truth))
                # the files runs read (NN weights, replay sources), each set read once here, before any run
                files = (setup.scenario.nn_weights if setup.scenario.estimator == "nn" else None,
                         tuple(sorted(f.source for _, f in setup.faults.third_sender())) if setup.faults else ())
                if files not in files_read:
                    setup.read_files()
                    files_read.add(files)
            except (ParameterError, LogError, UsageError) as exc:
                shown = ", ".join(f"{k} = {v!r}" for k, v in values.items())
                raise ParameterError(f"{spec.path}: sweep run {run} ({shown}): {exc}") from None
            runs.append(Run(run, values, setup, driven))
    return runs


def _driven(cache: dict, mapping: dict, where):
    """(cycle window, shift schedule, TCU fill-time offset s) of a drive run's ``[drive]`` mapping, each cycle
    and schedule read and checked once per distinct mapping."""
    from ...tcu.schedule import load_schedule
    from .cycles import load_cycle
    key = ("drive", tuple(sorted(mapping.items())))
    if key not in cache:
        p = DriveParams.from_mapping(mapping, where=f"{where} [drive]")
        window = ("cycle", p.cycle, p.start, p.end)
        if window not in cache:
            cache[window] = load_cycle(p.cycle).window(p.start, p.end)
        cache[key] = (cache[window], load_schedule(p.schedule).scaled(p.line_scale, p.down_scale), p.fill_time_offset)
    return cache[key]


# --- one run, a batch of runs (what a Dask task does) -----------------------------------------------

def columns(spec: SweepSpec) -> dict:
    """Column name -> type ("int", "float", "str", "bool") of the results table, in order."""
    def kind(axis):
        if axis.kind != "values":
            return "int" if axis.integer else "float"
        types = {type(v) for v in axis.params}
        if types <= {bool}:
            return "bool"
        if types <= {int}:
            return "int"
        return "float" if types <= {int, float} else "str"
    if spec.drive:
        return {"run": "int", **{a.key: kind(a) for a in spec.axes}, "seed": "int", "status": "str", "reason": "str",
                **DRIVE_COLUMNS, "wall_s": "float", "log": "str"}
    return {"run": "int", **{a.key: kind(a) for a in spec.axes}, "seed": "int", "status": "str", "reason": "str",
            "tcu_outcome": "str", "safe_state": "str", "faults_injected": "int",
            **{name: "float" for name in METRIC_NAMES}, "t_end_s": "float", "wall_s": "float", "log": "str"}


#: a drive sweep's columns from the drive's report (docs/drive.md, "The report"): column -> type
DRIVE_COLUMNS = {"cycle_name": "str", "distance_km": "float", "shifts": "int", "shifts_per_km": "float",
                 "hunting": "int", "fuel_kg": "float", "fuel_l_per_100km": "float", "worst_dip": "float",
                 "worst_sync_error_rpm": "float", "trace_rms_kmh": "float", "outside_s": "float", "aborted": "int",
                 "unfinished": "int", "safe_state_cycles": "int", "launches": "int", "clutch_energy_kj": "float"}
_NONE = {"int": 0, "float": math.nan, "str": ""}


def _drive_row(run, values, seed):
    return {"run": run, **values, "seed": seed, "status": "failed", "reason": "",
            **{name: _NONE[kind] for name, kind in DRIVE_COLUMNS.items()}, "wall_s": math.nan, "log": ""}


def _row(run, values, seed):
    return {"run": run, **values, "seed": seed, "status": "failed", "reason": "", "tcu_outcome": "",
            "safe_state": "", "faults_injected": 0,
            **{name: math.nan for name in METRIC_NAMES}, "t_end_s": math.nan, "wall_s": math.nan, "log": ""}


def run_one(run: int, values: dict, setup, stop_after_shift: bool = True, timeout: float | None = None,
            log: str | None = None) -> dict:
    """The results row of one run; an exception or the wall-time limit ``timeout`` (s) is the row's reason."""
    from ...dbc.enums import SafeState
    from ..logs.metrics import tcu_shifts
    from .simulation import simulate
    row = _row(run, values, setup.sensors.seed)
    start = time.perf_counter()
    try:
        result = simulate(setup, log=log, progress=_deadline_check(timeout), stop_after_shift=stop_after_shift)
    except Exception as exc:   # any failure of one run is that run's row, never the end of the sweep
        text = " ".join(str(exc).split()) or type(exc).__name__
        row.update(reason=f"{type(exc).__name__}: {text}", wall_s=time.perf_counter() - start)
        return row
    m = result.metrics
    shifts = tcu_shifts({"t": result.t_cycle, "ShiftPhase": result.phase})
    row.update(status="complete" if m["complete"] else "incomplete", reason=m.get("reason", ""),
               tcu_outcome=shifts[0]["outcome"] if shifts else "none",
               safe_state=SafeState(result.safe_state).name, faults_injected=sum(result.injected.values()),
               t_end_s=len(result.phase) * result.loop_time, wall_s=time.perf_counter() - start,
               log="" if log is None else os.path.relpath(log, os.path.dirname(os.path.dirname(log))))
    row.update({name: float(m[name]) for name in METRIC_NAMES if name in m})
    return row


def _deadline_check(timeout):
    """A progress callback that raises :class:`TimeLimit` once ``timeout`` s of wall time have passed."""
    deadline = None if timeout is None else time.perf_counter() + timeout

    def check(_):
        if deadline is not None and time.perf_counter() > deadline:
            raise TimeLimit(f"wall-time limit of {timeout:g} s exceeded")
    return check


def drive_one(run: int, values: dict, setup, driven: tuple, timeout: float | None = None,
              log: str | None = None) -> dict:
    """The results row of one drive (``driven``: its cycle window and shift schedule): its report's numbers
    (:data:`DRIVE_COLUMNS`); an exception or the wall-time limit ``timeout`` (s) is the row's reason."""
    from ...dbc.spec import contract
    from ...tcu.adaptation import Adaptation
    from .drive import drive, drive_report
    row = _drive_row(run, values, setup.sensors.seed)
    start = time.perf_counter()
    cycle, schedule = driven
    try:
        # scenario.adapt: the TCU learns over the drive's shifts from its calibration (no memory file)
        adaptation = Adaptation(setup.calibration, setup.scenario.loop_time or contract().loop_time,
                                setup.scenario.adapt, gearbox=setup.belief) if setup.scenario.adapt else None
        report = drive_report(drive(cycle, setup, schedule, log=log, progress=_deadline_check(timeout),
                                    adaptation=adaptation))
    except Exception as exc:   # any failure of one drive is that drive's row, never the end of the sweep
        text = " ".join(str(exc).split()) or type(exc).__name__
        row.update(reason=f"{type(exc).__name__}: {text}", wall_s=time.perf_counter() - start)
        return row
    trace = report["trace"]
    row.update({k: report[k] for k in ("distance_km", "shifts", "shifts_per_km", "hunting", "fuel_kg",
                                       "fuel_l_per_100km", "worst_dip", "worst_sync_error_rpm", "aborted",
                                       "unfinished", "safe_state_cycles", "launches")})
    row.update({k: math.nan for k, v in row.items() if v is None})   # no judged shift of that kind, no distance
    row.update(status="complete", cycle_name=report["cycle"], trace_rms_kmh=trace["rms_kmh"],
               outside_s=trace["outside_s"], clutch_energy_kj=sum(report["clutch_energy_j"].values()) / 1e3,
               wall_s=time.perf_counter() - start,
               log="" if log is None else os.path.relpath(log, os.path.dirname(os.path.dirname(log))))
    return row


def run_batch(batch, stop_after_shift=True, timeout=None) -> list:
    """Rows of ``batch``: (run id, axis values, Setup, log path or None, a drive's (cycle, schedule) or None)
    each, one after the other."""
    return [run_one(run, values, setup, stop_after_shift, timeout, log) if driven is None
            else drive_one(run, values, setup, driven, timeout, log) for run, values, setup, log, driven in batch]


# --- results on disk -------------------------------------------------------------------------------

def _arrow_schema(cols):
    import pyarrow as pa
    types = {"int": pa.int64(), "float": pa.float64(), "str": pa.string(), "bool": pa.bool_()}
    return pa.schema([(name, types[kind]) for name, kind in cols.items()])


class ResultWriter:
    """Streams rows into ``out``: Parquet part files (``results/``) or one CSV file, flushed as they come.

    A flush writes a whole part file under a temporary name and renames it, so
    a reader (or a sweep stopped by Ctrl-C or a kill) never sees half a part;
    :meth:`close` joins the parts into one file.
    """

    def __init__(self, out: Path, fmt: str, cols: dict, flush_rows: int = 200, flush_seconds: float = 2.0):
        self.out, self.fmt, self.cols = Path(out), fmt, cols
        self.flush_rows, self.flush_seconds = flush_rows, flush_seconds
        self.pending = []
        self._last = time.monotonic()
        path = self.out / "results.csv"
        if fmt == "parquet":
            (self.out / "results").mkdir(parents=True, exist_ok=True)
        elif not path.exists():
            import csv
            with open(path, "w", newline="") as fh:
                csv.writer(fh).writerow(cols)
        else:   # a line a kill cut off is dropped before appending (its run runs again)
            with open(path, "rb+") as fh:
                data = fh.read()
                if not data.endswith(b"\n"):
                    fh.truncate(data.rfind(b"\n") + 1)

    def add(self, rows):
        self.pending += rows
        if len(self.pending) >= self.flush_rows or time.monotonic() - self._last >= self.flush_seconds:
            self.flush()

    def flush(self):
        self._last = time.monotonic()
        if not self.pending:
            return
        rows, self.pending = self.pending, []
        if self.fmt == "csv":
            import csv
            with open(self.out / "results.csv", "a", newline="") as fh:
                csv.writer(fh).writerows([row[c] for c in self.cols] for row in rows)
                fh.flush()
                os.fsync(fh.fileno())
            return
        _write_parquet(self.out / "results" / f"part-{time.time_ns()}-{os.getpid()}.parquet", rows, self.cols)

    def close(self):
        """Flush, and (Parquet) join every part into one file."""
        self.flush()
        if self.fmt != "parquet":
            return
        parts = sorted((self.out / "results").glob("*.parquet"))
        if len(parts) > 1:
            table = read_results(self.out)
            rows = [dict(zip(table, values)) for values in zip(*table.values())]
            joined = self.out / "results" / f"part-{time.time_ns()}-{os.getpid()}.parquet"
            _write_parquet(joined, rows, self.cols)
            for part in parts:     # only now: a reader finds the rows in the parts, or in the joined file
                part.unlink()


def _write_parquet(path, rows, cols):
    import pyarrow as pa
    import pyarrow.parquet as pq
    tmp = path.with_name(f".{path.name}.tmp")   # hidden: never read as a part
    pq.write_table(pa.Table.from_pylist([{c: row[c] for c in cols} for row in rows], _arrow_schema(cols)), tmp)
    os.replace(tmp, path)


def _csv_value(kind, text):
    if kind == "int":
        return int(text)
    if kind == "float":
        return float(text)
    if kind == "bool":
        return text == "True"
    return text


def read_results(out) -> dict:
    """The results table of sweep directory ``out``: column name -> list, one entry per run, sorted by run id.

    Reads the Parquet parts (or the CSV file) whatever their number; a run
    recorded twice (a part written again before its predecessor was removed)
    counts once; a CSV line cut off by a kill is left out.
    """
    out = Path(out)
    meta = json.loads((out / "sweep.json").read_text())
    cols = meta["columns"]
    if meta["format"] == "csv":
        import csv
        rows = []
        path = out / "results.csv"
        if path.exists():
            with open(path, newline="") as fh:
                reader = csv.reader(fh)
                header = next(reader, None)
                for line in reader:
                    if header is None or len(line) != len(header):
                        continue
                    try:
                        rows.append({c: _csv_value(cols[c], v) for c, v in zip(header, line)})
                    except ValueError:   # a line cut off mid-number
                        continue
    else:
        import pyarrow.parquet as pq
        rows = []
        for part in sorted((out / "results").glob("*.parquet")):
            rows += pq.read_table(part).to_pylist()
    unique = {}
    for row in rows:
        unique.setdefault(row["run"], row)
    ordered = [unique[k] for k in sorted(unique)]
    return {c: [row[c] for row in ordered] for c in cols}


# --- the summary -----------------------------------------------------------------------------------

def _stats(values):
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if not x.size:
        return {"n": 0}
    p5, p50, p95 = np.percentile(x, [5, 50, 95])
    return {"n": int(x.size), "mean": float(x.mean()), "std": float(x.std(ddof=1)) if x.size > 1 else 0.0,
            "p5": float(p5), "p50": float(p50), "p95": float(p95)}


def wilson(k: int, n: int, confidence: float = 0.95):
    """Wilson score interval of a share k/n (scipy's binomtest), or (nan, nan) for n = 0."""
    if n == 0:
        return math.nan, math.nan
    from scipy.stats import binomtest
    ci = binomtest(k, n).proportion_ci(confidence, method="wilson")
    return float(ci.low), float(ci.high)


def bad_shifts(table) -> dict:
    """Per run (list, aligned with ``table``): why its shift is bad — "dip", "no lock", "abort" — or "" (good).

    Bad: torque-phase dip ratio < DIP_LIMIT, no lasting lock of the on-coming
    clutch within the run, or a supervisor abort (``ShiftPhase`` FAULT); a failed
    run (an error, not a shift) is None.
    """
    out = []
    for status, outcome, dip in zip(table["status"], table["tcu_outcome"], table["torque_phase_dip_ratio"]):
        if status == "failed":
            out.append(None)
        elif outcome == "fault":
            out.append("abort")
        elif status != "complete":
            out.append("no lock")
        else:
            out.append("dip" if dip < DIP_LIMIT else "")
    return out


def strategy_groups(table: dict, base_strategy: str) -> dict:
    """Per strategy (the ``scenario.strategy`` axis, else the base one): runs, the share of bad shifts
    (Wilson 95 %) and its reasons, and statistics of every metric."""
    runs = len(table["run"])
    bad = bad_shifts(table)
    strategy = table.get("scenario.strategy") or [base_strategy] * runs
    groups = {}
    for name in dict.fromkeys(strategy):
        rows = [i for i in range(runs) if strategy[i] == name]
        shifts = [i for i in rows if bad[i] is not None]
        k = sum(1 for i in shifts if bad[i])
        low, high = wilson(k, len(shifts))
        groups[name] = {
            "runs": len(rows), "shifts": len(shifts), "failed": len(rows) - len(shifts),
            "bad": k, "bad_share": k / len(shifts) if shifts else math.nan, "bad_ci95": [low, high],
            **{f"bad_{why.replace(' ', '_')}": sum(1 for i in shifts if bad[i] == why)
               for why in ("dip", "no lock", "abort")},
            "metrics": {m: _stats([table[m][i] for i in rows]) for m in METRIC_NAMES if m != "t_cmd"},
        }
    return groups


def pareto(fuel, quality) -> list:
    """Indices of the non-dominated points of (fuel, quality): less fuel and higher quality are better; a point is
    dominated by one at least as good in both and better in one.  Points with a NaN are in no set."""
    f, q = np.asarray(fuel, float), np.asarray(quality, float)
    ok = np.isfinite(f) & np.isfinite(q)
    return [i for i in np.flatnonzero(ok).tolist()
            if not np.any(ok & (f <= f[i]) & (q >= q[i]) & ((f < f[i]) | (q > q[i])))]


#: the shift-quality measure of a drive sweep's Pareto set: the worst torque-phase dip ratio of the judged power-on
#: upshifts (docs/drive.md: higher is better), the one number of the report that every shift's torque phase sets
PARETO_QUALITY = "worst_dip"


def calibration_groups(table: dict, axes) -> list:
    """A drive sweep's calibrations: one per combination of the values of the axes but :data:`DRIVEN`, in order
    of appearance, each with its drives' runs and, over its complete drives, the fuel per 100 km (distance
    weighted: all its fuel over all its distance), shifts per km, hunting, the worst dip and synchronisation
    error, the time outside the band, aborts and safe-state cycles; and ``pareto``: whether no other calibration
    burns less fuel at a worst dip at least as good (or as little at a better one)."""
    varied = [a for a in axes if a not in DRIVEN]
    runs = len(table["run"])
    keys = [tuple(table[a][i] for a in varied) for i in range(runs)]
    out = []
    for key in dict.fromkeys(keys):
        rows = [i for i in range(runs) if keys[i] == key]
        done = [i for i in rows if table["status"][i] == "complete"]

        def total(col):
            return float(sum(table[col][i] for i in done))

        def worst(col, pick):
            x = [table[col][i] for i in done if math.isfinite(table[col][i])]
            return pick(x) if x else math.nan

        km = total("distance_km")
        out.append({"calibration": dict(zip(varied, key)), "runs": [table["run"][i] for i in rows],
                    "drives": len(done), "failed": len(rows) - len(done), "distance_km": km,
                    "fuel_l_per_100km": total("fuel_kg") / FUEL_DENSITY / km * 100 if km > 0 else math.nan,
                    "shifts": int(total("shifts")), "shifts_per_km": total("shifts") / km if km > 0 else math.nan,
                    "hunting": int(total("hunting")), "worst_dip": worst("worst_dip", min),
                    "worst_sync_error_rpm": worst("worst_sync_error_rpm", max), "outside_s": total("outside_s"),
                    "aborted": int(total("aborted")), "safe_state_cycles": int(total("safe_state_cycles"))})
    front = set(pareto([g["fuel_l_per_100km"] for g in out], [g[PARETO_QUALITY] for g in out]))
    for k, g in enumerate(out):
        g["pareto"] = k in front
    return out


def pareto_by_cycle(table: dict) -> dict:
    """Per driven cycle window (``cycle_name``): the run ids of the calibrations no other one of that cycle
    dominates in fuel per 100 km and worst dip (:func:`pareto`)."""
    names = table["cycle_name"]
    out = {}
    for name in dict.fromkeys(n for n, status in zip(names, table["status"]) if status == "complete"):
        rows = [i for i, n in enumerate(names) if n == name and table["status"][i] == "complete"]
        front = pareto([table["fuel_l_per_100km"][i] for i in rows], [table[PARETO_QUALITY][i] for i in rows])
        out[name] = [table["run"][rows[k]] for k in front]
    return out


def summarize(spec: SweepSpec, table: dict, planned: int, session: dict | None = None) -> dict:
    """``summary.json``: counts, per strategy the share of bad shifts (Wilson 95 %) and metric statistics; of a
    drive sweep, its calibrations (:func:`calibration_groups`) and Pareto sets instead."""
    failed = [i for i, status in enumerate(table["status"]) if status == "failed"]
    out = {
        "name": spec.name, "spec": spec.path, "digest": spec.digest, "runs_planned": planned,
        "runs_done": len(table["run"]), "complete": table["status"].count("complete"),
        "incomplete": table["status"].count("incomplete"), "failed": len(failed),
        "first_errors": [{"run": table["run"][i], "reason": table["reason"][i]} for i in failed[:10]],
    }
    if spec.drive:
        groups = calibration_groups(table, [a.key for a in spec.axes])
        out.update(drive=True, pareto_quality=PARETO_QUALITY, calibrations=groups,
                   pareto=[k for k, g in enumerate(groups) if g["pareto"]], pareto_by_cycle=pareto_by_cycle(table))
    else:
        out.update(dip_limit=DIP_LIMIT, groups=strategy_groups(table, base_strategy(spec)))
    out["session"] = session or {}
    return out


def base_strategy(spec: SweepSpec) -> str:
    """The strategy of runs that do not vary it: the base scenario's."""
    from .scenario import Scenario
    return spec.tables.get("scenario", {}).get("strategy", Scenario().strategy)


# --- running a sweep -------------------------------------------------------------------------------

def _prepare(out: Path, spec: SweepSpec, fmt: str, cols: dict, total: int):
    """Create ``out`` (or check that it holds this SPEC's sweep) and write its ``sweep.json``."""
    meta_path = out / "sweep.json"
    if meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta.get("digest") != spec.digest:
            raise UsageError(f"{out} holds the results of another SPEC ({meta.get('spec')}, sweep "
                             f"{meta.get('name')!r}): use another --out, or the same SPEC to resume")
        if meta.get("format") != fmt:
            raise UsageError(f"{out} holds {meta.get('format')} results: resume with --format {meta.get('format')}")
        return
    out.mkdir(parents=True, exist_ok=True)
    meta = {"name": spec.name, "spec": spec.path, "digest": spec.digest, "format": fmt, "runs": total,
            "axes": [a.key for a in spec.axes], "base_strategy": base_strategy(spec), "columns": cols,
            "drive": spec.drive}
    tmp = out / ".sweep.json.tmp"
    tmp.write_text(json.dumps(meta, indent=2))
    os.replace(tmp, meta_path)


def _batches(todo, size, out, keep_logs, width):
    logs = out / "logs"
    if keep_logs:
        logs.mkdir(exist_ok=True)
    items = [(r.run, r.values, r.setup, str(logs / f"run-{r.run:0{width}d}.blf") if keep_logs else None, r.drive)
             for r in todo]
    for *_, log, _ in items:   # a run interrupted in an earlier session left its log unfinished: it runs again
        if log is not None:
            remove_unfinished(log)
    return [items[i:i + size] for i in range(0, len(items), size)]


def _warm():
    """Load what a run needs (imports, the compiled plant kernel) before the timing starts."""
    from .scenario import Scenario
    from .simulation import simulate
    simulate(Scenario(duration=0.1, t_shift=0.0))


def _rss_mb():
    import psutil
    return psutil.Process().memory_info().rss / 2**20


class _Serial:
    """Runs batches one after the other in this process (``--workers 0``)."""

    address, workers = "this process", 0

    def __init__(self):
        start = time.perf_counter()
        _warm()
        self.start_s = time.perf_counter() - start

    def results(self, batches, opts):
        for batch in batches:
            yield batch, run_batch(batch, **opts)

    def memory_mb(self):
        return {"this process": _rss_mb()}

    def close(self):
        pass


#: Dask settings of the workers of a sweep's own LocalCluster (diagnostics for a dashboard it does not serve)
_QUIET_WORKERS = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s"}


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored meanwhile (in the main thread; elsewhere signals cannot be set and nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class _Dask:
    """A Dask distributed client: on a new LocalCluster (``workers`` processes) or an existing scheduler.

    ``start_s``: the cluster's start-up and every worker's warm-up (imports, the compiled kernel).
    """

    def __init__(self, scheduler=None, workers=None):
        import logging

        import dask
        from dask.distributed import Client, LocalCluster
        start = time.perf_counter()
        self.cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout=10)
            except (OSError, TimeoutError) as exc:
                raise UsageError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
            self.client.wait_for_workers(1, timeout=120)
        else:
            # the workers start with SIGINT ignored (inherited): Ctrl-C in a terminal reaches the whole process
            # group, and this process, not each worker, stops the sweep (and then the workers).  Their
            # statistical profiler (a stack sample every 10 ms) and event-loop tick (every 20 ms) feed a
            # dashboard this cluster does not serve, and interrupt every run for the GIL: off and slowed.
            # Their logs are silenced below CRITICAL: a run that fails is a row with its error, and a
            # worker stopped mid-task by Ctrl-C logs its last heartbeat's failure with a traceback.
            with _sigint_ignored(), dask.config.set(_QUIET_WORKERS):
                self.cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                            processes=True, host="127.0.0.1", dashboard_address=None,
                                            silence_logs=logging.CRITICAL)
            self.client = Client(self.cluster)
        self.client.run(_warm)
        self.address = self.client.scheduler.address
        self.workers = len(self.client.scheduler_info()["workers"])
        self.start_s = time.perf_counter() - start

    def results(self, batches, opts):
        from dask.distributed import as_completed
        futures = {self.client.submit(run_batch, batch, **opts, pure=False): batch for batch in batches}
        try:
            for future in as_completed(futures):
                batch = futures[future]
                try:
                    rows = future.result()
                except Exception as exc:   # the task itself failed (a lost worker): its runs are rows with the error
                    text = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
                    rows = [dict((_row if driven is None else _drive_row)(run, values, setup.sensors.seed), reason=text)
                            for run, values, setup, _, driven in batch]
                yield batch, rows
        finally:
            self.client.cancel(list(futures))

    def memory_mb(self):
        return {w: mb for w, mb in self.client.run(_rss_mb).items()}

    def close(self):
        """Close the client, and the cluster this sweep started; its teardown says nothing.

        After a Ctrl-C its scheduler may still write to the client that just left, which it logs
        at CRITICAL with a traceback (1 sweep in 4 measured): a race of the teardown, nothing lost.
        """
        import logging
        if self.cluster is None:
            self.client.close()
            return
        logging.disable(logging.CRITICAL)
        try:
            self.client.close()
            self.cluster.close()
        finally:
            logging.disable(logging.NOTSET)


def run_sweep(spec: SweepSpec, out, *, scheduler=None, workers=None, fmt="parquet", keep_logs=False,
              batch=None, progress=None) -> dict:
    """Run every run of ``spec`` not yet in ``out``; returns the summary (as written to ``out/summary.json``).

    ``workers``: processes of a new LocalCluster (default: one per core; 0: no
    Dask, in this process); ``scheduler``: the address of an existing Dask
    scheduler instead.  ``batch``: runs per task (default: about 8 tasks per
    worker, at most 8 runs each).  ``progress(rows, total)`` is called with
    each batch's rows as it finishes; ``total``: the runs of this session.  A KeyboardInterrupt stops the sweep with
    every finished row written (and the summary), then propagates.
    """
    if fmt not in FORMATS:
        raise UsageError(f"--format {fmt}: choose from {', '.join(FORMATS)}")
    out = Path(out)
    runs = design(spec, keep_logs)
    cols = columns(spec)
    _prepare(out, spec, fmt, cols, len(runs))
    done = set(read_results(out)["run"])
    todo = [r for r in runs if r.run not in done]
    session = {"runs_skipped": len(runs) - len(todo), "runs": 0, "failed": 0, "interrupted": False}
    writer = ResultWriter(out, fmt, cols)
    executor, start = None, None
    try:
        if todo:
            executor = _Serial() if workers == 0 and not scheduler else _Dask(scheduler, workers)
            n = max(1, executor.workers)
            size = batch or max(1, min(8, len(todo) // (8 * n)))
            session.update(scheduler=executor.address, workers=executor.workers, batch=size,
                           dask_start_s=executor.start_s)
            opts = {"stop_after_shift": spec.stop_after_shift, "timeout": spec.timeout}
            start = time.perf_counter()
            for _, rows in executor.results(_batches(todo, size, out, keep_logs, len(str(len(runs) - 1))), opts):
                writer.add(rows)
                session["runs"] += len(rows)
                session["failed"] += sum(1 for row in rows if row["status"] == "failed")
                if progress is not None:
                    progress(rows, len(todo))
            session["wall_s"] = time.perf_counter() - start
            session["memory_mb"] = executor.memory_mb()
    except KeyboardInterrupt:
        session["interrupted"] = True
        raise
    finally:
        writer.close()
        if "wall_s" not in session and start is not None:
            session["wall_s"] = time.perf_counter() - start
        if session.get("wall_s"):
            session["runs_per_s"] = session["runs"] / session["wall_s"]
            session["shifts_per_min"] = 60.0 * session["runs_per_s"]
        summary = _json_ready(summarize(spec, read_results(out), len(runs), session))
        tmp = out / ".summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2))
        os.replace(tmp, out / "summary.json")
        if executor is not None:
            executor.close()
    return summary


def _json_ready(value):
    """numpy scalars as Python numbers and NaN as null: strict JSON."""
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    value = _plain(value)
    return None if isinstance(value, float) and not math.isfinite(value) else value
