"""The command-line options that make a :class:`~.scenario.Setup`, shared by simulate, bench, plant and tcu.

Every option is a :class:`~.scenario.Scenario` field (or the scenario,
calibration and fault files, SecOC on or off), but ``--engine``, the plant's
``EngineParams.mode``, and ``--sensors``, which sets the
sensor kind of the plant (``SensorParams.kind``) and of the TCU
(``Calibration.sensor_kind``) alike, and ``--profile``, the calibration's profile
(``Calibration.profile``, whose sensor preset the plant's sensors take,
:func:`~.scenario.make_setup`); an option not given leaves the scenario
file's value or the default.  ``bench`` hands the options it got to its plant
and TCU children (:func:`setup_argv`), and each loads the same :class:`Setup`
with :func:`setup_from_args`, so the three processes agree on every parameter.
The SecOC key is named on the command line only (a file or an environment
variable, :func:`secoc_key`), never in a scenario file.  Every command that runs
a set-up calls :func:`prepare_run` before it opens any output: what the run
reads (the key, NN weights, replay sources, the adaptation file) is read and
checked, and its log checked (:func:`check_log`), so a bad input never costs an
existing log.
"""
from __future__ import annotations

import argparse

from ...dbc.enums import DEFAULT_SENSOR_KIND, SENSOR_KINDS
from ...plant.engine import ENGINE_MODES
from ...tcu.calibration import PROFILES
from ...tcu.quality import QUALITIES, QUALITY_SOURCES
from ...tcu.strategies import STRATEGIES
from .scenario import Scenario, check_shift_fits, load_setup

__all__ = ["add_setup_arguments", "setup_from_args", "setup_argv", "prepare_run", "check_log", "secoc_key",
           "add_adaptation_argument", "adaptation_from_args", "check_adaptation_args", "OPTIONS", "ONE_SHIFT_OPTIONS",
           "NODE_OPTIONS"]

_SOURCES = "; ".join(f"{q}: {', '.join(names)}" for q, names in QUALITY_SOURCES.items())
_DEFAULTS = Scenario()

#: Scenario field (or "sensors") -> (flag, argparse keywords)
OPTIONS = {
    "sensors": ("--sensors", dict(choices=SENSOR_KINDS, help="speed-sensor kind of plant and TCU alike "
                                                             f"(default: the files' or {DEFAULT_SENSOR_KIND})")),
    "profile": ("--profile", dict(choices=PROFILES, help="the TCU's controllers: shipped (calibrated) or thesis (as "
                                                         "printed, docs/thesis-profile.md; default: the files' or "
                                                         "shipped)")),
    "strategy": ("--strategy", dict(choices=STRATEGIES, help=f"shift strategy (default {_DEFAULTS.strategy})")),
    "quality": ("--quality", dict(choices=QUALITIES, help=f"quality indicator (default {_DEFAULTS.quality})")),
    "estimator": ("--estimator", dict(help=f"quality-indicator source ({_SOURCES}; default {_DEFAULTS.estimator})")),
    "nn_weights": ("--nn-weights", dict(metavar="NPZ", help="NN torque-estimator weights for --estimator nn "
                                                            "(from nn-train)")),
    "fill_time_error": ("--fill-time-error", dict(type=float, metavar="SECONDS",
                                                  help="plant's true fill time minus the TCU's calibrated one "
                                                       "(default 0)")),
    "duration": ("--duration", dict(type=float, metavar="SECONDS",
                                    help=f"simulated seconds (default {_DEFAULTS.duration:g})")),
    "t_shift": ("--t-shift", dict(type=float, metavar="SECONDS",
                                  help=f"shift request time (default {_DEFAULTS.t_shift:g})")),
    "speed": ("--speed", dict(type=float, metavar="M/S", help=f"initial vehicle speed (default {_DEFAULTS.speed:g})")),
    "tip_in": ("--tip-in", dict(type=float, metavar="FRACTION",
                                help=f"first-gear engine-torque tip-in: start at (1 - FRACTION) T_e, step to T_e at "
                                     f"tip_in_time ({_DEFAULTS.tip_in_time:g} s; an NN test shift; default none)")),
    "loop_time": ("--loop-time", dict(type=float, metavar="SECONDS",
                                      help="cycle time (default: the DBC's GenMsgCycleTime, 0.016)")),
    "truth": ("--no-truth", dict(action="store_false", default=None,
                                 help="no truth/instrumentation frames (no metrics then; the TCU needs an estimator)")),
    "torque_sensor": ("--no-torque-sensor", dict(action="store_false", default=None,
                                                 help="the output-shaft torque sensor is switched off")),
    "shifts": ("--shifts", dict(type=int, metavar="N", help="shifts of the series, each in a --duration segment "
                                                            "after a test-cell reset (default 1)")),
    "adapt": ("--adapt", dict(action=argparse.BooleanOptionalAction, default=None,
                              help="the TCU learns its fill time from shift to shift (default: off)")),
    "gearbox": ("--gearbox", dict(metavar="NAME|TOML", help="gearbox of plant and TCU: two-speed (Table 4.1, "
                                                            "default), six-speed, or a TOML file with [gearbox]")),
    "shift": ("--shift", dict(metavar="FROM-TO", help="the requested single-step shift, up or down, e.g. 3-2 "
                                                      f"(default {_DEFAULTS.shift})")),
    "engine": ("--engine", dict(choices=ENGINE_MODES, help="the plant's engine: constant (Table 4.1's T_e) or map "
                                                           "(the 2-litre petrol engine; default: the files', else "
                                                           "constant on the two-speed and map on a gearbox file)")),
    "pedal": ("--pedal", dict(type=float, metavar="0..1", help="accelerator pedal, 0 = released: a coast shift "
                                                               "(default 1; below 1 needs the map engine)")),
    "grade": ("--grade", dict(type=float, metavar="PERCENT", help="road grade, uphill positive (default 0)")),
    "mass": ("--mass", dict(type=float, metavar="KG", help="vehicle mass with any tow load (default: the plant's "
                                                           "M_h, 1644 kg)")),
}


#: the options of a run of one shift (simulate, bench)
ONE_SHIFT_OPTIONS = ("sensors", "profile", "strategy", "quality", "estimator", "nn_weights", "fill_time_error",
                     "duration", "t_shift", "speed", "loop_time", "truth", "torque_sensor", "tip_in", "gearbox",
                     "shift", "engine", "pedal", "grade", "mass")
#: the options of a plant or TCU node: all of them, whichever side each concerns
NODE_OPTIONS = tuple(OPTIONS)


def add_setup_arguments(parser, fields):
    """--scenario, --calibration, --faults, the SecOC options and the options of the Scenario ``fields``."""
    g = parser.add_argument_group("run (scenario options override the scenario file)")
    g.add_argument("--scenario", metavar="TOML",
                   help="scenario file: tables [scenario], [plant], [sensors], [tcu], [faults], [secoc]")
    g.add_argument("--calibration", metavar="TOML", help="TCU calibration, table [tcu] (default: the shipped one)")
    g.add_argument("--faults", metavar="TOML", help="faults to inject: a file with a [faults] table "
                                                    "(e.g. examples/faults-drop5.toml)")
    add_secoc_arguments(g)
    for field in fields:
        flag, kwargs = OPTIONS[field]
        g.add_argument(flag, dest=field, **kwargs)


def add_secoc_arguments(group):
    """--secoc on|off and where the key is: --secoc-key FILE or --secoc-key-env NAME."""
    group.add_argument("--secoc", choices=("on", "off"),
                       help="AUTOSAR SecOC on the pressure commands and shift requests (default: off, or the "
                            "scenario's [secoc] table)")
    group.add_argument("--secoc-key", metavar="FILE", help="SecOC key: 32 hex digits (or 16 raw bytes) in FILE")
    group.add_argument("--secoc-key-env", metavar="NAME", help="SecOC key: 32 hex digits in environment variable NAME")


def setup_from_args(args):
    """The :class:`~.scenario.Setup` the parsed options describe; refused when no shift can complete in it
    (:func:`~.scenario.check_shift_fits`: a command run is there to shift)."""
    overrides = {field: getattr(args, field) for field in OPTIONS if hasattr(args, field)}
    kind, profile = overrides.pop("sensors", None), overrides.pop("profile", None)
    engine_mode = overrides.pop("engine", None)
    secoc = {"on": True, "off": False}.get(getattr(args, "secoc", None))
    setup = load_setup(args.scenario, calibration_file=args.calibration, sensor_kind=kind, profile=profile,
                       faults_file=getattr(args, "faults", None), secoc=secoc, engine_mode=engine_mode, **overrides)
    check_shift_fits(setup)
    return setup


def prepare_run(args, setup, log=None):
    """(SecOC key, :class:`~.scenario.RunFiles`) of a run of ``setup``: everything it reads -- the key, the NN
    weights, the replay sources, the adaptation file -- read and checked, and its ``log`` checked
    (:func:`check_log`), before the run opens any output.  The parameter files were read by
    :func:`setup_from_args`."""
    key = secoc_key(args, setup.secoc.enabled)
    files = setup.read_files()
    check_adaptation_args(args, setup)
    check_log(log, setup.secoc.enabled)
    return key, files


def secoc_key(args, enabled: bool):
    """The SecOC key the options name (None with SecOC off); a missing or bad key is one line, a key file open
    to others a warning line on stderr."""
    if not enabled:
        return None
    import sys
    from ...dbc.secoc import load_key
    command = getattr(args, "command", None) or "run"
    return load_key(getattr(args, "secoc_key", None), getattr(args, "secoc_key_env", None),
                    say=lambda text: print(f"shiftbench {command}: warning: {text}", file=sys.stderr, flush=True))


def check_log(path, secoc: bool):
    """Refuse, before anything runs, a log that cannot be written (:func:`.canbus.check_log_path`: its format,
    ``.gz`` of BLF or MF4, its folder) or cannot hold the CAN FD frames of SecOC (python-can's TRC writer
    has no FD)."""
    from ...errors import UsageError
    from .canbus import check_log_path
    if path is None:
        return
    check_log_path(path)
    if secoc and str(path).lower().removesuffix(".gz").endswith(".trc"):
        raise UsageError(f"{path}: a .trc log cannot hold the CAN FD frames SecOC sends (python-can's TRC writer "
                         f"has no CAN FD); use .blf, .asc, .log or .mf4")


def setup_argv(args, fields) -> list:
    """The options of ``args`` that another process needs for the same setup (those given only)."""
    out = []
    for name in ("scenario", "calibration", "faults", "secoc", "secoc_key", "secoc_key_env"):
        if getattr(args, name, None):
            out += [f"--{name.replace('_', '-')}", getattr(args, name)]
    for field in fields:
        value = getattr(args, field, None)
        if value is None:
            continue
        flag, kwargs = OPTIONS[field]
        if kwargs.get("action") == "store_false":
            out += [flag] if value is False else []
        elif kwargs.get("action") is argparse.BooleanOptionalAction:
            out += [flag if value else f"--no-{flag[2:]}"]
        else:
            out += [flag, str(value)]
    return out


def node_layers(setup, node: str, key, tap=None):
    """(wrap, secoc) of one node process: ``wrap(bus)`` puts the node's fault layer before a bus (one layer,
    kept across reconnects: its frames and cycles go on), ``secoc`` its SecOC layer (None with SecOC off)."""
    from ...dbc.secoc import SecOC
    from ...dbc.spec import contract
    from ..faults.layer import FaultBus, FaultLayer
    c = contract()
    layer = FaultLayer(setup.faults, node, c, setup.scenario.loop_time, tap=tap) if setup.faults else None
    secoc = SecOC(key, c, node, setup.secoc) if setup.secoc.enabled else None
    return (lambda bus: FaultBus(bus, layer)) if layer is not None else (lambda bus: bus), secoc


def add_bench_arguments(parser, bench_help: str):
    """The options of a run that can also go onto a bench of processes: ``--bench`` (``bench_help``), the
    bench's ``--mode``, priority, reconnect and ``--timeout`` in a group of their own, then the bus options."""
    from .canbus import add_bus_arguments
    from .noderun import add_priority_argument, add_reconnect_argument
    g = parser.add_argument_group("on a bench of processes")
    g.add_argument("--bench", action="store_true", help=bench_help)
    g.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="the bench's mode")
    add_priority_argument(g, "bench")
    add_reconnect_argument(g)
    g.add_argument("--timeout", type=float, help="wall seconds before the bench is abandoned "
                                                 "(default: 60 + twice the simulated time)")
    add_bus_arguments(parser)


def add_adaptation_argument(parser):
    parser.add_argument("--adaptation", metavar="FILE",
                        help="the TCU's adaptation memory: read at start (a corrupt or foreign file is refused and "
                             "the TCU starts from its calibration), written back on a clean stop; needs --adapt")


def check_adaptation_args(args, setup):
    """The ``--adaptation`` path (or None); a usage error without ``--adapt``, and for a file that could not be
    read or written back (:func:`~shiftbench.tcu.adaptation.check_memory_file`: before the run, not after it)."""
    from ...errors import UsageError
    from ...tcu.adaptation import check_memory_file
    path = getattr(args, "adaptation", None)
    if path is not None and not setup.scenario.adapt:
        raise UsageError(f"--adaptation {path} needs --adapt (without it the TCU runs on its calibration)")
    if path is not None:
        try:
            check_memory_file(path)
        except UsageError as exc:
            raise UsageError(f"--adaptation {exc}") from None
    return path


def adaptation_from_args(args, setup, loop_time, say=print):
    """The TCU's :class:`~shiftbench.tcu.adaptation.Adaptation` from ``--adapt`` and ``--adaptation FILE``.

    A refused file is said in one line (``say``); ``--adaptation`` without ``--adapt`` is a usage error.
    """
    from ...tcu.adaptation import Adaptation
    path = check_adaptation_args(args, setup)
    adaptation = Adaptation.from_file(setup.calibration, loop_time, setup.scenario.adapt, path, gearbox=setup.belief)
    if adaptation.note:
        say(f"tcu: {adaptation.note}")
    return adaptation
