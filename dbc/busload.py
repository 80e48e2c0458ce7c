"""Worst-case bus load of the contract.

Frame time with worst-case bit stuffing for an 11-bit identifier and ``s``
data bytes (Davis, Burns, Bril, Lukkien 2007, "Controller Area Network (CAN)
schedulability analysis: refuted, revisited and revised", eq. (2)):
``34 + 8s + 13 + floor((34 + 8s - 1) / 4)`` bit times.  Cyclic messages count
once per ``GenMsgCycleTime``, event-driven ones once per ``GenMsgDelayTime``
(their fastest legal rate).

The budget (docs/contract.md): the *control set* -- the frames the closed loop
needs, ``MessageGroup`` Control: the plant's sensor frames of one sensor kind,
the TCU's command, the bench's shift request -- stays within
:data:`LOAD_LIMIT` of the bus for every sensor kind.  TCU status, truth and
diagnostic (provenance) frames are reported apart; truth belongs on its own
channel on a real bus.
"""
from __future__ import annotations

from .spec import Contract, contract

__all__ = ["frame_bits", "message_loads", "group_loads", "once_per_run", "LOAD_LIMIT", "GROUPS"]

#: the contract's budget for the control set of every sensor kind
LOAD_LIMIT = 0.20
GROUPS = ("Control", "Status", "Truth")


def frame_bits(data_bytes: int) -> int:
    """Worst-case length of a classic CAN data frame with an 11-bit ID, in bit times."""
    g = 34 + 8 * data_bytes
    return g + 13 + (g - 1) // 4


def message_loads(bitrate: float = 500_000, contract_: Contract | None = None, kind: str | None = None):
    """Rows (name, group, dlc, period s, bits, load fraction) for every repeating message.

    ``kind``: only the messages a bench of that sensor kind sends (all messages when None).
    The ``OnStart`` messages (sent once per run) are not a load; see :func:`once_per_run`.
    """
    c = contract_ or contract()
    rows = []
    for spec in c.messages:
        if spec.period is None or (kind is not None and spec.sensor_kinds and kind not in spec.sensor_kinds):
            continue
        bits = frame_bits(spec.length)
        rows.append((spec.name, spec.group, spec.length, spec.period, bits, bits / spec.period / bitrate))
    return rows


def group_loads(kind: str, bitrate: float = 500_000, contract_: Contract | None = None) -> dict:
    """Worst-case load (fraction of ``bitrate``) per message group of a bench with sensor kind ``kind``.

    Keys :data:`GROUPS`: ``Control`` is the control set the budget :data:`LOAD_LIMIT` applies to.
    """
    c = contract_ or contract()
    c.control_set(kind)   # an unknown kind is a ContractError
    loads = dict.fromkeys(GROUPS, 0.0)
    for _, group, _, _, _, load in message_loads(bitrate, c, kind):
        loads[group] += load
    return loads


def once_per_run(contract_: Contract | None = None):
    """Names of the messages sent once at the start of a run (``GenMsgSendType`` OnStart)."""
    c = contract_ or contract()
    return [spec.name for spec in c.messages if spec.period is None]
