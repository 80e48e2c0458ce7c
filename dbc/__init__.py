"""The communication contract shared by the plant, the TCU and the tools.

``shiftbench.dbc`` (package data) is the one definition of every frame; this
package loads it once and gives the nodes typed helpers for it:

* :func:`contract` -- the loaded :class:`Contract` (messages by name / ID, their
  cycle times, groups, E2E data IDs, the loop time);
* :class:`Sender` -- ``encode(name, signals) -> can.Message`` with E2E protection;
* :class:`Receiver` -- ``receive(msg) -> Frame | None`` with the E2E Profile 1
  check, deadline monitor and reject counters; never raises;
* :func:`counter_delta`, :class:`Unwrapper`, :func:`unwrap` -- wrapping counters;
* :func:`group_loads`, :func:`frame_bits` -- worst-case bus load;
* :mod:`.enums` -- the value tables as enums (cheap: no DBC parsing).

Names are loaded on first use, so importing the package (or :mod:`.enums`,
:mod:`.counters`) does not load cantools or python-can.
"""
from .. import lazy_attributes
from importlib import resources as _resources

#: The installed ``shiftbench.dbc`` (for external tools: ``cantools monitor "$(python -c
#: 'import shiftbench.dbc as d; print(d.DBC_PATH)')"``).
DBC_PATH = _resources.files(__name__) / "shiftbench.dbc"

_WHERE = {
    "contract": "spec", "Contract": "spec", "MessageSpec": "spec",
    "Sender": "codec", "Receiver": "codec", "Frame": "codec",
    "E2EStatus": "e2e", "P01Checker": "e2e",
    "counter_delta": "counters", "Unwrapper": "counters", "unwrap": "counters",
    "group_loads": "busload", "frame_bits": "busload", "message_loads": "busload", "LOAD_LIMIT": "busload",
    "ShiftPhase": "enums", "FaultFlag": "enums", "QualityKind": "enums", "RejectReason": "enums",
}

__all__ = ["DBC_PATH", *_WHERE]


__getattr__ = lazy_attributes(__name__, _WHERE)
