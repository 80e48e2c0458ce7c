"""The command-line options that make a :class:`~.scenario.Setup`, shared by simulate, bench, plant and tcu.

Every option is a :class:`~.scenario.Scenario` field (or the scenario,
calibration and fault files, SecOC on or off), but ``--sensors``, which sets the
sensor kind of the plant (``SensorParams.kind``) and of the TCU
(``Calibration.sensor_kind``) alike; an option not given leaves the scenario
file's value or the default.  ``bench`` hands the options it got to its plant
and TCU children (:func:`setup_argv`), and each loads the same :class:`Setup`
with :func:`setup_from_args`, so the three processes agree on every parameter.
The SecOC key is named on the command line only (a file or an environment
variable, :func:`secoc_key`), never in a scenario file.
"""
from __future__ import annotations

import argparse

from ..dbc.enums import DEFAULT_SENSOR_KIND, SENSOR_KINDS
from ..tcu.quality import QUALITIES, QUALITY_SOURCES
from ..tcu.strategies import STRATEGIES
from .scenario import Scenario, load_setup

__all__ = ["add_setup_arguments", "setup_from_args", "setup_argv", "add_adaptation_argument", "adaptation_from_args",
           "check_adaptation_args"]

_SOURCES = "; ".join(f"{q}: {', '.join(names)}" for q, names in QUALITY_SOURCES.items())
_DEFAULTS = Scenario()

#: Scenario field (or "sensors") -> (flag, argparse keywords)
OPTIONS = {
    "sensors": ("--sensors", dict(choices=SENSOR_KINDS, help="speed-sensor kind of plant and TCU alike "
                                                             f"(default: the files' or {DEFAULT_SENSOR_KIND})")),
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
}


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
    """The :class:`~.scenario.Setup` the parsed options describe."""
    overrides = {field: getattr(args, field) for field in OPTIONS if hasattr(args, field)}
    kind = overrides.pop("sensors", None)
    secoc = {"on": True, "off": False}.get(getattr(args, "secoc", None))
    return load_setup(args.scenario, calibration_file=args.calibration, sensor_kind=kind,
                      faults_file=getattr(args, "faults", None), secoc=secoc, **overrides)


def secoc_key(args, enabled: bool):
    """The SecOC key the options name (None with SecOC off); a missing or bad key is one line."""
    if not enabled:
        return None
    from ..dbc.secoc import load_key
    return load_key(getattr(args, "secoc_key", None), getattr(args, "secoc_key_env", None))


def check_log_format(path, secoc: bool):
    """Refuse a log format that cannot hold the CAN FD frames of SecOC (python-can's TRC writer has no FD)."""
    from ..errors import UsageError
    if secoc and path is not None and str(path).lower().removesuffix(".gz").endswith(".trc"):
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
    from ..dbc.secoc import SecOC
    from ..dbc.spec import contract
    from .faults import FaultBus, FaultLayer
    c = contract()
    layer = FaultLayer(setup.faults, node, c, setup.scenario.loop_time, tap=tap) if setup.faults else None
    secoc = SecOC(key, c, node, setup.secoc) if setup.secoc.enabled else None
    return (lambda bus: FaultBus(bus, layer)) if layer is not None else (lambda bus: bus), secoc


def add_adaptation_argument(parser):
    parser.add_argument("--adaptation", metavar="FILE",
                        help="the TCU's adaptation memory: read at start (a corrupt or foreign file is refused and "
                             "the TCU starts from its calibration), written back on a clean stop; needs --adapt")


def check_adaptation_args(args, setup):
    """The ``--adaptation`` path (or None); a usage error without ``--adapt``."""
    from ..errors import UsageError
    path = getattr(args, "adaptation", None)
    if path is not None and not setup.scenario.adapt:
        raise UsageError(f"--adaptation {path} needs --adapt (without it the TCU runs on its calibration)")
    return path


def adaptation_from_args(args, setup, loop_time, say=print):
    """The TCU's :class:`~shiftbench.tcu.adaptation.Adaptation` from ``--adapt`` and ``--adaptation FILE``.

    A refused file is said in one line (``say``); ``--adaptation`` without ``--adapt`` is a usage error.
    """
    from ..tcu.adaptation import Adaptation
    path = check_adaptation_args(args, setup)
    adaptation = Adaptation.from_file(setup.calibration, loop_time, setup.scenario.adapt, path)
    if adaptation.note:
        say(f"tcu: {adaptation.note}")
    return adaptation
