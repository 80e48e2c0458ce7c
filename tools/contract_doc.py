"""The signal tables of ``docs/contract.md``, generated from the DBC so that the document cannot drift.

``python -m shiftbench.tools.contract_doc docs/contract.md`` rewrites everything
from the ``## Signals`` heading on; a test checks the file against
:func:`signal_tables`.
"""
from __future__ import annotations

import sys

from ..dbc.spec import contract

__all__ = ["signal_tables", "SIGNALS_HEADING"]

SIGNALS_HEADING = "## Signals"
_GROUPS = ("Control", "Status", "Truth", "Diagnostic")


def _timing(spec):
    if spec.cycle_time is not None:
        return f"every {spec.cycle_time * 1000:g} ms"
    if spec.min_interval is not None:
        return f"event, at most every {spec.min_interval * 1000:g} ms"
    return "once at the start of a run"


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
            e2e = f", E2E data ID 0x{spec.data_id:04X}" if spec.protected else ""
            out += [f"**0x{spec.frame_id:03X} {spec.name}** ({spec.sender} -> {', '.join(spec.receivers)}; "
                    f"{spec.length} bytes; {_timing(spec)}{e2e}) — {spec.message.comment}", "",
                    "| signal | bits | resolution | range | unit |", "|---|---|---|---|---|", *_rows(spec), ""]
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def main(path):
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    head = text.split(SIGNALS_HEADING, 1)[0]
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(head + signal_tables())


if __name__ == "__main__":
    main(sys.argv[1])
