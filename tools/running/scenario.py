"""What is run, and the one place the three parameter sets of a run are put together.

Ownership (docs/parameters.md): :class:`~shiftbench.plant.PlantParams` and
:class:`~shiftbench.plant.sensors.SensorParams` are the truth and go to the
plant only; :class:`~shiftbench.tcu.calibration.Calibration` is the TCU's belief
and goes to the TCU only; a :class:`Scenario` says what is run.  None of them
is ever rewritten from another, with two defined exceptions: the *fill-time
error* e and the *sensor kind*.  The plant's true fill time is the
calibration's fill time + e (:func:`true_fill_time`), in every command; a
scenario that sets both the plant's fill time and e is refused, one that sets
only the plant's fill time has e = plant - calibration.  ``--sensors KIND``
(``load_setup(sensor_kind=...)``) sets the plant's ``SensorParams.kind`` and the
TCU's ``Calibration.sensor_kind`` alike; a set-up whose two disagree is refused
before anything runs (the TCU would refuse the plant's frames).  The *profile*
(``--profile``, ``load_setup(profile=...)``, or ``[tcu] profile``:
``Calibration.profile``, docs/thesis-profile.md) is the TCU's; its sensor part is
a preset of the plant's (:data:`~shiftbench.plant.sensors.SENSOR_PRESETS`: the thesis
profile's noise on w_2 only), which :func:`make_setup` gives the keys of
``SensorParams`` the run did not set -- the plant never reads the calibration, nor
the TCU the plant's sensors.

A scenario file is TOML with the tables ``[scenario]``, ``[plant]``, ``[engine]``
(the plant's engine, :class:`~shiftbench.plant.engine.EngineParams`), ``[sensors]``, ``[tcu]``, ``[faults]`` (the faults injected, :mod:`.faults`) and
``[secoc]`` (SecOC of the commands; the key only ever on the command line), any
of them optional; any other table is an error.  :func:`load_setup` reads one,
applies command-line overrides and returns a :class:`Setup` (:func:`setup_from_tables`
does the same for tables already read, as a sweep does for each of its runs);
``simulate``, ``bench``, the ``plant`` and ``tcu`` nodes and everything later take
their parameters from it.
"""
from __future__ import annotations

import dataclasses
import math

from ...dbc.secoc import SecOCParams
from ...errors import ParameterError
from ...params import ParameterSet, check_tables, param, read_toml
from ...gearbox import Gearbox, load_gearbox
from ...plant.engine import EngineParams
from ...plant.params import PlantParams
from ...plant.sensors import SENSOR_PRESETS, SensorParams
from ...tcu.calibration import Calibration
from ...tcu.quality import check_source
from ...tcu.strategies import STRATEGIES
from ..faults.layer import FaultPlan, load_faults, replay_sources

__all__ = ["Scenario", "Setup", "RunFiles", "load_setup", "setup_from_tables", "make_setup", "true_fill_time",
           "check_shift_fits", "oncoming_element", "setup_gearboxes", "late_elements", "every_element_late",
           "SCENARIO_TABLES", "TABLE_SETS", "table_set"]

SCENARIO_TABLES = ("scenario", "plant", "engine", "sensors", "tcu", "faults", "secoc")
#: the largest run: cycles (3.6 h at 16 ms) and truth samples (kept in memory by simulate: ~0.5 GB)
MAX_CYCLES = 800_000
MAX_TRUTH_SAMPLES = 2_000_000
#: m/s, the lowest initial speed of a quasi-steady start on the move (0 is the standstill start)
MIN_MOVING_SPEED = 0.5
#: pulses a wheel may count in one cycle at the initial speed: a quarter of what the 16-bit counter's
#: unwrapping follows (2^15), so the shaft may speed up 4x during the run
MAX_PULSES_PER_CYCLE = 1 << 13


@dataclasses.dataclass(frozen=True)
class Scenario(ParameterSet):
    """One run of a 1-2 upshift: what the bench does (table ``[scenario]``)."""

    strategy: str = param("hybrid", check=None, doc="shift strategy: hybrid, scheme1 or scheme2")
    quality: str = param("accel", check=None, doc="quality indicator of the hybrid: accel or torque")
    estimator: str = param("true", check=None, doc="quality-indicator source (the TCU's --estimator)")
    fill_time_error: float = param(None, "s", "finite", "plant's true fill time minus the TCU's calibrated one "
                                   "(unset: 0, or the plant's own dt_c2 when [plant] sets it)", kind=float, lo=-2, hi=10)
    duration: float = param(2.6, "s", "positive", "simulated time", lo=0, hi=3600)
    t_shift: float = param(0.5, "s", "nonnegative", "time of the shift request", lo=0, hi=3600)
    loop_time: float = param(None, "s", "positive", "TCU loop time and plant cycle (unset: the DBC's, 16 ms)",
                             kind=float, lo=0.001, hi=0.1)
    truth_per_cycle: int = param(None, "", "count", "truth samples per plant cycle (unset: the DBC's, 4)", kind=int, lo=1, hi=64)
    speed: float = param(8.0, "m/s", "nonnegative", "initial vehicle speed (0: a standstill start in first gear, the "
                         "map engine idling and the TCU's launch control on; else at least 0.5)", lo=0, hi=60)
    truth: bool = param(True, check=None, doc="send the truth/instrumentation frames")
    torque_sensor: bool = param(True, check=None, doc="output-shaft torque sensor fitted")
    nn_weights: str = param("", check=None, doc="NN weights file (.npz from nn-train) for estimator 'nn'")
    shifts: int = param(1, "", "count", "shifts of a series (shiftbench series): each in a segment of `duration` s "
                        "that starts with a test-cell reset to first gear", lo=1, hi=10000)
    adapt: bool = param(False, check=None, doc="the TCU learns its fill time from shift to shift (tcu/adaptation.py)")
    tip_in: float = param(0.0, "-", "fraction", "engine-torque tip-in in first gear: the run starts quasi-steady at "
                          "(1 - tip_in) T_e and the engine torque steps to T_e at tip_in_time (0: none); the "
                          "transient twists the driveline (an NN test shift, see nn-train)", hi=0.5)
    tip_in_time: float = param(0.1, "s", "nonnegative", "time of the tip-in's engine-torque step", lo=0, hi=3600)
    gearbox: str = param("two-speed", check=None, doc="the gearbox of plant (truth) and TCU (belief) alike: a "
                         "shipped name (two-speed, six-speed) or a TOML file with a [gearbox] table; two-speed is "
                         "Table 4.1's (the [plant] table's R_1, A_i, ...)")
    shift: str = param("1-2", check=None, doc="the requested single-step shift FROM-TO (gear positions, e.g. 3-2): "
                       "the run starts quasi-steady in FROM; power-on or coast by the engine torque")
    pedal: float = param(1.0, "-", "fraction", "accelerator pedal (BenchDriver.Pedal; 0: released, a coast shift); "
                         "below 1 needs the map engine ([engine] mode)")
    grade: float = param(0.0, "%", "finite", "road grade, uphill positive", lo=-30, hi=30)
    mass: float = param(None, "kg", "positive", "vehicle mass with any tow load (unset: the plant's M_h, Table "
                        "4.1's 1644 kg)", kind=float, lo=100, hi=100000)

    TOML_TABLE = "scenario"

    @property
    def gears(self) -> tuple:
        """(from gear, to gear) of :attr:`shift` (1-based positions)."""
        low, _, high = self.shift.partition("-")
        return int(low), int(high)

    @property
    def thesis_gearbox(self) -> bool:
        """The two-speed of Table 4.1 (the [plant] table's), not a gearbox file."""
        return self.gearbox == "two-speed"

    def check(self):
        low, sep, high = self.shift.partition("-")
        if not (sep and low.isdigit() and high.isdigit() and abs(int(low) - int(high)) == 1 and min(int(low), int(high)) >= 1):
            raise ParameterError(f"Scenario.shift = {self.shift!r}: give a single-step shift FROM-TO of gear "
                                 f"positions, e.g. 1-2 or 3-2")
        if 0 < self.speed < MIN_MOVING_SPEED:
            raise ParameterError(f"Scenario.speed = {self.speed:g} m/s: give 0 (a standstill start) or at least "
                                 f"{MIN_MOVING_SPEED:g} m/s")
        if self.speed == 0 and self.gears[0] != 1:
            raise ParameterError(f"Scenario.speed = 0 is a standstill start in first gear, not in gear {self.gears[0]} "
                                 f"(shift {self.shift})")
        if self.strategy not in STRATEGIES:
            raise ParameterError(f"Scenario.strategy = {self.strategy!r}: choose from {', '.join(STRATEGIES)}")
        try:
            check_source(self.estimator, self.quality)
        except ParameterError as exc:
            raise ParameterError(f"Scenario: {exc}") from None
        if self.estimator == "true" and not self.truth:
            raise ParameterError("Scenario.estimator 'true' reads the truth frames: it needs truth = true")
        if self.tip_in > 0 and self.tip_in_time >= self.t_shift:
            raise ParameterError(f"Scenario.tip_in_time = {self.tip_in_time:g} s must come before the shift request "
                                 f"(t_shift = {self.t_shift:g} s): the tip-in is a first-gear transient")
        if self.duration <= self.t_shift:
            raise ParameterError(f"Scenario.duration = {self.duration} s must exceed the shift request time "
                                 f"t_shift = {self.t_shift} s")
        from ...dbc.spec import contract
        dt, per, cycles, _ = self.timing(contract())
        if cycles < 1:
            raise ParameterError(f"Scenario.duration = {self.duration:g} s is shorter than one cycle ({dt:g} s)")
        if self.shifts > 1 and cycles >= 1 << 15:
            raise ParameterError(f"Scenario.duration = {self.duration:g} s is {cycles} cycles: a series' shifts are "
                                 f"scheduled by their 16-bit plant cycle, so each lasts under {1 << 15} cycles")
        total = cycles * self.shifts
        if total > MAX_CYCLES or total * per > MAX_TRUTH_SAMPLES:
            run = f"{self.shifts} x {self.duration:g} s" if self.shifts > 1 else f"duration {self.duration:g} s"
            raise ParameterError(f"Scenario: {run} at {dt:g} s per cycle and {per} truth samples "
                                 f"per cycle is {total} cycles and {total * per} samples (at most {MAX_CYCLES} and "
                                 f"{MAX_TRUTH_SAMPLES}: a run's loops and memory are bounded before it starts)")

    def timing(self, contract):
        """(loop time s, truth samples per cycle, cycles of one shift's segment, cycle of the shift request in it).

        A series (``shifts`` > 1) runs ``shifts`` segments one after the other: ``shifts`` times the cycles.
        """
        dt = self.loop_time or contract.loop_time
        per = self.truth_per_cycle or max(1, round(dt / contract.truth_sample_time))
        return dt, per, int(round(self.duration / dt)), int(round(self.t_shift / dt))


def true_fill_time(plant: PlantParams, calibration: Calibration, fill_time_error: float | None) -> PlantParams:
    """The plant with its true fill time: ``calibration.fill_time + e`` (docs/parameters.md: the one definition of e).

    ``fill_time_error`` None means the scenario did not set e: a plant whose
    ``dt_c2`` was set explicitly keeps it (e = plant - calibration), any other
    plant gets the calibration's fill time (e = 0).  Setting both is refused.
    This is the fill time of the first shift of a series; a list of fill times
    (``dt_c2_shifts``) sets the plant's fill time like ``dt_c2`` does, from its first value.
    """
    listed = plant.dt_c2_shifts
    if listed:
        if "dt_c2" in plant.explicit and plant.dt_c2 != listed[0]:
            raise ParameterError(f"the plant sets both dt_c2 = {plant.dt_c2:g} s and dt_c2_shifts (first shift "
                                 f"{listed[0]:g} s): give one of them")
        plant = plant.replace(dt_c2=listed[0])
    explicit = "dt_c2" in plant.explicit
    if fill_time_error is not None and explicit:
        raise ParameterError(f"the scenario sets both the plant's fill time (dt_c2 = {plant.dt_c2:g} s) and a "
                             f"fill-time error ({fill_time_error:+g} s): give one of them")
    if fill_time_error is None:
        if explicit:
            return plant
        fill_time_error = 0.0
    true = calibration.fill_time + fill_time_error
    if not true >= 0:
        raise ParameterError(f"fill-time error {fill_time_error:+g} s makes the true fill time negative "
                             f"(calibrated fill time {calibration.fill_time:g} s)")
    return plant.replace(dt_c2=true)


@dataclasses.dataclass(frozen=True)
class Setup:
    """The parameters of one run, each owner's set apart; ``plant.dt_c2`` is the true fill time."""

    scenario: Scenario
    plant: PlantParams
    sensors: SensorParams
    calibration: Calibration
    source: str = ""        # the scenario file, if any
    faults: FaultPlan | None = None          # the faults injected (None: none)
    secoc: SecOCParams = SecOCParams()       # SecOC of the commands (off by default)
    engine: EngineParams = EngineParams()    # the plant's engine (truth)
    gearbox: Gearbox | None = None           # the plant's gearbox file, with the true fill time (None: the two-speed)
    belief: Gearbox | None = None            # the TCU's copy of the same file (None: its calibration's two-speed)

    @property
    def fill_time_error(self) -> float:
        """e = the plant's true fill time - the calibration's, s (of the requested shift's on-coming element
        with a gearbox file)."""
        if self.gearbox is None:
            return self.plant.dt_c2 - self.calibration.fill_time
        name = oncoming_element(self.gearbox, *self.scenario.gears)
        return self.gearbox.element(name).fill_time - self.belief.element(name).fill_time

    def plant_gearbox(self) -> Gearbox:
        """The gearbox the plant runs: the file's, or the two-speed of its parameters."""
        return self.gearbox or self.plant.gearbox()

    def shift_ratios(self) -> tuple:
        """(R_low, R_high): the plant's speed ratios of the requested shift's pair (g, g+1)."""
        gearbox, low = self.plant_gearbox(), min(self.scenario.gears)
        return gearbox.ratio(low), gearbox.ratio(low + 1)

    @property
    def thesis_shift(self) -> bool:
        """The thesis's run: the 1-2 upshift of the two-speed under its constant engine (the TCU's shift types off)."""
        return self.gearbox is None and self.scenario.shift == "1-2" and not self.engine.is_map

    def provenance(self) -> dict:
        """What the bench runs, for ``BenchProvenance`` (the plant and TCU describe their own sets; each node's
        port adds its SecOC settings and key fingerprint, :meth:`~shiftbench.port.Port.describe`)."""
        from ... import __version__
        out = {"node": "bench", "shiftbench": __version__, "scenario": self.scenario.values(),
               "fill_time_error": round(self.fill_time_error, 12), "source": self.source}
        if self.faults is not None:
            out["faults"] = self.faults.describe()
        return out

    def pair_calibration(self, g: int):
        """The TCU's calibration of the pair (g, g+1) (:meth:`~shiftbench.tcu.calibration.Calibration.for_pair` on
        its gearbox belief; without one, the calibration itself: the two-speed's pair)."""
        return self.calibration if self.belief is None else self.calibration.for_pair(self.belief, g)

    def hold_pressure(self) -> float:
        """The pressure (kPa) the TCU holds the start gear's slot element at (its pair's ``P_hold`` or ``P_full``):
        the plant's start pressure."""
        if self.belief is None:
            return self.calibration.P_hold
        gear = self.scenario.gears[0]
        pair = min(gear, self.belief.top - 1)
        cal = self.pair_calibration(pair)
        return cal.P_hold if gear == pair else cal.P_full

    def plant_node(self, port, **options):
        """The plant of this setup on ``port`` (the one place a Setup's sets become a :class:`PlantNode`);
        ``options``: the :class:`PlantNode` keywords a run adds (``brake_max``)."""
        from ...plant.node import PlantNode
        sc = self.scenario
        return PlantNode(port, self.plant, self.sensors, sc.loop_time, sc.truth_per_cycle, sc.speed,
                         self.hold_pressure(), torque_sensor=sc.torque_sensor, truth=sc.truth, tip_in=sc.tip_in,
                         tip_in_time=sc.tip_in_time, gearbox=self.gearbox, gear=sc.gears[0], grade=sc.grade,
                         engine=self.engine, pedal=sc.pedal, **options)

    def tcu_node(self, port, log=lambda *_: None, files: RunFiles | None = None, **options):
        """The TCU of this setup on ``port``; ``files``: what :meth:`read_files` read (else the TCU reads its
        NN weights itself); ``options``: the :class:`TcuNode` keywords a run adds (``truth_source``,
        ``adaptation``, ``partial_wait``, ``gap_after``, ``schedule``, ``launch``).  A standstill start (speed 0)
        turns its launch control on (:mod:`shiftbench.tcu.launch`) unless ``launch`` says, and starts it open."""
        from ...tcu.node import TcuNode
        sc = self.scenario
        weights = files.networks if files is not None and files.networks is not None else sc.nn_weights or None
        from ...tcu.uds import attach
        node = TcuNode(port, sc.strategy, sc.quality, sc.estimator, self.calibration, sc.loop_time,
                       sc.truth_per_cycle, log=log, nn_weights=weights, gearbox=self.belief, gear=sc.gears[0],
                       shift_types=not self.thesis_shift, launch=options.pop("launch", sc.speed == 0),
                       standing=sc.speed == 0, **options)
        attach(node)   # every TCU serves UDS (docs/diagnostics.md)
        return node

    def read_files(self) -> RunFiles:
        """Read and check the files this setup names beyond its parameter files -- the NN weights of estimator
        'nn', the ``source`` logs of replay faults -- so that a bad one is refused before any output is opened."""
        from ...dbc.spec import contract
        from ...tcu.quality import nn_networks
        networks = nn_networks(self.scenario.nn_weights or None) if self.scenario.estimator == "nn" else None
        return RunFiles(networks, replay_sources(self.faults, contract()) if self.faults is not None else {})


@dataclasses.dataclass(frozen=True)
class RunFiles:
    """What the files a :class:`Setup` names hold, read before a run opens its outputs (:meth:`Setup.read_files`)."""

    networks: object = None      # the TorqueNetworks of estimator 'nn' (None: another estimator)
    replay: dict = dataclasses.field(default_factory=dict)   # a replay source's path -> (frame ID, cycle) -> data


def load_setup(path=None, *, calibration_file=None, plant: PlantParams | None = None,
               sensors: SensorParams | None = None, calibration: Calibration | None = None,
               sensor_kind: str | None = None, profile: str | None = None, faults_file=None, secoc: bool | None = None,
               engine_mode: str | None = None, **overrides) -> Setup:
    """The :class:`Setup` of a scenario file (optional) with overrides.

    ``overrides`` are :class:`Scenario` fields (None values are ignored: an option
    not given on the command line); ``plant``/``sensors``/``calibration`` replace
    the file's tables; ``calibration_file`` is a TCU calibration (table ``[tcu]``),
    which a scenario file may not give as well, ``faults_file`` likewise the
    ``[faults]`` table; ``secoc`` (None: the file's) turns SecOC on or off;
    ``sensor_kind`` sets the sensor kind of both the plant and the TCU, ``profile``
    the calibration's profile (over the file's; its sensor preset follows, :func:`make_setup`).  The TCU
    calibration is the shipped one of the run's sensor kind
    (:meth:`~shiftbench.tcu.calibration.Calibration.for_kind`: ``sensor_kind``, else
    the calibration's own ``sensor_kind``, else the default) with the keys of
    ``[tcu]`` or ``calibration_file`` over it.  The true fill time is resolved by
    :func:`true_fill_time`.
    """
    data = {}
    if path is not None:
        data = read_toml(path)
        check_tables(data, path, SCENARIO_TABLES)
    return setup_from_tables(data, str(path or ""), calibration_file=calibration_file, plant=plant, sensors=sensors,
                             calibration=calibration, sensor_kind=sensor_kind, profile=profile,
                             faults_file=faults_file, secoc=secoc, engine_mode=engine_mode, **overrides)


def setup_from_tables(data: dict, source: str = "", *, calibration_file=None, plant: PlantParams | None = None,
                      sensors: SensorParams | None = None, calibration: Calibration | None = None,
                      sensor_kind: str | None = None, profile: str | None = None, faults_file=None,
                      secoc: bool | None = None, engine_mode: str | None = None, **overrides) -> Setup:
    """The :class:`Setup` of the tables of a scenario file already read (``data``: table name -> mapping).

    As :func:`load_setup` (``source``: the file they came from, for messages and
    the provenance; ``engine_mode`` sets the ``[engine]`` mode over the file's); each set refuses unknown keys, wrong types and values
    outside their rule with one line naming the key.
    """
    where = source or "scenario"
    for table in SCENARIO_TABLES:
        if not isinstance(data.get(table, {}), dict):
            raise ParameterError(f"{where}: [{table}] must be a table")
    values = dict(data.get("scenario", {}))
    values.update({k: v for k, v in overrides.items() if v is not None})
    scenario = Scenario.from_mapping(values, where=f"{where} [scenario]")
    if plant is None:
        plant = PlantParams.from_mapping(data.get("plant", {}), where=f"{where} [plant]")
    if sensors is None:
        sensors = SensorParams.from_mapping(data.get("sensors", {}), where=f"{where} [sensors]")
    if calibration is None:
        if calibration_file is not None and "tcu" in data:
            raise ParameterError(f"{where} has a [tcu] table and --calibration {calibration_file} was given: "
                                 f"give the calibration once")
        if calibration_file is not None:
            table, at = read_toml(calibration_file).get("tcu", {}), f"{calibration_file} [tcu]"
        else:
            table, at = data.get("tcu", {}), f"{where} [tcu]"
        # the shipped calibration of the run's sensor kind, the given keys over it (never the plant's
        # [sensors] kind: the TCU does not read the truth; --sensors names the kind of both)
        if profile is not None and isinstance(table, dict):
            table = {**table, "profile": profile}
        calibration = Calibration.for_kind(sensor_kind, table, where=at)
    elif profile is not None and calibration.profile != profile:
        raise ParameterError(f"the calibration given is of profile {calibration.profile!r}, the run asks for "
                             f"{profile!r}: give the profile once")
    if sensor_kind is not None:
        sensors = sensors.replace(kind=sensor_kind)
        calibration = calibration.replace(sensor_kind=sensor_kind)
    if faults_file is not None and "faults" in data:
        raise ParameterError(f"{where} has a [faults] table and --faults {faults_file} was given: give the faults once")
    faults = load_faults(faults_file) if faults_file is not None else \
        FaultPlan.from_mapping(data["faults"], where=f"{where} [faults]") if "faults" in data else None
    secoc_params = SecOCParams.from_mapping(data.get("secoc", {}), where=f"{where} [secoc]")
    if secoc is not None:
        secoc_params = secoc_params.replace(enabled=secoc)
    engine = EngineParams.from_mapping({**data.get("engine", {}), **({"mode": engine_mode} if engine_mode else {})},
                                       where=f"{where} [engine]")
    return make_setup(scenario, plant, sensors, calibration, source, faults, secoc_params, engine)


def make_setup(scenario: Scenario | None = None, plant: PlantParams | None = None, sensors: SensorParams | None = None,
               calibration: Calibration | None = None, source: str = "", faults: FaultPlan | None = None,
               secoc: SecOCParams | None = None, engine: EngineParams | None = None) -> Setup:
    """A :class:`Setup` from the sets themselves (defaults for those not given), fill time resolved, the sensors
    given the sensor preset of the calibration's profile on the keys they do not set (:func:`profile_sensors`).

    Refuses plant sensors and a TCU calibration of different sensor kinds (neither is
    derived from the other: the plant's sensors are truth the TCU does not read).  The gearbox
    (:func:`setup_gearboxes`) is read for plant and TCU apart; the engine is the map engine when the
    gearbox is a file and ``engine`` does not set its mode (Table 4.1's constant engine belongs to the
    two-speed), and a pedal below 1 needs it; ``Scenario.mass`` is the plant's ``M_h``.
    """
    scenario = scenario or Scenario()
    calibration = calibration or Calibration()
    sensors = sensors or SensorParams()
    if sensors.kind != calibration.sensor_kind:
        raise ParameterError(f"the plant's sensors are {sensors.kind} ([sensors] kind) but the TCU calibration "
                             f"expects {calibration.sensor_kind} ([tcu] sensor_kind): give --sensors KIND to set both")
    sensors = profile_sensors(sensors, calibration.profile)
    plant = true_fill_time(plant or PlantParams(), calibration, scenario.fill_time_error)
    if scenario.mass is not None:
        if "M_h" in plant.explicit and plant.M_h != scenario.mass:
            raise ParameterError(f"the scenario sets both the plant's M_h = {plant.M_h:g} kg and mass = "
                                 f"{scenario.mass:g} kg: give one of them")
        plant = plant.replace(M_h=scenario.mass)
    engine = engine or EngineParams()
    if not scenario.thesis_gearbox and "mode" not in engine.explicit:
        engine = engine.replace(mode="map")
    if scenario.speed == 0 and not engine.is_map:
        raise ParameterError("Scenario.speed = 0 (a standstill start) needs the map engine: Table 4.1's constant "
                             "engine has no idle-speed controller to idle on ([engine] mode = \"map\", --engine map)")
    if scenario.pedal != 1.0 and not engine.is_map:
        raise ParameterError(f"Scenario.pedal = {scenario.pedal:g}: Table 4.1's constant engine has no pedal "
                             f"(its torque is T_e); give the map engine ([engine] mode = \"map\", --engine map)")
    gearbox, belief = setup_gearboxes(scenario, plant, calibration)
    setup = Setup(scenario, plant, sensors, calibration, source, faults, secoc or SecOCParams(), engine, gearbox,
                  belief)
    check_pulse_rates(setup)
    return setup


def oncoming_element(gearbox: Gearbox, start: int, target: int) -> str:
    """The element the shift ``start`` -> ``target`` (single step) engages: engaged in ``target`` only."""
    off, on = gearbox.pair(min(start, target))
    return on if target > start else off


def setup_gearboxes(scenario: Scenario, plant: PlantParams, calibration: Calibration) -> tuple:
    """(plant's gearbox, TCU's gearbox) of a scenario: (None, None) for the two-speed of Table 4.1, else the
    file read twice -- the TCU's copy is its belief, the plant's has the true fill time of the requested
    shift's on-coming element, the belief's + the fill-time error (unset: 0; on the two-speed e is C2's,
    :func:`true_fill_time`).  A shift the gearbox does not have is refused."""
    start, target = scenario.gears
    if scenario.thesis_gearbox:
        if max(start, target) > 2:
            raise ParameterError(f"Scenario.shift = {scenario.shift!r}: the two-speed gearbox has gears 1 and 2 "
                                 f"(give --gearbox six-speed or a gearbox file)")
        return None, None
    belief = load_gearbox(scenario.gearbox)
    if max(start, target) > belief.top:
        raise ParameterError(f"Scenario.shift = {scenario.shift!r}: gearbox {belief.name!r} has gears 1..{belief.top}")
    return late_elements(belief, (oncoming_element(belief, start, target),), scenario.fill_time_error or 0.0), belief


def late_elements(belief: Gearbox, names, e: float) -> Gearbox:
    """The plant's gearbox: ``belief`` with the elements ``names`` filling ``e`` s later (a ParameterError for a
    negative fill time)."""
    for name in names:
        if not belief.element(name).fill_time + e >= 0:
            raise ParameterError(f"fill-time error {e:+g} s makes the true fill time of element {name} negative "
                                 f"(its fill time {belief.element(name).fill_time:g} s)")
    return belief.replace(elements=tuple(el.replace(fill_time=el.fill_time + e) if el.name in names else el
                                         for el in belief.elements))


def every_element_late(setup: Setup) -> Setup:
    """``setup`` with every element of the plant's gearbox filling the scenario's ``fill_time_error`` later than
    the TCU's belief says -- a drive's error: it has no one requested shift, it shifts onto each element
    (``setup_gearboxes`` gives it to the requested shift's on-coming only).  The two-speed's is unchanged."""
    if setup.belief is None:
        return setup
    e = setup.scenario.fill_time_error or 0.0
    return dataclasses.replace(setup, gearbox=late_elements(setup.belief, [el.name for el in setup.belief.elements], e))


def profile_sensors(sensors: SensorParams, profile: str) -> SensorParams:
    """``sensors`` with the sensor preset of ``profile`` on the keys they do not set themselves."""
    preset = {k: v for k, v in SENSOR_PRESETS[profile].items() if k not in sensors.explicit}
    try:
        return sensors.replace(**preset) if preset else sensors
    except ParameterError as exc:
        given = ", ".join(f"{k} = {v!r}" for k, v in preset.items())
        raise ParameterError(f"profile {profile!r} sets the sensors' {given} ({exc})") from None


def check_shift_fits(setup: Setup):
    """Refuse a run in which no shift can complete: the on-coming clutch must be filled, with the metrics'
    margin after its lock, before the run (each shift's segment of a series) ends.

    The fill starts with the TCU's fill command at the shift request ``t_shift`` and takes the plant's
    true fill time ``dt_c2``; the on-coming cannot lock before it is filled, and the metrics need
    ``t_lock + 0.4 s`` (``metrics.POST_WINDOW``) within the run.  So ``t_shift + dt_c2 + 0.4 s``
    must not exceed ``duration``.  A ``ParameterError`` naming the limit otherwise (not checked by
    :func:`make_setup`: a short run without a shift is a legitimate look at first gear for a test).
    """
    from ..logs.metrics import POST_WINDOW
    sc, margin = setup.scenario, POST_WINDOW[1]
    if setup.gearbox is not None:   # the requested shift's on-coming element
        fills = [setup.gearbox.element(oncoming_element(setup.gearbox, *sc.gears)).fill_time]
    elif sc.shifts > 1:
        fills = [setup.plant.for_shift(n).dt_c2 for n in range(sc.shifts)]
    else:
        fills = [setup.plant.dt_c2]
    n = max(range(len(fills)), key=fills.__getitem__)
    filled = sc.t_shift + fills[n]
    if filled + margin <= sc.duration + 1e-9:
        return
    which = f"shift {n + 1} of the series: " if sc.shifts > 1 else ""
    e = setup.fill_time_error if sc.shifts == 1 else fills[n] - setup.calibration.fill_time
    e_max = sc.duration - margin - sc.t_shift - (fills[n] - e)
    instead = f" or a fill-time error of at most {e_max:+.3g} s" if sc.shifts == 1 and abs(e) > 1e-12 else ""
    raise ParameterError(
        f"{which}the on-coming clutch is filled at {filled:g} s (the request at t_shift = {sc.t_shift:g} s + the true "
        f"fill time {fills[n]:g} s, fill-time error {e:+g} s), so no shift can lock and be measured (t_lock + "
        f"{margin:g} s) within duration = {sc.duration:g} s: give a duration of at least "
        f"{filled + margin:g} s{instead}")


def check_pulse_rates(setup: Setup):
    """Refuse sensors that count more pulses per cycle at the start than the 16-bit counters can follow.

    The start is the shift's first gear g at the scenario's speed V, the wheels rolling:
    w_wf = V/h_f, w_2 = w_wf/R_d, w_1 = w_2/R_g (rad/s); pulses per cycle = teeth w dt / 2 pi.
    """
    from ...dbc.spec import contract
    scenario, plant, sensors = setup.scenario, setup.plant, setup.sensors
    gearbox = setup.plant_gearbox()
    R_d, R_g = gearbox.final_drive, gearbox.ratio(scenario.gears[0])
    dt = scenario.timing(contract())[0]
    w_wf = scenario.speed / plant.h_f
    for name, w in (("teeth_input", w_wf / R_d / R_g), ("teeth_output", w_wf / R_d),
                    ("teeth_wheel", w_wf)):
        pulses = getattr(sensors, name) * w * dt / (2 * math.pi)
        if pulses > MAX_PULSES_PER_CYCLE:
            raise ParameterError(f"SensorParams.{name} = {getattr(sensors, name)} counts {pulses:.0f} pulses per "
                                 f"{dt:g} s cycle at {scenario.speed:g} m/s (at most {MAX_PULSES_PER_CYCLE}: the "
                                 f"16-bit counter must not wrap ambiguously)")


#: table of a scenario file -> the parameter set it holds
TABLE_SETS = {"scenario": Scenario, "plant": PlantParams, "engine": EngineParams, "sensors": SensorParams,
              "tcu": Calibration}


def table_set(table: str, mapping: dict, where: str):
    """The parameter set of ``table`` from its ``mapping`` (``[tcu]``: the shipped calibration of its
    ``sensor_kind`` with the keys over it, as :func:`setup_from_tables` builds it)."""
    if table == "tcu":
        return Calibration.for_kind(None, mapping, where=where)
    return TABLE_SETS[table].from_mapping(mapping, where=where)
