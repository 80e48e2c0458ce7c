"""Worst-case bus load of the contract.

Frame time with worst-case bit stuffing for an 11-bit identifier and ``s``
data bytes (Davis, Burns, Bril, Lukkien 2007, "Controller Area Network (CAN)
schedulability analysis: refuted, revisited and revised", eq. (2)):
``34 + 8s + 13 + floor((34 + 8s - 1) / 4)`` bit times.  Cyclic messages count
once per ``GenMsgCycleTime``, event-driven ones once per ``GenMsgDelayTime``
(their fastest legal rate).
"""
from __future__ import annotations

from .spec import Contract, contract

__all__ = ["frame_bits", "message_loads", "bus_load", "once_per_run", "LOAD_LIMIT"]

#: the contract's budget for the default message set without truth frames
LOAD_LIMIT = 0.15


def frame_bits(data_bytes: int) -> int:
    """Worst-case length of a classic CAN data frame with an 11-bit ID, in bit times."""
    g = 34 + 8 * data_bytes
    return g + 13 + (g - 1) // 4


def message_loads(bitrate: float = 500_000, contract_: Contract | None = None):
    """Rows (name, group, dlc, period s, bits, load fraction) for every repeating message.

    The ``OnStart`` messages (sent once per run) are not a load; see :func:`once_per_run`.
    """
    c = contract_ or contract()
    rows = []
    for spec in c.messages:
        if spec.period is None:
            continue
        bits = frame_bits(spec.length)
        rows.append((spec.name, spec.group, spec.length, spec.period, bits, bits / spec.period / bitrate))
    return rows


def bus_load(bitrate: float = 500_000, include_truth: bool = False, contract_: Contract | None = None) -> float:
    """Worst-case bus load (fraction of ``bitrate``) of the contract, with or without truth frames."""
    return sum(load for _, group, _, _, _, load in message_loads(bitrate, contract_)
               if include_truth or group != "Truth")


def once_per_run(contract_: Contract | None = None):
    """Names of the messages sent once at the start of a run (``GenMsgSendType`` OnStart)."""
    c = contract_ or contract()
    return [spec.name for spec in c.messages if spec.period is None]
