"""The ``shiftbench`` command line: one module per subcommand in ``subcommands/``."""
import argparse
import importlib
import sys
from importlib.metadata import version

from .errors import UserError

SUBCOMMANDS = ("demo", "simulate", "bench", "plant", "tcu", "hub", "analyze", "plot", "figures", "export",
               "estimate", "nn_train", "plant_run", "busload", "mssc_design")


def build_parser():
    parser = argparse.ArgumentParser(
        prog="shiftbench",
        description="CAN-bus bench for clutch-to-clutch transmission shift control.",
    )
    parser.add_argument("--version", action="version", version=f"shiftbench {version('shiftbench')}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f".subcommands.{name}", __package__).add_subparser(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return args.func(args) or 0
    except UserError as exc:
        print(f"shiftbench {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"shiftbench {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:   # output piped into head & co.: stop quietly, as cat does
        sys.stderr.close()
        return 141


if __name__ == "__main__":
    sys.exit(main())
