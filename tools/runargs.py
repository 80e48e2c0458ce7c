"""The command-line options that make a :class:`~.scenario.Setup`, shared by simulate, bench, plant and tcu.

Every option is a :class:`~.scenario.Scenario` field (or the scenario and
calibration files), but ``--sensors``, which sets the sensor kind of the plant
(``SensorParams.kind``) and of the TCU (``Calibration.sensor_kind``) alike; an
option not given leaves the scenario file's value or the default.  ``bench``
hands the options it got to its plant and TCU children
(:func:`setup_argv`), and each loads the same :class:`Setup` with
:func:`setup_from_args`, so the three processes agree on every parameter.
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
    """--scenario, --calibration and the options of the Scenario ``fields``."""
    g = parser.add_argument_group("run (scenario options override the scenario file)")
    g.add_argument("--scenario", metavar="TOML", help="scenario file: tables [scenario], [plant], [sensors], [tcu]")
    g.add_argument("--calibration", metavar="TOML", help="TCU calibration, table [tcu] (default: the shipped one)")
    for field in fields:
        flag, kwargs = OPTIONS[field]
        g.add_argument(flag, dest=field, **kwargs)


def setup_from_args(args):
    """The :class:`~.scenario.Setup` the parsed options describe."""
    overrides = {field: getattr(args, field) for field in OPTIONS if hasattr(args, field)}
    kind = overrides.pop("sensors", None)
    return load_setup(args.scenario, calibration_file=args.calibration, sensor_kind=kind, **overrides)


def setup_argv(args, fields) -> list:
    """The options of ``args`` that another process needs for the same setup (those given only)."""
    out = []
    for name in ("scenario", "calibration"):
        if getattr(args, name, None):
            out += [f"--{name}", getattr(args, name)]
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
