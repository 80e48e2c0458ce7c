"""The example files shipped in the package ``shiftbench.examples``: what each is, and copies of them.

An example is a TOML file (a scenario, a sweep SPEC, a faults table) whose first
comment line says what it is and whose comment lines that start with
``shiftbench`` are the commands that use it, written for a copy in ``./examples``
(``shiftbench examples --all --to examples``), so the README's recipes run the
same from an installed package and from a clone.
"""
from __future__ import annotations

import dataclasses
import pathlib
from importlib import resources

from ...errors import UsageError

__all__ = ["Example", "examples", "copy_examples"]


@dataclasses.dataclass(frozen=True)
class Example:
    name: str               # file name, e.g. drift.toml
    text: str               # the file
    summary: str            # its first comment line
    commands: tuple         # its comment lines that are shiftbench commands


def examples() -> dict:
    """{name: :class:`Example`} of every shipped example, by name."""
    found = {}
    for entry in sorted(resources.files("shiftbench.examples").iterdir(), key=lambda e: e.name):
        if not entry.name.endswith(".toml"):
            continue
        text = entry.read_text(encoding="utf-8")
        comments = [line.lstrip("#").strip() for line in text.splitlines() if line.startswith("#")]
        found[entry.name] = Example(entry.name, text, comments[0] if comments else "",
                                    tuple(c for c in comments if c.startswith("shiftbench ")))
    return found


def _named(names, shipped):
    """The examples ``names`` (with or without .toml) of ``shipped``; an unknown name is a UsageError."""
    out = []
    for name in names:
        key = name if name.endswith(".toml") else f"{name}.toml"
        if key not in shipped:
            raise UsageError(f"no example {name!r}: the examples are {', '.join(shipped)} "
                             f"(shiftbench examples lists them)")
        out.append(shipped[key])
    return list(dict.fromkeys(out))


def copy_examples(names, folder, force: bool = False) -> list:
    """Copy the examples ``names`` (None: all) into ``folder`` (made if missing); [(target, what happened)].

    A file of the same name that differs is replaced only with ``force``; without it nothing is
    written (every target is checked first).  What happened: "copied", "unchanged" (the same file is
    there) or "replaced".
    """
    shipped = examples()
    chosen = list(shipped.values()) if names is None else _named(names, shipped)
    folder = pathlib.Path(folder)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"{folder}: not a folder")
    plan = []
    for example in chosen:
        target = folder / example.name
        if not target.exists():
            plan.append((example, target, "copied"))
        elif not target.is_file():
            raise UsageError(f"{target}: exists and is not a file")
        elif target.read_bytes() == example.text.encode("utf-8"):
            plan.append((example, target, "unchanged"))
        elif force:
            plan.append((example, target, "replaced"))
        else:
            raise UsageError(f"{target} exists and differs from the shipped {example.name}: nothing copied "
                             f"(--force replaces it)")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for example, target, what in plan:
            if what != "unchanged":
                target.write_text(example.text, encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"cannot write into {folder}: {exc.strerror}") from None
    return [(target, what) for _, target, what in plan]
