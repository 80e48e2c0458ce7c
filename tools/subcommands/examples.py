"""shiftbench examples: the example files shipped with shiftbench, listed or copied into a folder.

Without names, lists every example (scenario files, sweep SPECs, fault tables)
with what it is and the commands that use it; with names (or --all) copies them
into --to (default: the current folder), so the README's recipes run from an
installed package: shiftbench examples --all --to examples.  A file that is
already there and differs is left alone unless --force.
"""
from __future__ import annotations


def add_arguments(p):
    p.add_argument("names", nargs="*", metavar="NAME", help="examples to copy (e.g. drift.toml, or drift)")
    p.add_argument("--all", action="store_true", help="copy every example")
    p.add_argument("--to", default=".", metavar="DIR", help="folder to copy into (default: the current one)")
    p.add_argument("--force", action="store_true", help="replace a file of the same name that differs")


def run(args):
    from ..running.examples import copy_examples, examples
    if not args.names and not args.all:
        for example in examples().values():
            print(f"{example.name}: {example.summary}")
            for command in example.commands:
                print(f"    {command}")
        print("copy them with: shiftbench examples --all --to examples (or NAME ... --to DIR)")
        return 0
    for target, what in copy_examples(None if args.all else args.names, args.to, args.force):
        print(f"examples: {target} {what}")
    return 0
