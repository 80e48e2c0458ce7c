"""AUTOSAR E2E Profile 1 (variant 1A) for classic CAN frames.

Layout: CRC8 in byte 0, alive counter 0..14 in the low nibble of byte 1,
data-ID mode BOTH (both bytes of the 16-bit data ID enter the CRC).  The CRC
itself is computed by the maintained ``autosar-e2e`` package; this module adds
the sender counter and the receiver state machine of ``E2E_P01Check``
(AUTOSAR SWS E2E Library, R4.0 Profile 1: LastValidCounter, MaxDeltaCounter,
WaitForFirstData, NewDataAvailable, LostData).
"""
from __future__ import annotations

import enum

from e2e.p01 import e2e_p01_check, e2e_p01_protect

__all__ = ["E2EStatus", "COUNTER_MODULO", "protect", "crc_ok", "P01Checker"]

COUNTER_MODULO = 15      # Profile 1 counters run 0..14 (15 is never sent)
_MAX_COUNTER = COUNTER_MODULO - 1


class E2EStatus(enum.IntEnum):
    """E2E_P01ReceiverStatusType (AUTOSAR R4.0 codes)."""

    OK = 0x00
    NONEWDATA = 0x01
    WRONGCRC = 0x02
    INITIAL = 0x04
    REPEATED = 0x08
    OKSOMELOST = 0x20
    WRONGSEQUENCE = 0x40


#: statuses whose data a receiver may use
ACCEPTED = frozenset({E2EStatus.OK, E2EStatus.OKSOMELOST, E2EStatus.INITIAL})


def protect(data: bytearray, data_id: int, counter: int) -> None:
    """Write ``counter`` (0..14) into the low nibble of byte 1 and the CRC into byte 0, in place."""
    data[1] = (data[1] & 0xF0) | (counter % COUNTER_MODULO)
    e2e_p01_protect(data, data_id, increment_counter=False)   # data-ID mode BOTH: the package's default


def crc_ok(data, data_id: int) -> bool:
    """True if byte 0 is the Profile 1 CRC of ``data`` for ``data_id`` (``data`` is not modified)."""
    # data-ID mode BOTH is the package's default: left implicit, the call takes half the time (no keyword parsing)
    return e2e_p01_check(bytearray(data), data_id)


class P01Checker:
    """Receiver state of one protected message, updated by :meth:`check` as ``E2E_P01Check`` does.

    ``max_delta_counter_init`` is the largest counter jump accepted right after a
    valid frame; every check call (also one without new data) lets the allowed
    jump grow by one, up to 14, so frames lost over several cycles are reported
    as OKSOMELOST, not WRONGSEQUENCE.
    """

    __slots__ = ("data_id", "max_delta_counter_init", "last_valid_counter", "max_delta_counter",
                 "wait_for_first_data", "lost_data", "status")

    def __init__(self, data_id: int, max_delta_counter_init: int = 1):
        if not 1 <= max_delta_counter_init <= _MAX_COUNTER:
            raise ValueError(f"MaxDeltaCounterInit = {max_delta_counter_init} must be within 1..{_MAX_COUNTER}")
        self.data_id = data_id
        self.max_delta_counter_init = max_delta_counter_init
        self.last_valid_counter = 0
        self.max_delta_counter = max_delta_counter_init
        self.wait_for_first_data = True
        self.lost_data = 0
        self.status = E2EStatus.NONEWDATA

    def check(self, data=None) -> E2EStatus:
        """Check one received frame (``None``: no new data this cycle) and return the new status."""
        if self.max_delta_counter < _MAX_COUNTER:
            self.max_delta_counter += 1
        if data is None:
            self.status = E2EStatus.NONEWDATA
            return self.status
        if len(data) < 2 or not crc_ok(data, self.data_id):
            self.status = E2EStatus.WRONGCRC
            return self.status
        received = data[1] & 0x0F
        if received > _MAX_COUNTER:
            # a correctly protected but impossible counter (15): a sequence error, never data
            self.status = E2EStatus.WRONGSEQUENCE
            return self.status
        if self.wait_for_first_data:
            self.wait_for_first_data = False
            self.max_delta_counter = self.max_delta_counter_init
            self.last_valid_counter = received
            self.status = E2EStatus.INITIAL
            return self.status
        delta = (received - self.last_valid_counter) % COUNTER_MODULO
        if delta == 0:
            self.status = E2EStatus.REPEATED
        elif delta <= self.max_delta_counter:   # >= 2 here, so delta 1 always passes
            self.max_delta_counter = self.max_delta_counter_init
            self.last_valid_counter = received
            self.lost_data = delta - 1
            self.status = E2EStatus.OK if delta == 1 else E2EStatus.OKSOMELOST
        else:
            self.status = E2EStatus.WRONGSEQUENCE
        return self.status
