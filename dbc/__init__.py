"""The communication contract shared by the plant, the TCU and the tools.

``shiftbench.dbc`` (package data) is the one definition of every frame; this
package loads it once and gives the nodes typed helpers for it:

* :func:`contract` -- the loaded :class:`Contract` (messages by name / ID, their
  cycle times, groups, E2E data IDs);
* :class:`Sender` -- ``encode(name, signals) -> can.Message`` with E2E protection;
* :class:`Receiver` -- ``receive(msg) -> Frame | None`` with the E2E Profile 1
  check, deadline monitor and reject counters; never raises;
* :func:`counter_delta`, :class:`Unwrapper`, :func:`unwrap` -- wrapping counters;
* :func:`bus_load`, :func:`frame_bits` -- worst-case bus load.
"""
from importlib import resources as _resources

from .busload import LOAD_LIMIT, bus_load, frame_bits, message_loads
from .codec import Frame, Receiver, RejectReason, Sender
from .contract import Contract, ContractError, FaultFlag, MessageSpec, QualityKind, contract
from .counters import Unwrapper, counter_delta, unwrap
from .e2e import E2EStatus, P01Checker

#: The installed ``shiftbench.dbc`` (for external tools: ``cantools monitor "$(python -c
#: 'import shiftbench.dbc as d; print(d.DBC_PATH)')"``).
DBC_PATH = _resources.files(__name__) / "shiftbench.dbc"

__all__ = [
    "DBC_PATH",
    "contract", "Contract", "ContractError", "MessageSpec", "FaultFlag", "QualityKind",
    "Sender", "Receiver", "Frame", "RejectReason", "E2EStatus", "P01Checker",
    "counter_delta", "Unwrapper", "unwrap",
    "bus_load", "frame_bits", "message_loads", "LOAD_LIMIT",
]
