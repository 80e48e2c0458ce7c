"""Worst-case bus load of the contract.

Frame time with worst-case bit stuffing for an 11-bit identifier and ``s``
data bytes (Davis, Burns, Bril, Lukkien 2007, "Controller Area Network (CAN)
schedulability analysis: refuted, revisited and revised", eq. (2)):
``34 + 8s + 13 + floor((34 + 8s - 1) / 4)`` bit times.  Cyclic messages count
once per ``GenMsgCycleTime``, event-driven ones once per ``GenMsgDelayTime``
(their fastest legal rate).

CAN FD frames (the SecOC-secured commands, :func:`fd_frame_bits`) are counted
from the frame format of ISO 11898-1:2015: the arbitration phase and the tail at
the nominal bit rate, the data phase (ESI, DLC, data, stuff count, CRC) at the
contract's data bit rate when the frame switches bit rate.  A run sends either
the classic commands (SecOC off) or their secured FD frames and the session
frames (SecOC on): ``secoc`` chooses the set (attribute ``SecOCOnBus``).

The budget (docs/contract.md): the *control set* -- the frames the closed loop
needs, ``MessageGroup`` Control: the plant's sensor frames of one sensor kind,
the TCU's command, the bench's shift request -- stays within
:data:`LOAD_LIMIT` of the bus for every sensor kind.  TCU status, truth and
diagnostic (provenance) frames are reported apart; truth belongs on its own
channel on a real bus.
"""
from __future__ import annotations

from .spec import Contract, contract

__all__ = ["frame_bits", "fd_frame_bits", "spec_bits", "message_loads", "group_loads", "once_per_run", "LOAD_LIMIT",
           "GROUPS"]

#: the contract's budget for the control set of every sensor kind
LOAD_LIMIT = 0.20
GROUPS = ("Control", "Status", "Truth")


def frame_bits(data_bytes: int) -> int:
    """Worst-case length of a classic CAN data frame with an 11-bit ID, in bit times."""
    g = 34 + 8 * data_bytes
    return g + 13 + (g - 1) // 4


def fd_frame_bits(data_bytes: int, data_ratio: float = 1.0) -> float:
    """Worst-case length of a CAN FD data frame with an 11-bit ID, in nominal bit times.

    Dynamically stuffed: SOF, ID, RRS, IDE, FDF, res, BRS (17 bits, nominal rate) and ESI,
    DLC, data (5 + 8s bits, data phase), at most floor((17 + 5 + 8s - 1)/4) stuff bits, of
    which floor((17 - 1)/4) = 4 fall in the nominal phase at worst.  Then the stuff count
    (4 bits) and the CRC (17 bits up to 16 data bytes, else 21) with their fixed stuff bits
    (one before the stuff count and after every 4 bits: ceil((4 + CRC)/4)), at the data rate;
    CRC delimiter, ACK, ACK delimiter, EOF and intermission (13 bits) at the nominal rate.
    ``data_ratio`` is nominal / data bit rate (1 without bit-rate switch).
    """
    crc = 17 if data_bytes <= 16 else 21
    stuff = (17 + 5 + 8 * data_bytes - 1) // 4
    nominal = 17 + 4 + 13
    data = 5 + 8 * data_bytes + (stuff - 4) + 4 + crc + -(-(4 + crc) // 4)
    return nominal + data * data_ratio


def spec_bits(spec, bitrate: float = 500_000, contract_: Contract | None = None) -> float:
    """Worst-case frame length of one message in nominal bit times (classic or CAN FD)."""
    if not spec.fd:
        return frame_bits(spec.length)
    c = contract_ or contract()
    return fd_frame_bits(spec.length, bitrate / c.data_bitrate if spec.brs else 1.0)


def message_loads(bitrate: float = 500_000, contract_: Contract | None = None, kind: str | None = None,
                  secoc: bool = False):
    """Rows (name, group, dlc, period s, bits, load fraction) for every repeating message of a run.

    ``kind``: only the messages a bench of that sensor kind sends (all messages when None);
    ``secoc``: the messages of a run with SecOC on (else off).  The ``OnStart`` messages (sent
    once per run) and the sporadic diagnostic ones are not a load; see :func:`once_per_run`.
    """
    c = contract_ or contract()
    rows = []
    for spec in c.messages:
        if spec.period is None or not spec.on_bus_with(secoc) or \
                (kind is not None and spec.sensor_kinds and kind not in spec.sensor_kinds):
            continue
        bits = spec_bits(spec, bitrate, c)
        rows.append((spec.name, spec.group, spec.length, spec.period, bits, bits / spec.period / bitrate))
    return rows


def group_loads(kind: str, bitrate: float = 500_000, contract_: Contract | None = None, secoc: bool = False) -> dict:
    """Worst-case load (fraction of ``bitrate``) per message group of a bench with sensor kind ``kind``.

    Keys :data:`GROUPS`: ``Control`` is the control set the budget :data:`LOAD_LIMIT` applies to;
    ``secoc``: a run with SecOC on (the secured CAN FD commands and the session values) or off.
    """
    c = contract_ or contract()
    c.control_set(kind)   # an unknown kind is a ContractError
    loads = dict.fromkeys(GROUPS, 0.0)
    for _, group, _, _, _, load in message_loads(bitrate, c, kind, secoc):
        loads[group] += load
    return loads


def once_per_run(contract_: Contract | None = None):
    """Names of the messages sent once at the start of a run (``GenMsgSendType`` OnStart)."""
    c = contract_ or contract()
    return [spec.name for spec in c.messages if spec.send_type == "OnStart"]
