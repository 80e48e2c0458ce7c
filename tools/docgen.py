"""The generated parts of ``docs/``: tables written from the DBC and the parameter dataclasses, so they cannot drift.

``python -m shiftbench.tools.docgen`` prints them; ``--docs DIR`` (a developer's step in a
checkout: ``--docs docs``) rewrites instead, from its heading on, the ``## Signals``
section of DIR/contract.md (:func:`signal_tables`) and the ``## Every parameter``
section of DIR/parameters.md (:func:`parameter_tables`); tests check both files of the
repository against these functions.
"""
from __future__ import annotations

import dataclasses
import pathlib

from ..dbc.spec import contract

__all__ = ["signal_tables", "parameter_tables", "SECTIONS"]

SIGNALS_HEADING = "## Signals"
PARAMETERS_HEADING = "## Every parameter"
_GROUPS = ("Control", "Status", "Truth", "Diagnostic")


def _timing(spec):
    if spec.cycle_time is not None:
        return f"every {spec.cycle_time * 1000:g} ms"
    if spec.min_interval is not None:
        return f"event, at most every {spec.min_interval * 1000:g} ms"
    if spec.send_type == "Sporadic":
        return "sporadic (diagnostic events)"
    return "once at the start of a run"


def _extras(spec):
    """What else the header line says: CAN FD, E2E, SecOC, and in which runs the message is on the bus."""
    out = ["CAN FD with bit-rate switch" if spec.brs else "CAN FD"] if spec.fd else []
    if spec.protected:
        out.append(f"E2E data ID 0x{spec.data_id:04X}")
    if spec.secoc is not None:
        out.append(f"SecOC data ID 0x{spec.secoc.data_id:04X} over {spec.secoc.authentic}")
    if spec.announcement is not None:
        out.append(f"SecOC session announcement, MAC data ID 0x{spec.announcement.data_id:04X}")
    if spec.on_bus != "Always":
        out.append("with --secoc on only" if spec.on_bus == "SecOCOn" else "with --secoc off only")
    if spec.sensor_kinds:
        out.append(f"sensor kind {' or '.join(spec.sensor_kinds)}")
    return "".join(f", {x}" for x in out)


def _rows(spec):
    by_start = sorted(spec.message.signals, key=lambda s: (s.start, s.multiplexer_ids or []))
    for s in by_start:
        name = s.name
        if s.multiplexer_ids:
            name += f" ({spec.multiplexer}={','.join(map(str, s.multiplexer_ids))})"
        lo, hi = spec.ranges[s.name]
        wraps = " (wraps)" if s.name in spec.wrap_bits else ""
        yield f"| {name} | {s.start}–{s.start + s.length - 1} | {s.scale:g} | {lo:g} .. {hi:g}{wraps} | {s.unit or ''} |"


def signal_tables(c=None) -> str:
    """The ``## Signals`` section: one table per message, grouped by MessageGroup, in frame-ID order."""
    c = c or contract()
    out = [SIGNALS_HEADING, ""]
    for group in _GROUPS:
        specs = sorted((s for s in c.messages if s.group == group), key=lambda s: s.frame_id)
        if not specs:
            continue
        out += [f"### {group} messages", ""]
        for spec in specs:
            out += [f"**0x{spec.frame_id:03X} {spec.name}** ({spec.sender} -> {', '.join(spec.receivers)}; "
                    f"{spec.length} bytes; {_timing(spec)}{_extras(spec)}) — {spec.message.comment}", "",
                    "| signal | bits | resolution | range | unit |", "|---|---|---|---|---|", *_rows(spec), ""]
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def _parameter_sets():
    """(owner, set) of every parameter set, in the order docs/parameters.md lists them."""
    from ..plant.openloop import OpenLoopSchedule
    from ..plant.engine import EngineParams
    from ..plant.params import PlantParams
    from ..plant.sensors import SensorParams
    from ..tcu.acceleration import EstimatorParams
    from ..tcu.calibration import Calibration
    from ..tcu.nn import NNConfig
    from ..dbc.secoc import SecOCParams
    from .faults.layer import Fault, FaultSettings
    from .running.drive import DriveParams
    from .running.scenario import Scenario
    return (("plant (truth)", PlantParams), ("plant (truth)", SensorParams),
            ("plant (the engine and its controller)", EngineParams), ("TCU", Calibration),
            ("TCU (estimator presets)", EstimatorParams), ("TCU (NN torque estimator)", NNConfig),
            ("bench (what runs)", Scenario), ("bench (a drive sweep's drives)", DriveParams),
            ("bench (faults injected)", FaultSettings),
            ("bench (one fault)", Fault), ("every node (SecOC)", SecOCParams),
            ("plant-run (open-loop commands)", OpenLoopSchedule))


def _default(value):
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return str(value).lower()
    return format(value, ".10g") if isinstance(value, float) else repr(value) if isinstance(value, str) else str(value)


def _cell(text):
    return str(text).replace("|", "\\|")


def _range(f):
    from ..params import kind_of, range_text
    kind = kind_of(f)
    if kind is dict:
        return "table of name = number"
    return "true or false" if kind is bool else "text" if kind is str else range_text(f)


def parameter_tables() -> str:
    """The ``## Every parameter`` section: one table per set (name, default, unit, range, meaning)."""
    out = [PARAMETERS_HEADING, ""]
    for owner, cls in _parameter_sets():
        where = cls.TOML_TABLE or getattr(cls, "TOML_SUBTABLE", None)
        table = f"TOML table `[{where}]`" if where else "set in code (no TOML table)"
        out += [f"### {cls.__name__} — owner: {owner}, {table}", "",
                "| parameter | default | unit | range | meaning |", "|---|---|---|---|---|"]
        for f in dataclasses.fields(cls):
            m = f.metadata
            out.append(f"| {f.name} | {_default(f.default)} | {_cell(m.get('unit') or '')} | {_cell(_range(f))} | "
                       f"{_cell(m.get('doc') or '')} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


#: docs file -> (heading, generator) of its generated section
SECTIONS = {"contract.md": (SIGNALS_HEADING, signal_tables), "parameters.md": (PARAMETERS_HEADING, parameter_tables)}


def main(argv=None):
    """Print the generated sections, or with ``--docs DIR`` write them into DIR's files (each checked first)."""
    import argparse
    parser = argparse.ArgumentParser(prog="python -m shiftbench.tools.docgen",
                                     description="The generated sections of docs/contract.md and docs/parameters.md.")
    parser.add_argument("--docs", metavar="DIR", help="write them into DIR/contract.md and DIR/parameters.md "
                                                      "(the repository's docs/) instead of printing them")
    args = parser.parse_args(argv)
    if args.docs is None:
        for _, generate in SECTIONS.values():
            print(generate(), end="")
        return
    pages = {}
    for name, (heading, _) in SECTIONS.items():   # every file read and checked before any is written
        path = pathlib.Path(args.docs) / name
        try:
            pages[path] = path.read_text(encoding="utf-8")
        except OSError as exc:
            parser.exit(2, f"{parser.prog}: error: {path}: {exc.strerror}\n")
        if heading not in pages[path]:
            parser.exit(2, f"{parser.prog}: error: {path}: no '{heading}' section to write into\n")
    for (path, text), (heading, generate) in zip(pages.items(), SECTIONS.values()):
        path.write_text(text.split(heading, 1)[0] + generate(), encoding="utf-8")
        print(f"{path}: '{heading}' written")


if __name__ == "__main__":
    main()
