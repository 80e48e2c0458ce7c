"""Wrapping counters on the bus (cycle counters, sample indices, pulse counters).

One implementation shared by the TCU (pulse counts, cycle echo) and the tools
(rebuilding time from a log).
"""
from __future__ import annotations

import numpy as np

__all__ = ["counter_delta", "Unwrapper", "unwrap"]


def counter_delta(new: int, old: int, bits: int = 16) -> int:
    """Shortest signed difference ``new - old`` of two ``bits``-wide counters, in [-2^(bits-1), 2^(bits-1))."""
    half = 1 << (bits - 1)
    return ((int(new) - int(old) + half) % (1 << bits)) - half


class Unwrapper:
    """Turns successive raw counter values into an unwrapped count.

    The first value is taken as is; each later one adds its :func:`counter_delta`
    to the previous, so steps up to half the counter range in either direction
    are followed correctly.
    """

    __slots__ = ("bits", "value", "raw")

    def __init__(self, bits: int = 16):
        self.bits = bits
        self.value = None
        self.raw = None

    def update(self, raw: int) -> int:
        if self.value is None:
            self.value = int(raw)
        else:
            self.value += counter_delta(raw, self.raw, self.bits)
        self.raw = int(raw)
        return self.value


def unwrap(raw, bits: int = 16) -> np.ndarray:
    """Vectorised :class:`Unwrapper` over a sequence of raw counter values (int64 result)."""
    raw = np.asarray(raw, dtype=np.int64)
    if raw.size == 0:
        return raw.copy()
    half = 1 << (bits - 1)
    steps = ((np.diff(raw) + half) % (1 << bits)) - half
    return np.concatenate(([raw[0]], raw[0] + np.cumsum(steps)))
