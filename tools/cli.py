"""The ``shiftbench`` command line: one module per subcommand in ``subcommands/``.

Each subcommand module has ``add_arguments(parser)`` and ``run(args)`` (its
docstring is the command's description) and is imported only when that
command runs, so ``shiftbench --version`` and ``--help`` load neither python-can
nor matplotlib, numba or the plant.  This is the one place that turns the
errors of :mod:`shiftbench.errors` into a line on stderr and an exit code.
"""
import argparse
import importlib
import sys

from ..errors import Infeasible, PeerLost, ShiftbenchError

#: command -> (module in subcommands/, one-line help), in the order ``--help`` lists them
COMMANDS = {
    "demo": ("demo", "3 strategies x 3 fill cases: CAN logs, metrics table and key figures"),
    "examples": ("examples", "list the shipped example files (scenarios, sweep SPECs, faults) or copy them"),
    "simulate": ("simulate", "plant + TCU in one process over the virtual bus (lockstep), log + metrics"),
    "bench": ("bench", "hub + plant + TCU as processes, logged, with a shift request"),
    "series": ("series", "N upshifts in one CAN session with test-cell resets; the TCU adapts its fill time"),
    "matrix": ("matrix", "every single-step shift x pedal x fill-time error x strategy: table and figures"),
    "drive": ("drive", "a drive cycle in lockstep: driver, schedule, every shift type; trace, shifts, fuel report"),
    "plant": ("plant", "run the plant node on a CAN bus"),
    "tcu": ("tcu", "run the TCU node on a CAN bus"),
    "request": ("request", "send a shift request to a running TCU"),
    "diag": ("diag", "UDS tester (udsoncan over ISO-TP): identifiers, fault memory, routines of a TCU"),
    "intrude": ("intrude", "a third sender forging and replaying frames (--faults: forge, replay)"),
    "replay": ("replay", "send a CAN log onto a bus at its recorded timing; --against: a TCU's regression test"),
    "monitor": ("monitor", "live view of a bus: gear, phase, speeds, pressures, message rates, E2E, fault memory"),
    "hub": ("hub", "loopback CAN hub for processes without SocketCAN (python-can-remote)"),
    "analyze": ("analyze", "shifts, shift-quality metrics, provenance and health of CAN logs"),
    "plot": ("plot", "PNG of chosen signals or of one thesis-style figure of a CAN log"),
    "figures": ("figures", "regenerate the thesis figures from simulated CAN logs (+ index.md)"),
    "reproduce": ("reproduce", "the thesis's closed-loop claims over CAN per sensor kind: logs, figures, report.md"),
    "export": ("export", "decoded signals of a CAN log to mf4, csv or parquet"),
    "estimate": ("estimate", "run an acceleration-estimation example (5.1, 5.2, 5.3)"),
    "nn-train": ("nn_train", "train the NN torque estimator from test-shift logs"),
    "plant-run": ("plant_run", "open-loop 1-2 upshift of the plant model alone, truth to CSV"),
    "sweep": ("sweep", "many closed-loop shifts over parameter distributions, on Dask (Parquet/CSV results)"),
    "sweep-report": ("sweep_report", "figures and report.md of a sweep's results"),
    "busload": ("busload", "worst-case bus load per message and in total, with and without truth frames"),
    "mssc-design": ("mssc_design", "discrete MSSC design: boundary layers delta_i and gain ranges k_i (B.3-B.9)"),
}

#: exit code per error class (the first match wins); every other ShiftbenchError exits 2
EXIT_CODES = ((PeerLost, 3), (Infeasible, 1), (ShiftbenchError, 2))


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors in one line (the full usage is one --help away)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Version(argparse.Action):
    """--version, reading the installed metadata only when asked."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, help="show the version and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        from importlib.metadata import version
        print(f"shiftbench {version('shiftbench')}")
        parser.exit()


def _command_in(argv):
    """The subcommand named in ``argv`` (the first word that is not an option), or None."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(command=None, every=False):
    """The parser; only ``command``'s module is imported and given its arguments (the rest are listed).

    ``every``: every subcommand gets its arguments (the CLI reference of the documentation).
    """
    parser = _Parser(prog="shiftbench", description="CAN-bus bench for clutch-to-clutch transmission shift control.")
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        if name != command and not every:
            sub.add_parser(name, help=help_text, add_help=False)
            continue
        module = importlib.import_module(f".subcommands.{module_name}", __package__)
        doc = (module.__doc__ or "").strip().split("\n\n")
        p = sub.add_parser(name, help=help_text, description=" ".join(doc[1].split()) if len(doc) > 1 else help_text)
        module.add_arguments(p)
        p.set_defaults(func=module.run)
    return parser


def reference_parser():
    """Every subcommand with its arguments, for sphinx-argparse (docs/cli.md)."""
    return build_parser(every=True)


def exit_code(error: ShiftbenchError) -> int:
    return next(code for cls, code in EXIT_CODES if isinstance(error, cls))


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    command = _command_in(argv)
    parser = build_parser(command if command in COMMANDS else None)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return args.func(args) or 0
    except ShiftbenchError as exc:
        print(f"shiftbench {args.command}: error: {exc}", file=sys.stderr)
        return exit_code(exc)
    except KeyboardInterrupt:
        print(f"shiftbench {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:   # output piped into head & co.: stop quietly, as cat does
        sys.stderr.close()
        return 141


if __name__ == "__main__":
    from .running.children import die_with_parent
    die_with_parent()   # a bench's child: never outlive the bench
    sys.exit(main())
